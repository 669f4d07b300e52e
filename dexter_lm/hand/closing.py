"""Kinematic closing: each finger walks from its pre-shape towards its closed pose until one of
its links is within ``touch`` of the object, would penetrate, or meets another finger.

Why kinematic: closed in simulation against a pinned object, fingers bounce back to a few
millimetres off the surface; closed kinematically (MuJoCo's distances, no dynamics) they stop
within ``touch`` of it, and the simulator judges the closed grasp afterwards.

Both the data engine (grasp synthesis) and refinement close fingers this way.
"""

from __future__ import annotations

from collections.abc import Sequence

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
    return close_fingers_batch(
        np.asarray(qpos, dtype=np.float64)[None], [template], proximity, steps=steps,
        touch=touch, max_penetration=max_penetration, max_self_penetration=max_self_penetration,
    )[0]  # fmt: skip


def close_fingers_batch(
    qpos: np.ndarray,
    templates: Sequence[GraspTemplate],
    proximity: HandObjectProximity,
    *,
    steps: int = 16,
    touch: float = 0.0005,
    max_penetration: float = 0.001,
    max_self_penetration: float = 0.002,
) -> np.ndarray:
    """(N, 29) poses, each in its template's pre-shape → (N, 29) closed poses: the closing of
    :func:`close_fingers` for every pose, stepped together so that each step's trial poses are
    one proximity query (the same poses as closing them one at a time, so the same result)."""
    q = np.array(qpos, dtype=np.float64, copy=True)
    if q.ndim != 2 or len(templates) != len(q):
        raise ValueError(f"qpos/templates: {q.shape} poses for {len(templates)} templates")
    start = [{f: row[sl].copy() for f, sl in FINGER_JOINTS.items()} for row in q]
    target = [
        {f: t.close[sl.start - 7 : sl.stop - 7] for f, sl in FINGER_JOINTS.items()}
        for t in templates
    ]
    frac = [dict.fromkeys(t.fingers, 0.0) for t in templates]
    step = [dict.fromkeys(t.fingers, 1.0 / steps) for t in templates]
    active = [set(t.fingers) for t in templates]
    for _ in range(4 * steps):
        moving = [i for i in range(len(q)) if active[i]]
        if not moving:
            break
        trials = q[moving].copy()
        for trial, i in zip(trials, moving):
            for f in active[i]:
                t = min(1.0, frac[i][f] + step[i][f])
                trial[FINGER_JOINTS[f]] = start[i][f] + t * (target[i][f] - start[i][f])
        res = proximity.query(trials)
        for k, i in enumerate(moving):
            dist = res.distance[k]
            self_link = res.self_penetration_link[k]
            for f in list(active[i]):
                d = dist[FINGER_LINKS[f]].min()
                if d < -max_penetration or self_link[FINGER_LINKS[f]].max() > max_self_penetration:
                    if step[i][f] > 0.26 / steps:
                        step[i][f] /= 2  # overshot into the object or a finger: retry finer
                    else:
                        active[i].discard(f)
                    continue
                frac[i][f] = min(1.0, frac[i][f] + step[i][f])
                q[i, FINGER_JOINTS[f]] = trials[k, FINGER_JOINTS[f]]
                if d <= touch or frac[i][f] >= 1.0:
                    active[i].discard(f)
    return q
