"""Choosing among sampled grasps without a simulator: force closure of the settled contacts.

A small model's grasps hold or drop largely by where the fingers end up after settling, and
that can be read off the geometry: the Ferrari–Canny Q1 of the links touching the object (our
``q1`` metric: friction 0.6, torques about the object origin) separates the settled grasps that
hold in the force protocol from those that drop (AUC 0.76–0.84 on the held-out splits of the
default dataset). DexGraspBench's convention (friction 0.3) scores many wraps that hold 0, so
it ranks worse.
Sampling a few candidates per wanted grasp and keeping the best-scoring one uses no simulation
and no reference grasp, so it is available to any user with a mesh. On seen_val (72 rows, 4
candidates each, force protocol): a candidate holds 32 % of the time, the best of four by this
score 64 %, the best of four by hindsight 78 %.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

CONTACT_DISTANCE = 0.01  # m: links this close count as touching (as the Q1 metric)


def grasp_scores(qpos: np.ndarray, proximity, max_penetration: float | None = None) -> np.ndarray:
    """(N, 29) settled grasps → (N,) scores, higher is better: Q1 of the links within 1 cm,
    minus 1 where the hand is deeper in the object, or in itself, than ``max_penetration``
    (default: the evaluation protocol's cap, 1 cm, past which its pre-check rejects a grasp;
    a stricter 2.5 mm held fewer, 43 % against 64 % on seen_val: the squeeze that holds a grasp
    is a few millimetres deep)."""
    from eval.metrics.grasp_level import q1_metric
    from eval.protocols import ProtocolConfig

    cap = ProtocolConfig().penetration_cap if max_penetration is None else max_penetration
    res = proximity.query(np.atleast_2d(qpos))
    scores = np.empty(len(res.distance))
    for i, dist in enumerate(res.distance):
        near = dist <= CONTACT_DISTANCE
        scores[i] = q1_metric(res.object_point[i][near], res.normal[i][near])
    too_deep = (res.max_penetration > cap) | (res.self_penetration > cap)
    return scores - too_deep


def keep_best(pred, proximity, candidates: int, polish_with=None):
    """A :class:`~dexter_lm.generation.predict.GraspPrediction` of K·``candidates`` grasps,
    sampled in groups of ``candidates`` consecutive ones per wanted grasp → the best of each
    group by :func:`grasp_scores` (K grasps). ``stats["rank"]`` keeps every score.

    ``polish_with`` (a :class:`~dexter_lm.generation.refine.GraspRefiner`) polishes the kept
    grasps after the ranking, which reads the settled grasps' own scores; leave it out for
    steered grasps, which are not polished."""
    n = len(pred.grasps)
    if candidates < 1 or n % candidates:
        raise ValueError(f"candidates: {n} grasps do not split into groups of {candidates}")
    scores = grasp_scores(pred.grasps.qpos, proximity)
    best = scores.reshape(-1, candidates).argmax(1) + np.arange(0, n, candidates)
    pick = best.tolist()
    stats = dict(pred.stats)
    stats["rank"] = {"candidates": candidates, "scores": scores.round(5).tolist(), "kept": pick}
    from dexter_lm.grasp.grasp import Grasp

    kept = replace(
        pred,
        grasps=Grasp(pred.grasps.qpos[best]),
        actions=pred.actions[best],
        contacts=[pred.contacts[i] for i in pick],
        token_ids=[pred.token_ids[i] for i in pick],
        raw_grasps=None if pred.raw_grasps is None else Grasp(pred.raw_grasps.qpos[best]),
        stats=stats,
    )
    if polish_with is None:
        return kept
    from dexter_lm.generation.refine import polish_prediction

    return polish_prediction(kept, proximity, polish_with)
