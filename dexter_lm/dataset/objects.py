"""One object instance's surface cloud, as a dataset stores it (``objects/``, one row each).

A grasp's object frame is its object's mesh × ``scale`` (DexGraspNet and Dexonomy reuse one
mesh at several scales). A 6 cm and a 12 cm mug are different shapes to the model, so a dataset
stores one cloud per **instance** ``(object_id, scale)``, once, keyed by :func:`instance_id`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

PART_DISTANCE = 0.005  # a contact belongs to the part of the nearest cloud point within 5 mm


def instance_id(object_id: str, scale: float) -> str:
    """``mug`` at scale 1 → ``mug``; at 0.08 → ``mug@0.08``."""
    if abs(float(scale) - 1.0) < 1e-12:
        return object_id
    return f"{object_id}@{float(scale):.6g}"


@dataclass
class ObjectCloud:
    """One object instance's surface cloud in its grasps' object frame (metres)."""

    instance_id: str
    object_id: str
    category: str
    scale: float
    mesh_path: str
    points: np.ndarray  # (P, 3) float32
    normals: np.ndarray  # (P, 3) float32
    part_ids: np.ndarray  # (P,) int16, index into part_names or -1
    part_names: list[str] = field(default_factory=list)
    cloud_source: str = "mesh"  # "store" or "mesh"
    _tree: object = field(default=None, repr=False, compare=False)

    def parts_at(self, points: np.ndarray, max_distance: float = PART_DISTANCE) -> list[str | None]:
        """Part name of the nearest cloud point to each of ``points`` (K, 3), None if unknown."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if not self.part_names or len(points) == 0:
            return [None] * len(points)
        if self._tree is None:
            self._tree = cKDTree(self.points)
        dist, idx = self._tree.query(points)
        out: list[str | None] = []
        for d, i in zip(dist, idx):
            pid = int(self.part_ids[i])
            ok = d <= max_distance and 0 <= pid < len(self.part_names)
            out.append(self.part_names[pid] if ok else None)
        return out
