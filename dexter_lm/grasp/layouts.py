"""Conversions between :class:`Grasp` (layout ``dexter29``) and other datasets' layouts.

``dexgraspnet`` (DexGraspNet release ``.npy`` files, Wang et al. 2023): a dict per grasp,
``{'scale': s, 'qpos': {'WRJTx', 'WRJTy', 'WRJTz', 'WRJRx', 'WRJRy', 'WRJRz', 'robot0:FFJ3', …}}``.
``WRJT*`` is the palm body frame's position and ``WRJR*`` its static-axes xyz Euler angles
(scipy ``from_euler("xyz")``), both in the frame of the object mesh multiplied by ``scale``
(object at the origin, unrotated). No palm offset: the OpenAI model's 0.034 m wrist-to-palm
offset belongs to the wrist, not to the grasp. Joints map one-to-one by name (J0 free).
Checked with ``dexter inspect`` on the public release, whose grasps then touch the object with
at least two links and barely penetrate it (docs/data.md; ``tests/test_import.py`` checks it).

``dexgys28`` (DexGYS "Grasp as You Say", ``dex_grasp`` of its JSON records): translation (3)
+ axis-angle (3) + 22 joints in the ``robot0:`` (DexGraspNet) order. The hand is the same
OpenAI model rooted at ``robot0:palm`` with no offset (DexGYS ``model/utils/hand_model.py``:
``points @ axis_angle_to_matrix(r).T + t``), so ``(t, r)`` is the palm pose in the object
frame. DexGYS's object frame is the OakInk mesh (metres) re-centred at its bounding-box centre;
the importer applies that centring, this layout does not.

``dexonomy29`` (Dexonomy / DexGraspBench ``pregrasp_qpos`` / ``grasp_qpos`` / ``squeeze_qpos``):
MuJoCo free-joint ``[x, y, z, qw, qx, qy, qz]`` of the hand XML's root, then 22 joints of
MuJoCo Menagerie's Shadow Hand in the same positional order, numbered one higher. Facts from
their code (``dexonomy/sim/mujoco_util.py``, ``assets/hand/shadow/real_right.xml``,
``DexGraspBench/src/task/convert_format.py``):
- the root is the hand model's world frame; ``rh_palm`` sits at ``(0, 0, 0.034)`` in it,
  unrotated, so ``p_palm = p_root + R·(0, 0, 0.034)`` and ``R_palm = R_root``;
- Menagerie's ``rh_palm`` axes equal the OpenAI palm's (knuckles at the same palm-local
  positions), so no rotation is needed between the two palms;
- four joint axes point the other way in Menagerie: FFJ3, MFJ3 (knuckle abduction), THJ1 and
  THJ0 (Menagerie ``rh_FFJ4``, ``rh_MFJ4``, ``rh_THJ2``, ``rh_THJ1``), so those values flip
  sign. Known residual: Menagerie's little-finger metacarpal pivot differs by 1–2 cm, so a
  little-finger contact moves slightly between the two hands;
- the poses are in the world; ``obj_pose`` (xyz + wxyz) places the object scaled by
  ``obj_scale``. :func:`dexonomy_world_to_object` brings a pose into the object frame.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from dexter_lm.grasp.grasp import Grasp, check_array
from dexter_lm.grasp.rotation import (
    axis_angle_to_quat,
    euler_xyz_to_quat,
    quat_multiply,
    quat_to_axis_angle,
    quat_to_euler_xyz,
    quat_to_matrix,
)
from dexter_lm.hand.names import JOINTS, openai_joint_name

DEXGRASPNET_ROOT_KEYS = ("WRJTx", "WRJTy", "WRJTz", "WRJRx", "WRJRy", "WRJRz")


def from_dexgraspnet(records: Sequence[dict]) -> tuple[Grasp, np.ndarray]:
    """DexGraspNet dicts → (grasps, scales (N,)). Raises ValueError naming a missing key."""
    if len(records) == 0:
        raise ValueError("no DexGraspNet records given")
    rows, scales = [], []
    keys = DEXGRASPNET_ROOT_KEYS + tuple(openai_joint_name(j) for j in JOINTS)
    for i, rec in enumerate(records):
        if not isinstance(rec, dict) or "qpos" not in rec:
            raise ValueError(f"record {i}: expected a dict with 'qpos' and 'scale'")
        qpos = rec["qpos"]
        missing = [k for k in keys if k not in qpos]
        if missing:
            raise ValueError(f"record {i}: qpos lacks {missing[:3]}")
        rows.append([float(qpos[k]) for k in keys])
        scales.append(float(rec.get("scale", 1.0)))
    arr = check_array("dexgraspnet qpos", np.asarray(rows), (None, 28))
    scales_arr = check_array("scale", np.asarray(scales), (None,))
    if np.any(scales_arr <= 0):
        raise ValueError(f"scale: must be positive, got {scales_arr[scales_arr <= 0][0]}")
    quat = euler_xyz_to_quat(arr[:, 3:6])
    return Grasp.from_parts(arr[:, :3], quat, arr[:, 6:]), scales_arr


def to_dexgraspnet(grasps: Grasp, scales: np.ndarray | float) -> list[dict]:
    scales = np.broadcast_to(np.asarray(scales, dtype=np.float64), (len(grasps),))
    euler = quat_to_euler_xyz(grasps.quat)
    out = []
    for i in range(len(grasps)):
        qpos = dict(zip(DEXGRASPNET_ROOT_KEYS, [*grasps.translation[i], *euler[i]]))
        qpos.update({openai_joint_name(j): float(v) for j, v in zip(JOINTS, grasps.joints[i])})
        out.append({"scale": float(scales[i]), "qpos": {k: float(v) for k, v in qpos.items()}})
    return out


@dataclass(frozen=True)
class Layout:
    """A flat-vector grasp layout: ``encode(Grasp) → (N, dim)``, ``decode((N, dim)) → Grasp``."""

    name: str
    dim: int
    encode: Callable[[Grasp], np.ndarray]
    decode: Callable[[np.ndarray], Grasp]
    doc: str


def _dexter29_decode(arr: np.ndarray) -> Grasp:
    return Grasp(check_array("dexter29", np.atleast_2d(arr), (None, 29)))


def _dexgys28_encode(g: Grasp) -> np.ndarray:
    return np.concatenate([g.translation, quat_to_axis_angle(g.quat), g.joints], axis=1)


def _dexgys28_decode(arr: np.ndarray) -> Grasp:
    return Grasp.from_parts(arr[:, :3], axis_angle_to_quat(arr[:, 3:6]), arr[:, 6:])


DEXONOMY_PALM_OFFSET = np.array([0.0, 0.0, 0.034])  # rh_palm in the hand XML's root frame
# +1 / -1 per joint: Menagerie value = sign × OpenAI value (same positional order)
MENAGERIE_JOINT_SIGN = np.array(
    [-1 if j in ("FFJ3", "MFJ3", "THJ1", "THJ0") else 1 for j in JOINTS], dtype=np.float64
)


def _dexonomy29_encode(g: Grasp) -> np.ndarray:
    root = g.translation - np.einsum("nij,j->ni", g.rotation, DEXONOMY_PALM_OFFSET)
    return np.concatenate([root, g.quat, g.joints * MENAGERIE_JOINT_SIGN], axis=1)


def _dexonomy29_decode(arr: np.ndarray) -> Grasp:
    rot = quat_to_matrix(arr[:, 3:7])
    palm = arr[:, :3] + np.einsum("nij,j->ni", rot, DEXONOMY_PALM_OFFSET)
    return Grasp.from_parts(palm, arr[:, 3:7], arr[:, 7:] * MENAGERIE_JOINT_SIGN)


def dexonomy_world_to_object(qpos: np.ndarray, obj_pose: np.ndarray) -> np.ndarray:
    """Dexonomy 29-D poses in the world → the same layout in the object frame.

    ``obj_pose`` (7,) or (N, 7): object position + wxyz quaternion in the world.
    """
    qpos = check_array("dexonomy qpos", np.atleast_2d(qpos), (None, 29)).copy()
    obj_pose = np.broadcast_to(np.asarray(obj_pose, dtype=np.float64), (len(qpos), 7))
    obj_pose = check_array("obj_pose", obj_pose, (len(qpos), 7))
    r_obj = quat_to_matrix(obj_pose[:, 3:])
    qpos[:, :3] = np.einsum("nji,nj->ni", r_obj, qpos[:, :3] - obj_pose[:, :3])
    inv = obj_pose[:, 3:] * np.array([1.0, -1.0, -1.0, -1.0])
    qpos[:, 3:7] = quat_multiply(inv, qpos[:, 3:7])
    return qpos


LAYOUTS: dict[str, Layout] = {
    "dexter29": Layout(
        "dexter29", 29, lambda g: g.qpos.copy(), _dexter29_decode,
        "palm xyz (3) + palm quaternion wxyz (4) + 22 joints (DexGraspNet order), object frame",
    ),
    "dexgys28": Layout(
        "dexgys28", 28, _dexgys28_encode, _dexgys28_decode,
        "palm xyz (3) + palm axis-angle (3) + 22 joints (robot0: order), object frame (DexGYS)",
    ),
    "dexonomy29": Layout(
        "dexonomy29", 29, _dexonomy29_encode, _dexonomy29_decode,
        "hand-root xyz (3) + wxyz (4) + 22 joints (Menagerie numbering and signs) (Dexonomy)",
    ),
}  # fmt: skip


def get_layout(name: str) -> Layout:
    if name not in LAYOUTS:
        raise ValueError(f"unknown grasp layout {name!r}; known: {', '.join(LAYOUTS)}")
    return LAYOUTS[name]


def to_layout(grasps: Grasp, name: str) -> np.ndarray:
    return get_layout(name).encode(grasps)


def from_layout(values: np.ndarray, name: str) -> Grasp:
    layout = get_layout(name)
    arr = check_array(name, np.atleast_2d(values), (None, layout.dim))
    return layout.decode(arr)
