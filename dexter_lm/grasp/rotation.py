"""Batched rotation conversions (numpy, float64). Quaternions are scalar-first (w, x, y, z)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def _as_rotation_wxyz(quat: np.ndarray) -> Rotation:
    quat = np.asarray(quat, dtype=np.float64)
    return Rotation.from_quat(quat[..., [1, 2, 3, 0]])


def canonical_quat(quat: np.ndarray) -> np.ndarray:
    """Unit quaternions with w >= 0 (q and -q are the same rotation; pick one)."""
    quat = np.asarray(quat, dtype=np.float64)
    norm = np.linalg.norm(quat, axis=-1, keepdims=True)
    if np.any(norm < 1e-8):
        raise ValueError("quaternion of (near) zero norm")
    # leave already-unit rows untouched so that save → load is bit-exact
    quat = quat / np.where(np.abs(norm - 1.0) < 1e-12, 1.0, norm)
    return np.where(quat[..., :1] < 0, -quat, quat)


def quat_to_matrix(quat: np.ndarray) -> np.ndarray:
    return _as_rotation_wxyz(canonical_quat(quat)).as_matrix()


def matrix_to_quat(matrix: np.ndarray) -> np.ndarray:
    xyzw = Rotation.from_matrix(np.asarray(matrix, dtype=np.float64)).as_quat()
    return canonical_quat(xyzw[..., [3, 0, 1, 2]])


def axis_angle_to_quat(axis_angle: np.ndarray) -> np.ndarray:
    xyzw = Rotation.from_rotvec(np.asarray(axis_angle, dtype=np.float64)).as_quat()
    return canonical_quat(xyzw[..., [3, 0, 1, 2]])


def quat_to_axis_angle(quat: np.ndarray) -> np.ndarray:
    return _as_rotation_wxyz(canonical_quat(quat)).as_rotvec()


def euler_xyz_to_quat(euler: np.ndarray) -> np.ndarray:
    """Static-axes xyz Euler angles (DexGraspNet's ``WRJR*``; scipy ``"xyz"``, lower case)."""
    xyzw = Rotation.from_euler("xyz", np.asarray(euler, dtype=np.float64)).as_quat()
    return canonical_quat(xyzw[..., [3, 0, 1, 2]])


def quat_to_euler_xyz(quat: np.ndarray) -> np.ndarray:
    return _as_rotation_wxyz(canonical_quat(quat)).as_euler("xyz")


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ra, rb = _as_rotation_wxyz(canonical_quat(a)), _as_rotation_wxyz(canonical_quat(b))
    xyzw = (ra * rb).as_quat()
    return canonical_quat(xyzw[..., [3, 0, 1, 2]])


def rotation_angle_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Geodesic angle (radians) between two batches of quaternions."""
    a, b = canonical_quat(a), canonical_quat(b)
    dot = np.abs(np.sum(a * b, axis=-1))
    return 2.0 * np.arccos(np.clip(dot, -1.0, 1.0))


def rotation_taking(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """A (3, 3) rotation matrix R with R a = b, for unit vectors a and b (the smallest turn)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    rot, _ = Rotation.align_vectors(b[None], a[None])
    return rot.as_matrix()


def rotation_about(axis: np.ndarray, angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` (rad) about ``axis`` (any length > 0)."""
    axis = np.asarray(axis, np.float64)
    return Rotation.from_rotvec(axis / np.linalg.norm(axis) * angle).as_matrix()
