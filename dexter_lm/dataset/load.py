"""Reading a dataset (:mod:`dexter_lm.dataset.schema`): its info, its splits, its clouds."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from dexter_lm.dataset.objects import ObjectCloud

SCHEMA_VERSION = "1"
DEFAULT_LAYOUT = "dexter29"
INFO = Path("meta") / "info.json"


def read_info(directory: str | Path) -> dict[str, Any]:
    """``meta/info.json`` of a dataset ({} for a hand-made one without it; an older build's
    top-level ``info.json`` is read as well)."""
    root = Path(directory)
    if not root.is_dir():
        raise ValueError(f"dataset {str(root)!r}: not a folder")
    for path in (root / INFO, root / "info.json"):
        if path.is_file():
            break
    else:
        return {}
    try:
        info = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"{path}: cannot read as JSON ({err})") from None
    if not isinstance(info, dict):
        raise ValueError(f"{path}: expected a JSON object")
    version = info.get("schema_version")
    if version is not None and str(version) != SCHEMA_VERSION:
        raise ValueError(f"{path}: schema_version {version!r}, this code reads {SCHEMA_VERSION!r}")
    return info


def dataset_layout(directory: str | Path) -> str:
    """The dataset's action layout (``meta/info.json``; default dexter29)."""
    return str(read_info(directory).get("layout", DEFAULT_LAYOUT))


def load_from_disk(path: Path):
    """``datasets.load_from_disk`` with a clear error for what is not a saved dataset."""
    import datasets  # heavy: only when data is read

    try:
        return datasets.load_from_disk(str(path))
    except (FileNotFoundError, ValueError, OSError) as exc:
        raise ValueError(f"dataset {str(path)!r}: cannot load with datasets ({exc})") from None


def load_splits(directory: str | Path):
    """The grasp rows: a DatasetDict of splits (or one Dataset for a one-split dataset)."""
    root = Path(directory)
    if not root.exists():
        raise ValueError(f"data: {str(root)!r} does not exist")
    read_info(root)
    return load_from_disk(root / "grasps" if (root / "grasps").exists() else root)


def _stack(value) -> np.ndarray:
    return np.stack(value) if value.dtype == object else value


def load_objects(directory: str | Path) -> dict[str, ObjectCloud]:
    """Object instance id → its cloud. Columns beyond ``object_id`` and ``points`` are
    optional (hand-made datasets): a missing one takes a neutral default."""
    path = Path(directory) / "objects"
    if not path.exists():
        raise ValueError(f"data: {str(path)!r} not found (object point clouds, see the schema)")
    ds = load_from_disk(path)
    cols = set(ds.column_names)
    for col in ("object_id", "points"):
        if col not in cols:
            raise ValueError(f"{path}: missing column {col!r}; has {ds.column_names}")
    ds = ds.with_format("numpy")
    out: dict[str, ObjectCloud] = {}
    for i in range(len(ds)):
        r = ds[i]
        oid = str(r["object_id"])
        if oid in ("", "None"):
            raise ValueError(f"{path}: row {i} has no object_id")
        points = np.asarray(_stack(r["points"]), dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
            raise ValueError(f"{path}: objects[{oid}].points has shape {points.shape}")
        if not np.isfinite(points).all():
            raise ValueError(f"{path}: objects[{oid}].points has a non-finite value")
        normals = _stack(r["normals"]) if "normals" in cols else np.zeros_like(points)
        parts = r["part_ids"] if "part_ids" in cols else np.full(len(points), -1)
        out[oid] = ObjectCloud(
            instance_id=oid,
            object_id=str(r["base_object_id"]) if "base_object_id" in cols else oid,
            category=str(r["category"]) if "category" in cols else "",
            scale=float(r["scale"]) if "scale" in cols else 1.0,
            mesh_path=str(r["mesh_path"]) if "mesh_path" in cols else "",
            points=points.astype(np.float32),
            normals=np.asarray(normals, dtype=np.float32),
            part_ids=np.asarray(parts, dtype=np.int16),
            part_names=[str(p) for p in r["part_names"]] if "part_names" in cols else [],
            cloud_source=str(r["cloud_source"]) if "cloud_source" in cols else "mesh",
        )
    if not out:
        raise ValueError(f"{path}: no objects")
    return out


def load_grasp_dataset(directory: str | Path):
    """``(DatasetDict of splits, {object_id: ObjectCloud})``; rows refer to clouds by
    ``object_id``. See :mod:`dexter_lm.dataset.schema` for the fields."""
    return load_splits(directory), load_objects(directory)


def example_inputs(row: dict, objects: dict[str, ObjectCloud]) -> dict:
    """A row as ``DexterProcessor.build_example`` takes it: points, instruction, action,
    contacts ``[(link, xyz)]`` (object frame)."""
    cloud = objects[row["object_id"]]
    return {
        "points": cloud.points,
        "instruction": row["instruction"],
        "action": np.asarray(row["grasp"], dtype=np.float64),
        "contacts": [
            (c["link"], np.asarray(c["point"], dtype=np.float64)) for c in row["contacts"] or []
        ],  # fmt: skip
    }
