"""The one grasp type: batched Shadow Hand poses in the object frame.

A pose is a 29-vector ``[tx, ty, tz, qw, qx, qy, qz, j_0 … j_21]``: the pose of the palm body
frame (``rh_palm``) in the object frame (metres, unit quaternion scalar-first), then the 22
finger joints in :data:`dexter_lm.hand.names.JOINTS` order (radians). This is the layout
``dexter29``; other datasets' layouts convert to and from it in :mod:`dexter_lm.grasp.layouts`.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from dexter_lm.grasp.constants import POSE_DIM
from dexter_lm.grasp.rotation import canonical_quat, quat_to_matrix
from dexter_lm.hand.names import JOINTS, NUM_JOINTS


def check_array(name: str, value: np.ndarray, shape: tuple[int | None, ...]) -> np.ndarray:
    """float64 array of ``shape`` (None = any), finite; else ValueError naming ``name``."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
        want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{name}: expected shape {want}, got {tuple(arr.shape)}")
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"{name}: non-finite value {arr[idx]} at index {idx}")
    return arr


@dataclass
class Grasp:
    """A batch of N grasps (arrays, never per-grasp Python objects).

    ``qpos`` (N, 29) is the grasp; ``pregrasp_qpos`` and ``squeeze_qpos`` are optional
    approach and squeeze poses in the same layout (DexGraspBench's three-stage grasp).
    """

    qpos: np.ndarray
    pregrasp_qpos: np.ndarray | None = None
    squeeze_qpos: np.ndarray | None = None
    _checked: bool = field(default=False, repr=False)

    def __post_init__(self) -> None:
        self.qpos = self._check_pose("qpos", self.qpos)
        n = len(self.qpos)
        for name in ("pregrasp_qpos", "squeeze_qpos"):
            value = getattr(self, name)
            if value is not None:
                value = self._check_pose(name, value)
                if len(value) != n:
                    raise ValueError(f"{name}: has {len(value)} rows, qpos has {n}")
                setattr(self, name, value)

    @staticmethod
    def _check_pose(name: str, value: np.ndarray) -> np.ndarray:
        arr = np.asarray(value, dtype=np.float64)
        if arr.ndim == 1:
            arr = arr[None]
        arr = check_array(name, arr, (None, POSE_DIM)).copy()
        norms = np.linalg.norm(arr[:, 3:7], axis=1)
        if np.any(norms < 1e-6):
            i = int(np.argmin(norms))
            raise ValueError(f"{name}: quaternion of row {i} has zero norm")
        arr[:, 3:7] = canonical_quat(arr[:, 3:7])
        return arr

    @classmethod
    def from_parts(
        cls, translation: np.ndarray, quat: np.ndarray, joints: np.ndarray, **kwargs
    ) -> Grasp:
        t = check_array("translation", np.atleast_2d(translation), (None, 3))
        q = check_array("quat", np.atleast_2d(quat), (len(t), 4))
        j = check_array("joints", np.atleast_2d(joints), (len(t), NUM_JOINTS))
        return cls(np.concatenate([t, q, j], axis=1), **kwargs)

    def __len__(self) -> int:
        return len(self.qpos)

    def __getitem__(self, index) -> Grasp:
        idx = np.arange(len(self))[index]
        idx = np.atleast_1d(idx)
        return Grasp(
            self.qpos[idx],
            None if self.pregrasp_qpos is None else self.pregrasp_qpos[idx],
            None if self.squeeze_qpos is None else self.squeeze_qpos[idx],
        )

    @property
    def translation(self) -> np.ndarray:  # (N, 3)
        return self.qpos[:, :3]

    @property
    def quat(self) -> np.ndarray:  # (N, 4) wxyz
        return self.qpos[:, 3:7]

    @property
    def rotation(self) -> np.ndarray:  # (N, 3, 3)
        return quat_to_matrix(self.quat)

    @property
    def joints(self) -> np.ndarray:  # (N, 22)
        return self.qpos[:, 7:]

    @staticmethod
    def concatenate(grasps: list[Grasp]) -> Grasp:
        if not grasps:
            raise ValueError("cannot concatenate an empty list of grasps")

        def cat(name: str):
            parts = [getattr(g, name) for g in grasps]
            if any(p is None for p in parts):
                return None
            return np.concatenate(parts)

        return Grasp(cat("qpos"), cat("pregrasp_qpos"), cat("squeeze_qpos"))


def check_joint_limits(
    joints: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    *,
    mode: str = "clip",
    tolerance: float = 0.02,
    field_name: str = "joints",
) -> np.ndarray:
    """Joint values against limits.

    ``mode="clip"``: values within ``tolerance`` rad outside a limit are clipped silently (float
    noise of optimisers); further out they are clipped with a warning that names the joint.
    ``mode="refuse"``: any value more than ``tolerance`` outside raises ValueError.
    ``mode="warn"``: warn as for clip but return the values unchanged (importers use this:
    a dataset's own hand model may have slightly wider limits, and an import must not
    rewrite its grasps; the simulator's joint limits act on them as on any pose).
    """
    joints = np.asarray(joints, dtype=np.float64)
    below = joints < lower - tolerance
    above = joints > upper + tolerance
    bad = below | above
    if bad.any():
        row, col = (int(i) for i in np.argwhere(bad)[0])
        limit = (lower if below[row, col] else upper)[col]
        msg = (
            f"{field_name}: {int(bad.sum())} value(s) outside the joint limits, first "
            f"{JOINTS[col]}={joints[row, col]:.4f} in row {row} (limit {limit:.4f})"
        )
        if mode == "refuse":
            raise ValueError(msg)
        warnings.warn(msg + ("; kept as given" if mode == "warn" else "; clipped"), stacklevel=2)
    if mode == "warn":
        return joints
    return np.clip(joints, lower, upper)
