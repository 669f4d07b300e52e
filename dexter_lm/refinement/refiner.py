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
from dataclasses import dataclass, replace

import numpy as np

from dexter_lm.grasp.grasp import Grasp
from dexter_lm.grasp.quality import grasp_scores
from dexter_lm.hand.contact import HandObjectProximity
from dexter_lm.parallel import fork_map
from dexter_lm.refinement.cloud_fit import Contacts, cloud_fit
from dexter_lm.refinement.config import RefineConfig
from dexter_lm.refinement.hand import RefineHand
from dexter_lm.refinement.polish import polish
from dexter_lm.refinement.settle import Steer, settle
from dexter_lm.threads import available_cores, torch_threads

# a worker refines at least this many grasps: below it, starting one costs more than it saves
MIN_GRASPS_PER_WORKER = 2
WHAT = "refinement worker"


def default_workers() -> int:
    """Refinement workers the command line uses by default: up to two, the cores there are
    (more workers than cores only queue)."""
    return max(1, min(2, available_cores()))


class GraspRefiner:
    """Reusable: builds the hand kinematics and surface samples once.

    ``workers`` > 1 lets :func:`refine_prediction` split a batch of grasps over that many
    forked worker processes (each grasp's refinement is its own, so the grasps are the same as
    refined in one process; only the time changes). The fit's steps are too small to share out
    over threads, and forked workers start in milliseconds with the hand model already built."""

    def __init__(self, config: RefineConfig = RefineConfig(), workers: int = 1):
        if int(workers) < 1:
            raise ValueError(f"workers: must be >= 1, got {workers}")
        self.config = config
        self.workers = int(workers)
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
    With ``refiner.workers`` > 1 the grasps are shared out over forked workers.
    """
    if len(pred.grasps) == 0:
        return pred
    refiner = refiner or GraspRefiner()
    settled = bool(pieces) or proximity is not None
    if settled:
        proximity = proximity or HandObjectProximity(pieces)
    job = _Job(refiner, pred.grasps.qpos, pred.contacts if any(pred.contacts) else None,
               points, normals, proximity, steered, seed, polish)  # fmt: skip
    q, contact_mm, moves = job.run()
    stats = dict(pred.stats)
    stats["refine"] = {
        "settled": settled,
        "polished": int((moves > 0).sum()) if settled and polish and not steered else None,
        "fit_contact_mm_median": float(np.nanmedian(contact_mm))
        if np.isfinite(contact_mm).any()
        else None,
    }
    return replace(pred, grasps=Grasp(q), raw_grasps=pred.grasps, stats=stats)


@dataclass
class _Job:
    """One refinement call's inputs. Every grasp's refinement is its own, so any subset of the
    grasps, refined apart, gives those grasps' answers of the whole batch: with
    ``refiner.workers`` > 1 the fit and settle run on equal shares in forked workers, and
    polish (a few grasps, each far costlier than the rest) one grasp per task."""

    refiner: GraspRefiner
    qpos: np.ndarray
    contacts: Contacts | None
    points: np.ndarray
    normals: np.ndarray | None
    proximity: HandObjectProximity | None
    steered: int
    seed: int
    polish: bool
    settled: np.ndarray | None = None  # the fitted and settled grasps, for polish_one

    def run(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """→ refined (B, 29) grasps, the fit's mean contact distance (mm) and polish moves."""
        B = len(self.qpos)
        workers = min(self.refiner.workers, B // MIN_GRASPS_PER_WORKER)
        if workers < 2:
            q, contact_mm = self.fit_and_settle(np.arange(B))
            moves = np.zeros(B, dtype=int)
            if self.polishes:
                q, moves = self.refiner.polish(q, self.proximity)
            return q, contact_mm, moves
        shares = np.array_split(np.arange(B), workers)
        parts = fork_map(self.fit_and_settle, shares, workers, WHAT)
        q = np.concatenate([p[0] for p in parts])
        contact_mm = np.concatenate([p[1] for p in parts])
        moves = np.zeros(B, dtype=int)
        below = np.zeros(0, dtype=int)
        if self.polishes and self.refiner.config.polish_below > 0:
            scores = grasp_scores(q, self.proximity)
            below = np.flatnonzero(scores < self.refiner.config.polish_below)
        if len(below):
            self.settled = q
            polished = fork_map(self.polish_one, list(below), workers, WHAT)
            for b, (qb, mb) in zip(below, polished):
                q[b], moves[b] = qb, mb
        return q, contact_mm, moves

    @property
    def polishes(self) -> bool:
        return self.proximity is not None and self.polish and not self.steered

    def fit_and_settle(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        contacts = None if self.contacts is None else [self.contacts[i] for i in rows]
        q, figures = self.refiner.refine(self.qpos[rows], self.points, self.normals,
                                         contacts=contacts, steered=self.steered,
                                         seed=self.seed)  # fmt: skip
        if self.proximity is not None:
            steer = [list(cs[: self.steered]) for cs in contacts] if self.steered else None
            q = self.refiner.settle(q, self.proximity, steer=steer)
        return q, np.asarray(figures["contact_mm"], np.float64)

    def polish_one(self, b: int) -> tuple[np.ndarray, int]:
        q, moves = self.refiner.polish(self.settled[b : b + 1], self.proximity)
        return q[0], int(moves[0])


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
