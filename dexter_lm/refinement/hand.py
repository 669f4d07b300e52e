"""What every refinement step needs of the hand, built once: kinematics, surface samples,
joint limits, and which surface samples lie on different fingers."""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import cKDTree

from dexter_lm.hand.kinematics import HandKinematics
from dexter_lm.hand.model import ShadowHand
from dexter_lm.hand.names import CONTACT_LINKS, finger_of_link
from dexter_lm.hand.surface import HandSurface

# links whose centroids' mean is a pose's grasp middle (where an object held by it would sit)
MIDDLE_LINKS = ("rh_palm", "rh_ffdistal", "rh_mfdistal", "rh_rfdistal", "rh_lfdistal",
                "rh_thdistal")  # fmt: skip


class RefineHand:
    """The hand model as refinement uses it (float64 kinematics; ``points_per_link`` surface
    samples per link, seeded, so every refiner samples the same points)."""

    def __init__(self, points_per_link: int) -> None:
        self.kin = HandKinematics(dtype=torch.float64)
        self.surface = HandSurface.sample(points_per_link=points_per_link, seed=0)
        hand = self.hand = ShadowHand()
        self.lower = torch.as_tensor(hand.joint_lower, dtype=torch.float64)
        self.upper = torch.as_tensor(hand.joint_upper, dtype=torch.float64)
        owner = self.surface.link_of_point
        fingers = np.array([finger_of_link(CONTACT_LINKS[i]) for i in owner])
        # pairs of points on different fingers (the palm collides with none of them here)
        diff = (fingers[:, None] != fingers[None, :]) & (fingers[:, None] != "palm")
        diff &= fingers[None, :] != "palm"
        self.cross_finger = diff
        self.link_of_point = torch.as_tensor(owner)
        # the cloud fit reads the samples as one block of ``points_per_link`` per link
        blocks = np.repeat(np.arange(len(CONTACT_LINKS)), points_per_link)
        if not np.array_equal(owner, blocks):
            raise RuntimeError("HandSurface: samples are not one block per link in link order")
        self.points_per_link = points_per_link

    def close_pairs(self, pts: np.ndarray, margin: float):
        """(b, i, j) of hand points on different fingers closer than ``margin``, both orders,
        sorted (only these few pairs need a graph)."""
        return _index(_both_orders([self.row_pairs(p, margin) for p in pts]))

    def row_pairs(self, p: np.ndarray, radius: float) -> np.ndarray:
        """(M, 2) pairs i < j of one pose's points on different fingers within ``radius``."""
        pairs = cKDTree(p).query_pairs(radius, output_type="ndarray")
        return pairs[self.cross_finger[pairs[:, 0], pairs[:, 1]]].reshape(-1, 2)

    def grasp_middle(self, local: torch.Tensor) -> torch.Tensor:
        """The middle of a pose's grasp (palm frame): the mean of the palm's and the five
        distal links' centroids, where an object held by it would sit."""
        cents = [local[self.link_of_point == CONTACT_LINKS.index(n)].mean(0) for n in MIDDLE_LINKS]
        return torch.stack(cents).mean(0)


def _both_orders(rows: list[np.ndarray]) -> np.ndarray:
    """Per-pose (M, 2) pairs → (N, 3) rows (b, i, j) with both orders of every pair, sorted, so
    that the self-penetration sum adds its terms in the same order however they were found."""
    found = [np.c_[np.full(len(p), b), p] for b, p in enumerate(rows)]
    both = np.concatenate(found) if found else np.zeros((0, 3), np.int64)
    both = np.concatenate([both, both[:, [0, 2, 1]]]).astype(np.int64)
    return both[np.lexsort((both[:, 2], both[:, 1], both[:, 0]))]


def _index(bij: np.ndarray):
    t = torch.as_tensor(bij)
    return t[:, 0], t[:, 1], t[:, 2]


class ClosePairs:
    """:meth:`RefineHand.close_pairs` over the steps of a fit, without a KD-tree per pose and
    step (a Verlet list): each pose's candidate pairs are searched within ``margin + skin`` and
    kept until some point of that pose has moved more than ``skin / 2`` since, so every pair
    now within ``margin`` is still among them; the pairs returned are those within ``margin``
    now, the same pairs in the same order as :meth:`RefineHand.close_pairs`.

    Points are given in the palm's frame: a move of the whole hand changes no distance between
    its points, so only the joints' motion uses up the skin."""

    def __init__(self, hand: RefineHand, margin: float, skin: float) -> None:
        if margin <= 0 or skin <= 0:
            raise ValueError(f"margin/skin: must be > 0, got {margin} / {skin}")
        self.hand, self.margin, self.skin = hand, float(margin), float(skin)
        self._ref: np.ndarray | None = None
        self._rows: list[np.ndarray] = []  # each pose's candidate pairs i < j
        self._cands = np.zeros((0, 3), np.int64)  # all of them as (b, i, j), both orders, sorted
        self.searches = 0  # KD-tree searches made (one per pose refreshed)

    def __call__(self, local: np.ndarray):
        local = np.asarray(local)
        if self._ref is None or self._ref.shape != local.shape:
            self._ref = local.copy()
            self._rows = [np.zeros((0, 2), np.int64)] * len(local)
            stale = np.arange(len(local))
        else:
            moved = np.linalg.norm(local - self._ref, axis=2).max(axis=1)
            stale = np.flatnonzero(moved > self.skin / 2)
        for b in stale:
            self._ref[b] = local[b]
            self._rows[b] = self.hand.row_pairs(local[b], self.margin + self.skin)
            self.searches += 1
        if len(stale):
            self._cands = _both_orders(self._rows)
        b, i, j = self._cands.T
        near = np.linalg.norm(local[b, i] - local[b, j], axis=1) <= self.margin  # as the KD-tree
        return _index(self._cands[near])
