"""GraspRefiner: the four refinement steps behind one object, and the functions that apply
them to a model's prediction.

A small model's contact section says which links touch the object where; its action section
is a pose that only roughly agrees with it. Refinement keeps the contacts and fixes the pose:

1. rigid start (:mod:`.rigid_start`): the pose moved rigidly onto its pointed contacts;
2. cloud fit (:mod:`.cloud_fit`): a short gradient descent on the object cloud;
3. settle (:mod:`.settle`), given the object's convex pieces: penetration resolved on the exact
   geometry and every finger closed until it touches;
4. polish (:mod:`.polish`), unsteered grasps on a mesh: a local search for better force
   closure.

Refinement is post-processing: it uses no simulation and no reference grasp, and drops no
grasp. Every tuning value is in :class:`~dexter_lm.refinement.config.RefineConfig`; the steps
and the reasons for them are described in docs/refinement.md.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from dexter_lm.grasp.grasp import Grasp
from dexter_lm.hand.contact import HandObjectProximity
from dexter_lm.refinement.cloud_fit import Contacts, cloud_fit
from dexter_lm.refinement.config import RefineConfig
from dexter_lm.refinement.hand import RefineHand
from dexter_lm.refinement.polish import polish
from dexter_lm.refinement.settle import Steer, settle
from dexter_lm.threads import torch_threads


class GraspRefiner:
    """Reusable: builds the hand kinematics and surface samples once."""

    def __init__(self, config: RefineConfig = RefineConfig()):
        self.config = config
        self.hand = RefineHand(config.points_per_link)

    def refine(
        self,
        qpos: np.ndarray,
        cloud: np.ndarray,
        normals: np.ndarray | None = None,
        contacts: Contacts | None = None,
        steered: int | Sequence[int] = 0,
        seed: int = 0,
    ) -> tuple[np.ndarray, dict]:
        """Rigid start and cloud fit (see :func:`~dexter_lm.refinement.cloud_fit.cloud_fit`).

        Runs on one torch thread whatever the caller set: the tensors are small (B × ~550
        points), extra OpenMP threads only spin-wait, and on a loaded machine they make the fit
        several times slower."""
        with torch_threads(1):
            return cloud_fit(self.hand, self.config, qpos, cloud, normals, contacts, steered, seed)

    def settle(self, qpos: np.ndarray, proximity, steer: Steer | None = None) -> np.ndarray:
        """See :func:`~dexter_lm.refinement.settle.settle`."""
        return settle(self.hand, self.config, qpos, proximity, steer)

    def polish(self, qpos: np.ndarray, proximity) -> tuple[np.ndarray, np.ndarray]:
        """See :func:`~dexter_lm.refinement.polish.polish`."""
        return polish(self.config, qpos, proximity)


def refine_prediction(
    pred,
    points: np.ndarray,
    *,
    normals: np.ndarray | None = None,
    pieces: list[tuple[np.ndarray, np.ndarray]] | None = None,
    proximity: HandObjectProximity | None = None,
    steered: int = 0,
    refiner: GraspRefiner | None = None,
    seed: int = 0,
    polish: bool = True,
):
    """A :class:`~dexter_lm.generation.predict.GraspPrediction` with its grasps refined.

    ``pieces`` (the object's convex pieces; or a ready ``proximity`` built on them) adds
    settling on the exact geometry and, for unsteered grasps, polishing (``polish=False``
    leaves it to :func:`polish_prediction`, after ranking); without them only the cloud fit
    runs. The model's own grasps stay in ``raw_grasps``; ``stats["refine"]`` says what ran.
    """
    if len(pred.grasps) == 0:
        return pred
    refiner = refiner or GraspRefiner()
    has_contacts = any(pred.contacts)
    q, figures = refiner.refine(
        pred.grasps.qpos,
        points,
        normals,
        contacts=pred.contacts if has_contacts else None,
        steered=steered,
        seed=seed,
    )
    polished = None
    settled = bool(pieces) or proximity is not None
    if settled:
        steer = [list(cs[:steered]) for cs in pred.contacts] if steered else None
        proximity = proximity or HandObjectProximity(pieces)
        q = refiner.settle(q, proximity, steer=steer)
        if polish and not steered:
            q, moves = refiner.polish(q, proximity)
            polished = int((moves > 0).sum())
    stats = dict(pred.stats)
    stats["refine"] = {
        "settled": settled,
        "polished": polished,
        "fit_contact_mm_median": float(np.nanmedian(figures["contact_mm"]))
        if np.isfinite(figures["contact_mm"]).any()
        else None,
    }
    return replace(pred, grasps=Grasp(q), raw_grasps=pred.grasps, stats=stats)


def polish_prediction(pred, proximity, refiner: GraspRefiner | None = None):
    """:meth:`GraspRefiner.polish` on a prediction's (settled, unsteered) grasps: the step
    :func:`refine_prediction` leaves out with ``polish=False``, run after ranking so that the
    ranking sees the grasps' own scores (polished scores are inflated)."""
    if len(pred.grasps) == 0:
        return pred
    q, moves = (refiner or GraspRefiner()).polish(pred.grasps.qpos, proximity)
    stats = dict(pred.stats)
    stats["refine"] = {**stats.get("refine", {}), "polished": int((moves > 0).sum())}
    return replace(pred, grasps=Grasp(q), stats=stats)
