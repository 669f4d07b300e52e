"""Kinematic closing: each finger walks from its pre-shape towards its closed pose until one of
its links is within ``touch`` of the object, would penetrate, or meets another finger.

Why kinematic: closed in simulation against a pinned object, fingers bounce back to a few
millimetres off the surface; closed kinematically (MuJoCo's distances, no dynamics) they stop
within ``touch`` of it, and the simulator judges the closed grasp afterwards.

Both the data engine (grasp synthesis) and refinement close fingers this way.
"""

from __future__ import annotations

import numpy as np

from dexter_lm.grasp.constants import POSE_DIM
from dexter_lm.hand.contact import HandObjectProximity
from dexter_lm.hand.names import CONTACT_LINKS, finger_of_link
from dexter_lm.hand.templates import GraspTemplate

FINGER_JOINTS = {
    "ff": slice(7, 11),
    "mf": slice(11, 15),
    "rf": slice(15, 19),
    "lf": slice(19, 24),
    "th": slice(24, POSE_DIM),
}  # fmt: skip  (slices of the 29-vector)
FINGER_LINKS = {
    f: np.array([i for i, link in enumerate(CONTACT_LINKS) if finger_of_link(link) == f])
    for f in FINGER_JOINTS
}


def close_fingers(
    qpos: np.ndarray,
    template: GraspTemplate,
    proximity: HandObjectProximity,
    *,
    steps: int = 16,
    touch: float = 0.0005,
    max_penetration: float = 0.001,
    max_self_penetration: float = 0.002,
) -> np.ndarray:
    """(29,) pose in the template's pre-shape → (29,) closed pose."""
    q = np.asarray(qpos, dtype=np.float64).copy()
    start = {f: q[sl].copy() for f, sl in FINGER_JOINTS.items()}
    target = {f: template.close[sl.start - 7 : sl.stop - 7] for f, sl in FINGER_JOINTS.items()}
    frac = dict.fromkeys(template.fingers, 0.0)
    step = dict.fromkeys(template.fingers, 1.0 / steps)
    active = set(template.fingers)
    for _ in range(4 * steps):
        if not active:
            break
        trial = q.copy()
        for f in active:
            t = min(1.0, frac[f] + step[f])
            trial[FINGER_JOINTS[f]] = start[f] + t * (target[f] - start[f])
        res = proximity.query(trial[None])
        dist = res.distance[0]
        self_link = res.self_penetration_link[0]
        for f in list(active):
            d = dist[FINGER_LINKS[f]].min()
            if d < -max_penetration or self_link[FINGER_LINKS[f]].max() > max_self_penetration:
                if step[f] > 0.26 / steps:
                    step[f] /= 2  # overshot into the object or a finger: retry finer
                else:
                    active.discard(f)
                continue
            frac[f] = min(1.0, frac[f] + step[f])
            q[FINGER_JOINTS[f]] = trial[FINGER_JOINTS[f]]
            if d <= touch or frac[f] >= 1.0:
                active.discard(f)
    return q
