"""Training data: a split in memory and a deterministic example stream.

The on-disk format is :mod:`dexter_lm.dataset.schema` (read by :mod:`dexter_lm.dataset.load`);
training needs only grasp rows with ``object_id``, ``grasp`` and ``instruction`` or
``instructions`` (``contacts`` optional), and object rows with ``object_id`` and ``points``.

The stream is a pure function of (seed, position): epoch e visits the rows in the permutation
``default_rng([seed, e])``, and example ``position`` draws its point sample, contact order,
position dropout and instruction from ``default_rng([seed, 1, position])``. So a resumed run
sees exactly the data an uninterrupted one would, with no sampler state to save.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dexter_lm.dataset import load as dataset_load
from dexter_lm.grasp.taxonomy import known_grasp_type, with_grasp_type
from dexter_lm.modeling.processing_dexter import DexterProcessor
from dexter_lm.training.augment import random_rotation
from dexter_lm.training.config import DataConfig


@dataclass
class GraspRecords:
    """One split in memory: N grasps with their object ids, contacts and instructions."""

    object_ids: list[str]
    actions: np.ndarray  # (N, D), object frame
    contacts: list[list[tuple[str, np.ndarray | None]]]
    instructions: list[list[str]]
    layout: str
    grasp_types: list[str | None] | None = None  # per row (the dataset's grasp_type column)

    def __len__(self) -> int:
        return len(self.object_ids)


@dataclass
class ObjectClouds:
    points: dict[str, np.ndarray]  # object_id → (P, 3) float32
    centres: dict[str, np.ndarray]  # object_id → (3,) mean of the full cloud
    normals: dict[str, np.ndarray | None] = field(default_factory=dict)  # (P, 3) or None


def load_objects(data_dir: str | Path) -> ObjectClouds:
    """The dataset's clouds as training uses them: points and each object's centre."""
    clouds = dataset_load.load_objects(data_dir)
    points = {oid: c.points for oid, c in clouds.items()}
    centres = {oid: c.points.astype(np.float64).mean(axis=0) for oid, c in clouds.items()}
    # a dataset without normals stores zeros: the processor estimates them when it needs them
    normals = {oid: c.normals if np.abs(c.normals).sum() > 0 else None
               for oid, c in clouds.items()}  # fmt: skip
    return ObjectClouds(points, centres, normals)


def load_grasps(data_dir: str | Path, split: str = "train") -> GraspRecords:
    root = Path(data_dir)
    ds = dataset_load.load_splits(root)
    path = root / "grasps" if (root / "grasps").exists() else root
    if hasattr(ds, "keys"):  # DatasetDict
        if split not in ds:
            raise ValueError(f"data.split: {split!r} not in {path} (splits: {list(ds.keys())})")
        ds = ds[split]
    elif split != "train":
        raise ValueError(f"data.split: {split!r} requested but {path} holds a single dataset")
    cols = ds.column_names
    for col in ("object_id", "grasp"):
        if col not in cols:
            raise ValueError(f"{path}: missing column {col!r}; has {cols}")
    if "instruction" not in cols and "instructions" not in cols:
        raise ValueError(f"{path}: needs an 'instruction' or 'instructions' column; has {cols}")
    layout = dataset_load.dataset_layout(root)
    if "layout" in cols:
        bad = sorted(set(ds["layout"]) - {layout})
        if bad:
            raise ValueError(f"{path}: rows in layout {bad[0]!r}, dataset layout is {layout!r}")
    if len(ds) == 0:
        raise ValueError(f"{path}: split {split!r} is empty")
    actions = np.asarray(ds["grasp"], dtype=np.float64)
    if actions.ndim != 2:
        raise ValueError(f"{path}: column 'grasp' rows have different lengths")
    bad = ~np.isfinite(actions)
    if bad.any():
        r = int(np.argwhere(bad)[0, 0])
        raise ValueError(f"{path}: grasp of row {r} has a non-finite value")
    if "instructions" in cols:
        instructions = [list(v or []) for v in ds["instructions"]]
    else:
        instructions = [[v] if v else [] for v in ds["instruction"]]
    for i, ins in enumerate(instructions):
        if not ins:
            raise ValueError(f"{path}: row {i} has no instruction")
    contacts: list[list[tuple[str, np.ndarray | None]]] = []
    raw = ds["contacts"] if "contacts" in cols else [None] * len(ds)
    for row in raw:
        contacts.append(
            [
                (c["link"], None if c.get("point") is None else np.asarray(c["point"], float))
                for c in (row or [])
            ]
        )
    types = list(ds["grasp_type"]) if "grasp_type" in cols else None
    return GraspRecords(list(ds["object_id"]), actions, contacts, instructions, layout, types)


class TrainingStream:
    """Deterministic examples and batches for a split (see the module docstring)."""

    def __init__(
        self,
        records: GraspRecords,
        objects: ObjectClouds,
        processor: DexterProcessor,
        data: DataConfig,
        seed: int,
        train: bool = True,
    ) -> None:
        missing = sorted(set(records.object_ids) - set(objects.points))
        if missing:
            raise ValueError(f"data: grasps refer to object {missing[0]!r}, not in objects/")
        self.records = records
        self.objects = objects
        self.processor = processor
        self.data = data
        self.seed = int(seed)
        self.train = train
        self._perms: dict[int, np.ndarray] = {}

    def __len__(self) -> int:
        return len(self.records)

    def row(self, position: int) -> int:
        n = len(self.records)
        epoch, k = divmod(int(position), n)
        if epoch not in self._perms:
            if len(self._perms) > 4:
                self._perms.clear()
            self._perms[epoch] = np.random.default_rng([self.seed, epoch]).permutation(n)
        return int(self._perms[epoch][k])

    def example(self, position: int) -> dict[str, Any]:
        return self.processor.finish_examples([self._prepared(position)])[0]

    def _prepared(self, position: int) -> dict[str, Any]:
        i = self.row(position)
        rng = np.random.default_rng([self.seed, 1, int(position)])
        r = self.records
        oid = r.object_ids[i]
        ins = r.instructions[i]
        instruction = ins[int(rng.integers(len(ins)))] if len(ins) > 1 else ins[0]
        share = self.data.grasp_type_prompt if self.train else 0.0
        if share > 0 and r.grasp_types is not None:  # no draw at 0: the default stream stays
            gtype = r.grasp_types[i]
            if rng.random() < share and known_grasp_type(gtype):
                instruction = with_grasp_type(instruction, gtype)
        contacts = r.contacts[i] if self.data.with_contacts else None
        kind = self.data.rotation_augment if self.train else "none"
        rotation = random_rotation(rng, kind)
        shuffled = self.data.shuffle_contacts if self.train else 0.0
        # a draw only for a share strictly between 0 and 1: those two keep their example stream
        shuffle = shuffled >= 1.0 or (shuffled > 0.0 and rng.random() < shuffled)
        example = None
        index = self.processor.retrieval
        if index is not None:  # a grasp of the nearest other training object, same type if any
            gtype = r.grasp_types[i] if r.grasp_types is not None else None
            example = index.draw(index.neighbour(oid), rng, gtype)
        return self.processor.prepare_example(
            self.objects.points[oid],
            instruction,
            r.actions[i],
            contacts,
            rng=rng,
            centre=self.objects.centres[oid],
            shuffle_contacts=shuffle,
            position_dropout=self.data.position_dropout if self.train else 0.0,
            rotation=rotation,
            normals=self.objects.normals.get(oid),
            example=example,
        )

    def batch_positions(
        self, step: int, global_batch: int, rank: int, world: int, micro: int, accum: int
    ) -> list[int]:
        """Stream positions of rank ``rank``'s micro-batch ``micro`` of optimizer step ``step``."""
        if global_batch % (world * accum):
            raise ValueError(
                f"train.batch_size: {global_batch} is not divisible by processes × grad_accum "
                f"({world} × {accum})"
            )
        b = global_batch // (world * accum)
        start = step * global_batch + micro * world * b + rank * b
        return list(range(start, start + b))

    def batch(self, positions: list[int]) -> dict[str, torch.Tensor]:
        prepared = [self._prepared(p) for p in positions]
        return self.processor.collate(self.processor.finish_examples(prepared))
