"""Surface normals of a point cloud, for inputs that come without them."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def estimate_normals(points: np.ndarray, k: int = 16) -> np.ndarray:
    """Unit normals of a cloud by local PCA, turned away from the cloud's centre."""
    pts = np.asarray(points, dtype=np.float64)
    _, idx = cKDTree(pts).query(pts, k=min(k, len(pts)))
    nb = pts[idx] - pts[idx].mean(axis=1, keepdims=True)
    _, _, vt = np.linalg.svd(nb, full_matrices=False)
    n = vt[:, -1]
    flip = np.sum(n * (pts - pts.mean(axis=0)), axis=1) < 0
    n[flip] *= -1
    return n
