"""Grammar-constrained, steerable, batched grasp generation."""

from dexter_lm.generation.grammar import GraspGrammar, GraspGrammarLogitsProcessor
from dexter_lm.generation.predict import GraspPrediction, parse_contacts, predict_grasps
from dexter_lm.generation.refine import (
    GraspRefiner,
    RefineConfig,
    polish_prediction,
    refine_prediction,
)

__all__ = [
    "GraspGrammar",
    "GraspGrammarLogitsProcessor",
    "GraspPrediction",
    "GraspRefiner",
    "RefineConfig",
    "parse_contacts",
    "polish_prediction",
    "predict_grasps",
    "refine_prediction",
]
