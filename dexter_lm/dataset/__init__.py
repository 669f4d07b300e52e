"""The dataset format: its schema, its object clouds and its loader (the data engine writes it,
training and evaluation read it)."""

from dexter_lm.dataset.load import (
    DEFAULT_LAYOUT,
    SCHEMA_VERSION,
    dataset_layout,
    example_inputs,
    load_grasp_dataset,
    load_objects,
    load_splits,
    read_info,
)
from dexter_lm.dataset.objects import ObjectCloud, instance_id

__all__ = [
    "DEFAULT_LAYOUT",
    "SCHEMA_VERSION",
    "ObjectCloud",
    "dataset_layout",
    "example_inputs",
    "instance_id",
    "load_grasp_dataset",
    "load_objects",
    "load_splits",
    "read_info",
]
