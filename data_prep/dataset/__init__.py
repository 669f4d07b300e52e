"""Grasp datasets on disk (HF ``datasets``): built here from grasp tables; the format and its
loader live in :mod:`dexter_lm.dataset`."""

from data_prep.dataset.build import BuildConfig, build_dataset, compute_stats, guess_grasp_type
from data_prep.dataset.splits import SPLITS, assign_splits, held_out_objects
from dexter_lm.dataset import (
    SCHEMA_VERSION,
    ObjectCloud,
    example_inputs,
    instance_id,
    load_grasp_dataset,
    load_objects,
    read_info,
)
from dexter_lm.dataset.schema import GRASP_FEATURES, OBJECT_FEATURES

__all__ = [
    "GRASP_FEATURES",
    "OBJECT_FEATURES",
    "SCHEMA_VERSION",
    "SPLITS",
    "BuildConfig",
    "ObjectCloud",
    "assign_splits",
    "build_dataset",
    "compute_stats",
    "example_inputs",
    "guess_grasp_type",
    "held_out_objects",
    "instance_id",
    "load_grasp_dataset",
    "load_objects",
    "read_info",
]
