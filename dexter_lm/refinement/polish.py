"""Polish: a settled, unsteered grasp whose contacts have little force closure (Q1 below
``polish_below``) is moved to a better palm pose nearby by a small hill climb, its fingers
closed afresh at each pose (geometry only, no simulation). It never returns a grasp scoring
lower than it came in, and it must not touch steered grasps (moving the palm would carry their
links off their points).

What it does and why: docs/refinement.md ("Polish").
"""

from __future__ import annotations

import numpy as np

from dexter_lm.grasp.constants import POSE_DIM
from dexter_lm.grasp.quality import grasp_scores
from dexter_lm.grasp.rotation import quat_to_matrix
from dexter_lm.hand.closing import close_fingers_batch
from dexter_lm.hand.placement import PALM_FACE
from dexter_lm.refinement.config import RefineConfig
from dexter_lm.refinement.geometry import moved, nearest_template


def polish(cfg: RefineConfig, qpos: np.ndarray, proximity) -> tuple[np.ndarray, np.ndarray]:
    """(B, 29) settled grasps → (B, 29) grasps and (B,) the number of moves each made."""
    out = np.array(qpos, dtype=np.float64, copy=True)
    if out.ndim != 2 or out.shape[1] != POSE_DIM:
        raise ValueError(f"qpos: expected shape (B, {POSE_DIM}), got {out.shape}")
    moves = np.zeros(len(out), dtype=int)
    if cfg.polish_below <= 0 or cfg.polish_rounds < 1 or len(out) == 0:
        return out, moves
    scores = grasp_scores(out, proximity)
    for b in np.flatnonzero(scores < cfg.polish_below):
        nearest, every = nearest_template(out[b])
        centre = out[b].copy()
        centre[7:] = nearest.open
        best, here = out[b], scores[b]
        for _ in range(int(cfg.polish_rounds)):
            R = quat_to_matrix(centre[3:7])
            pivot = centre[:3] + R @ PALM_FACE
            trials = np.stack([
                moved(centre, sign * np.r_[cfg.polish_step * R[:, a], np.zeros(3)], pivot)
                if kind == 0 else
                moved(centre, sign * np.r_[np.zeros(3), cfg.polish_turn * R[:, a]], pivot)
                for a in range(3) for sign in (-1.0, 1.0) for kind in (0, 1)
            ])  # fmt: skip
            depth = -proximity.query(trials).distance.min(1)
            clear = trials[depth <= cfg.settle_penetration]
            if len(clear) == 0:
                break
            grasps = close_fingers_batch(clear, [every] * len(clear), proximity)
            got = grasp_scores(grasps, proximity)
            top = int(np.argmax(got))
            if got[top] <= here:
                break
            best, here, centre = grasps[top], got[top], clear[top]
            moves[b] += 1
        out[b] = best
    return out, moves
