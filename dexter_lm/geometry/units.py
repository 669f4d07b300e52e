"""Is a mesh in metres? One rule for every command that reads a user's mesh.

A bounding-box diagonal above :data:`MM_DIAGONAL` (3 units) cannot be a hand-held object in
metres (the Shadow Hand spans about 0.2 m), so such a mesh is taken to be in millimetres.
Centimetres are not detected (a 30 cm object is 30 units, i.e. 3 cm under this rule), nor
normalised meshes (DexGraspNet's unit-size meshes are metres times their dataset ``scale``):
those need an explicit scale. ``dexter prep objects`` applies the millimetre scale itself;
``dexter generate`` refuses and names ``--scale``, since its grasps are written in the mesh's
own frame and units.
"""

from __future__ import annotations

import numpy as np

MM_DIAGONAL = 3.0


def bbox_diagonal(points: np.ndarray) -> float:
    """Length of the axis-aligned bounding box diagonal of (N, 3) points."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return float(np.linalg.norm(pts.max(0) - pts.min(0))) if len(pts) else 0.0


def looks_like_millimetres(diagonal: float) -> bool:
    return diagonal > MM_DIAGONAL


def detect_scale(diagonal: float) -> float:
    """1.0 for metres, 0.001 for millimetres (diagonal > :data:`MM_DIAGONAL`)."""
    return 0.001 if looks_like_millimetres(diagonal) else 1.0
