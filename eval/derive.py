"""The one rule that gives a pregrasp and a squeeze to grasps that carry none.

A model's output and DexGraspNet's data are single poses; the protocol needs three. Every
method is judged with the same rule, so that a method is never favoured by how its stages were
made:

1. closing direction ``u = Σ_links Jᵀ n`` over the hand links within ``contact_threshold``
   (5 mm) of the object: ``J`` the translational Jacobian of the link's closest point w.r.t.
   the 22 finger joints, ``n`` the contact normal from hand to object. Moving the joints along
   ``u`` pushes every touching link into the object;
2. ``u`` is scaled per finger so that the finger's largest joint step is 1 rad (fingers without
   a contact get no step);
3. ``pregrasp = q − open_step·u`` (0.2) with the palm backed off ``back_off`` (1.5 cm) along its
   normal (the palm normal is −y of the palm frame, the side the fingers curl to);
   ``squeeze = q + delta·u`` (0.1) with the root unchanged. Joints are clipped to their limits.

Why δ = 0.1: the squeeze is what presses the fingers into the object. Measured on DexGraspNet's
validated grasps (docs/evaluation.md), no squeeze at all holds almost none of them in all six
directions, success rises to a peak around δ = 0.1, and a larger squeeze knocks the object out
of the hand.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from dexter_lm.grasp.constants import CONTACT_THRESHOLD
from dexter_lm.hand.contact import HandObjectProximity
from dexter_lm.hand.names import CONTACT_LINKS, JOINTS

# joint index ranges of each finger in the 22-vector (FF, MF, RF, LF, TH)
FINGER_SLICES = {
    "ff": slice(0, 4), "mf": slice(4, 8), "rf": slice(8, 12), "lf": slice(12, 17),
    "th": slice(17, 22),
}  # fmt: skip
assert sum(s.stop - s.start for s in FINGER_SLICES.values()) == len(JOINTS)


@dataclass(frozen=True)
class DeriveRule:
    """Parameters of the pregrasp/squeeze rule (defaults: the calibrated ones)."""

    delta: float = 0.1
    open_step: float = 0.2
    back_off: float = 0.015
    contact_threshold: float = CONTACT_THRESHOLD

    def __post_init__(self) -> None:
        for name in ("delta", "open_step", "back_off", "contact_threshold"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"{name}: must be finite and >= 0, got {value}")


def unit_quat(q: np.ndarray) -> np.ndarray:
    """Normalised wxyz quaternion with plain float arithmetic (alignment-independent)."""
    w, x, y, z = (float(v) for v in q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return np.array([w / n, x / n, y / n, z / n])


def palm_y_axis(quat: np.ndarray) -> np.ndarray:
    """Second column of the rotation matrix of a wxyz quaternion."""
    w, x, y, z = unit_quat(quat)
    return np.array([2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x)])


def closing_direction(
    qpos: np.ndarray, proximity: HandObjectProximity, threshold: float = CONTACT_THRESHOLD
) -> np.ndarray:
    """(29,) grasp → (22,) per-finger normalised closing direction ``u``."""
    res = proximity.query(qpos[None])
    m, d = proximity.model, proximity.data
    d.qpos[:] = qpos
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    jacp = np.zeros((3, m.nv))
    u = np.zeros(len(JOINTS))
    for li, link in enumerate(CONTACT_LINKS):
        dist = res.distance[0, li]
        if not dist <= threshold:
            continue
        normal = res.normal[0, li]
        # the hand's witness point: the object point stepped back along the normal by dist
        hand_point = res.object_point[0, li] - normal * dist
        mujoco.mj_jac(m, d, jacp, None, hand_point, m.body(link).id)
        # Jᵀn written out elementwise: a BLAS product may sum in an order that depends on
        # memory alignment, and one ulp here would make verdicts depend on the process
        u += jacp[0, 6:] * normal[0] + jacp[1, 6:] * normal[1] + jacp[2, 6:] * normal[2]
    for sl in FINGER_SLICES.values():
        peak = np.max(np.abs(u[sl]))
        if peak > 1e-9:
            u[sl] /= peak
    return u


def derive_stages(
    qpos: np.ndarray,
    proximity: HandObjectProximity,
    lower: np.ndarray,
    upper: np.ndarray,
    rule: DeriveRule = DeriveRule(),
) -> tuple[np.ndarray, np.ndarray]:
    """(29,) grasp → (pregrasp (29,), squeeze (29,)) by :class:`DeriveRule`."""
    qpos = np.asarray(qpos, dtype=np.float64)
    u = closing_direction(qpos, proximity, rule.contact_threshold)
    pre = qpos.copy()
    pre[7:] = np.clip(qpos[7:] - rule.open_step * u, lower, upper)
    palm_y = palm_y_axis(qpos[3:7])
    pre[:3] = qpos[:3] + rule.back_off * palm_y  # normal is −y: backing off is +y
    squeeze = qpos.copy()
    squeeze[7:] = np.clip(qpos[7:] + rule.delta * u, lower, upper)
    return pre, squeeze
