"""Contact-guided refinement of generated grasps: rigid start, cloud fit, settle, polish, and
ranking of candidates (docs/refinement.md)."""

from dexter_lm.refinement.config import RefineConfig
from dexter_lm.refinement.geometry import estimate_normals, moved
from dexter_lm.refinement.rank import keep_best
from dexter_lm.refinement.refiner import (
    GraspRefiner,
    default_workers,
    polish_prediction,
    refine_prediction,
)

__all__ = [
    "GraspRefiner",
    "RefineConfig",
    "default_workers",
    "estimate_normals",
    "keep_best",
    "moved",
    "polish_prediction",
    "refine_prediction",
]
