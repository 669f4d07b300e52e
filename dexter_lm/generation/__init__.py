"""Grammar-constrained, steerable, batched grasp generation, and the pipeline around it."""

from dexter_lm.generation.grammar import GraspGrammar, GraspGrammarLogitsProcessor
from dexter_lm.generation.loading import load_model, resolve_model_dir
from dexter_lm.generation.pipeline import (
    GenerationOptions,
    GenerationResult,
    GraspObject,
    generate_grasps,
)
from dexter_lm.generation.predict import GraspPrediction, parse_contacts, predict_grasps

__all__ = [
    "GenerationOptions",
    "GenerationResult",
    "GraspGrammar",
    "GraspGrammarLogitsProcessor",
    "GraspObject",
    "GraspPrediction",
    "generate_grasps",
    "load_model",
    "parse_contacts",
    "predict_grasps",
    "resolve_model_dir",
]
