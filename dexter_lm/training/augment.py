"""Rotation augmentation: an example turned about its object's centre, all of it together.

The force and gravity protocols push the object along all six axes, so a grasp turned together
with its object is exactly as valid as the original. Turning the cloud, its normals, the
contact points and the palm pose by one rotation makes every stored grasp many, and asks the
model to read the grasp from the object's shape rather than from where the object stands.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from dexter_lm.grasp.rotation import matrix_to_quat, quat_multiply


def random_rotation(rng: np.random.Generator, kind: str) -> np.ndarray | None:
    """A (3, 3) rotation: ``"z"`` about the vertical axis, ``"so3"`` uniform over all
    rotations, ``"none"`` → None."""
    if kind == "none":
        return None
    if kind == "z":
        return Rotation.from_rotvec([0.0, 0.0, rng.uniform(-np.pi, np.pi)]).as_matrix()
    if kind == "so3":
        return Rotation.random(random_state=np.random.default_rng(rng.integers(2**63))).as_matrix()
    raise ValueError(f"rotation augment: unknown kind {kind!r}; expected none, z or so3")


def rotate_pose(action: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """A centred dexter29 pose (palm position, wxyz, joints) turned by ``rotation``."""
    out = np.array(action, dtype=np.float64)
    out[:3] = rotation @ out[:3]
    out[3:7] = quat_multiply(matrix_to_quat(rotation), out[3:7])
    return out


def rotate_contacts(contacts, rotation: np.ndarray):
    """Centred (link, xyz | None) contacts turned by ``rotation``."""
    return [(link, None if xyz is None else rotation @ np.asarray(xyz)) for link, xyz in contacts]
