"""Object point clouds for a dataset: one per object instance (an object at one scale).

A grasp's object frame is its object's mesh × ``scale`` (DexGraspNet and Dexonomy reuse one
mesh at several scales). A 6 cm and a 12 cm mug are different shapes to the model, so the
dataset stores one cloud per **instance** ``(object_id, scale)``, once, keyed by
:func:`instance_id` (the plain object id at scale 1). Clouds come from

- an object store (``data_prep.objects.store``): its 10k points, normals and part ids, × scale;
- otherwise the grasp table's convex-pieces OBJ × scale, sampled with
  ``data_prep.objects.pointcloud.sample_surface``; faces of a piece that lie inside another
  piece (CoACD pieces overlap) get no samples, so the cloud stays on the outer surface. Part
  ids are unknown (-1) there.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import trimesh

from data_prep.objects.pipeline import point_seed
from data_prep.objects.pointcloud import UNKNOWN_PART, sample_surface
from data_prep.objects.store import read_meta
from dexter_lm.dataset.objects import ObjectCloud, instance_id
from dexter_lm.geometry.convex_obj import load_convex_pieces


def _pieces_mesh(path: str | Path, scale: float) -> tuple[trimesh.Trimesh, np.ndarray]:
    pieces = load_convex_pieces(path, scale)
    verts, faces, labels, offset = [], [], [], 0
    for i, (v, f) in enumerate(pieces):
        verts.append(v)
        faces.append(f + offset)
        labels.append(np.full(len(f), i))
        offset += len(v)
    mesh = trimesh.Trimesh(np.concatenate(verts), np.concatenate(faces), process=False)
    return mesh, np.concatenate(labels)


def cloud_from_mesh(
    object_id: str,
    category: str,
    mesh_path: str | Path,
    scale: float,
    num_points: int = 10_000,
    seed: int = 0,
) -> ObjectCloud:
    """Sample the convex-pieces OBJ ``mesh_path`` × ``scale`` (see the module docstring)."""
    mesh, piece_of_face = _pieces_mesh(mesh_path, scale)
    iid = instance_id(object_id, scale)
    # piece ids as "parts" make sample_surface skip faces buried inside another piece
    points, normals, _ = sample_surface(mesh, num_points, point_seed(iid, seed), piece_of_face)
    return ObjectCloud(
        instance_id=iid,
        object_id=object_id,
        category=category,
        scale=float(scale),
        mesh_path=os.path.abspath(mesh_path),  # absolute: read from any folder
        points=points,
        normals=normals,
        part_ids=np.full(len(points), UNKNOWN_PART, dtype=np.int16),
    )


def cloud_from_store(store, object_id: str, scale: float, category: str | None) -> ObjectCloud:
    """The store's cloud of ``object_id`` × ``scale`` (normals and part ids unchanged)."""
    folder = store.path(object_id)
    meta = read_meta(folder)
    with np.load(folder / "points.npz") as data:
        points, normals, parts = data["points"], data["normals"], data["parts"]
    return ObjectCloud(
        instance_id=instance_id(object_id, scale),
        object_id=object_id,
        category=category or meta["category"],
        scale=float(scale),
        # what the simulator collides (convex pieces); absolute, so a dataset read from another
        # folder, or copied (dexter prep self), still finds it
        mesh_path=os.path.abspath(folder / "convex.obj"),
        points=(np.asarray(points, np.float64) * scale).astype(np.float32),
        normals=np.asarray(normals, np.float32),
        part_ids=np.asarray(parts, np.int16),
        part_names=list(meta.get("part_names") or []),
        cloud_source="store",
    )
