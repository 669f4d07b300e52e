"""Nearest cloud point of many query points, cached on a voxel grid for the cloud fit.

The fit asks for the nearest cloud point of every hand probe at every step (B × ~1,100 points,
hundreds of steps); a KD-tree query of each is most of the fit's time. The hand moves about a
millimetre a step, so the same cells are asked again and again: here each voxel of side
``cell`` remembers the cloud point nearest its centre, found by the KD-tree the first time a
probe lands in it. A probe's answer is then the nearest point of its voxel's centre, which is
at most ``cell`` × √3 farther from the probe than its true nearest point, and on a smooth
surface it lies on the same tangent plane, so the signed distance the fit uses barely moves.
``cell`` 0 asks the KD-tree for every probe (the exact nearest point).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

# cells of the grid at most (int32 each): a larger cloud bounding box falls back to exact
# queries rather than hold a larger table
MAX_CELLS = 1 << 23


class CloudNearest:
    """``query(points)`` → index of the (cell-centre) nearest cloud point of each point.

    The grid spans the cloud's bounding box grown by ``margin`` on every side; a point beyond
    it is answered from the nearest border cell, so it is farther than ``margin`` from its
    answer, as from every cloud point (the fit counts such a probe as outside)."""

    def __init__(self, cloud: np.ndarray, cell: float, margin: float) -> None:
        cloud = np.asarray(cloud, np.float64)
        if cloud.ndim != 2 or cloud.shape[1] != 3 or len(cloud) == 0:
            raise ValueError(f"cloud: expected (P, 3) points, got {cloud.shape}")
        if not cell >= 0 or not margin >= 0:
            raise ValueError(f"cell/margin: expected >= 0, got {cell} / {margin}")
        self.tree = cKDTree(cloud)
        self.cell = float(cell)
        self.table: np.ndarray | None = None
        if self.cell > 0:
            lo = cloud.min(0) - margin
            shape = np.ceil((cloud.max(0) + margin - lo) / self.cell).astype(np.int64) + 1
            if int(np.prod(shape)) <= MAX_CELLS:
                self.origin = lo
                self.shape = shape
                self.table = np.full(int(np.prod(shape)), -1, dtype=np.int32)

    @property
    def exact(self) -> bool:
        """True where every query goes to the KD-tree (``cell`` 0, or a grid too large)."""
        return self.table is None

    def query(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) points → (N,) indices into the cloud."""
        points = np.asarray(points, np.float64)
        if self.table is None:
            return self.tree.query(points)[1]
        ijk = np.floor((points - self.origin) / self.cell).astype(np.int64)
        np.clip(ijk, 0, self.shape - 1, out=ijk)
        flat = (ijk[:, 0] * self.shape[1] + ijk[:, 1]) * self.shape[2] + ijk[:, 2]
        idx = self.table[flat]
        missing = idx < 0
        if missing.any():
            cells = np.unique(flat[missing])
            k = cells % self.shape[2]
            j = (cells // self.shape[2]) % self.shape[1]
            i = cells // (self.shape[1] * self.shape[2])
            centres = self.origin + (np.stack([i, j, k], 1) + 0.5) * self.cell
            self.table[cells] = self.tree.query(centres)[1]
            idx = self.table[flat]
        return idx
