"""Ranking: of several refined samples per wanted grasp, keep the one whose settled contacts
score best (:func:`~dexter_lm.grasp.quality.grasp_scores`: Q1 of the links within 1 cm), with
no simulation and no reference grasp. Why this score, and why rank before polishing:
docs/refinement.md ("Ranking").
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from dexter_lm.grasp.grasp import Grasp
from dexter_lm.grasp.quality import grasp_scores
from dexter_lm.refinement.refiner import GraspRefiner, polish_prediction


def keep_best(pred, proximity, candidates: int, polish_with: GraspRefiner | None = None):
    """A :class:`~dexter_lm.generation.predict.GraspPrediction` of K·``candidates`` grasps,
    sampled in groups of ``candidates`` consecutive ones per wanted grasp → the best of each
    group by :func:`grasp_scores` (K grasps). ``stats["rank"]`` keeps every score.

    ``polish_with`` (a :class:`GraspRefiner`) polishes the kept grasps after the ranking,
    which reads the settled grasps' own scores; leave it out for steered grasps, which are not
    polished."""
    n = len(pred.grasps)
    if candidates < 1 or n % candidates:
        raise ValueError(f"candidates: {n} grasps do not split into groups of {candidates}")
    scores = grasp_scores(pred.grasps.qpos, proximity)
    best = scores.reshape(-1, candidates).argmax(1) + np.arange(0, n, candidates)
    pick = best.tolist()
    stats = dict(pred.stats)
    stats["rank"] = {"candidates": candidates, "scores": scores.round(5).tolist(), "kept": pick}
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
    return polish_prediction(kept, proximity, polish_with)
