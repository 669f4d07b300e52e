"""Polish: a settled, unsteered grasp whose contacts have little force closure is moved to a
better palm pose nearby (geometry only, no simulation).

Why: most refined grasps that drop touch the object with links that cannot resist every push
(too few of them, or not opposed), and that shows as a low Q1 of the settled contacts. A grasp
scoring below ``polish_below`` (:func:`~dexter_lm.grasp.quality.grasp_scores`) gets a hill
climb over its palm pose: from the pose with the fingers opened to the nearest template's
pre-shape, twelve moves (``polish_step`` along and ``polish_turn`` about each palm axis,
turning through the palm face); each move whose open hand is clear of the object has its
fingers closed afresh (the data engine's closing) and is scored, and the best move that beats
the grasp so far becomes the next centre, for up to ``polish_rounds`` rounds. A grasp never
leaves scoring lower than it came in; one that scores enough is not touched.

Steered grasps must not be polished: moving the palm would carry their links off their points.
Polishing raises the very score that ranking reads, so with several candidates the ranking
comes first and only the kept grasp is polished (:func:`~dexter_lm.refinement.rank.keep_best`).
"""

from __future__ import annotations

import numpy as np

from dexter_lm.grasp.constants import POSE_DIM
from dexter_lm.grasp.quality import grasp_scores
from dexter_lm.grasp.rotation import quat_to_matrix
from dexter_lm.hand.closing import close_fingers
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
            grasps = np.stack([close_fingers(trial, every, proximity) for trial in clear])
            got = grasp_scores(grasps, proximity)
            top = int(np.argmax(got))
            if got[top] <= here:
                break
            best, here, centre = grasps[top], got[top], clear[top]
            moves[b] += 1
        out[b] = best
    return out, moves
