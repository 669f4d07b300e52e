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
        """(b, i, j) of hand points on different fingers closer than ``margin``, both orders
        (only these few pairs need a graph)."""
        found = []
        for b, p in enumerate(pts):
            pairs = cKDTree(p).query_pairs(margin, output_type="ndarray")
            pairs = pairs[self.cross_finger[pairs[:, 0], pairs[:, 1]]]
            found.append(np.c_[np.full(len(pairs), b), pairs])
        both = np.concatenate(found) if found else np.zeros((0, 3), np.int64)
        both = np.concatenate([both, both[:, [0, 2, 1]]]).astype(np.int64)
        t = torch.as_tensor(both)
        return t[:, 0], t[:, 1], t[:, 2]

    def grasp_middle(self, local: torch.Tensor) -> torch.Tensor:
        """The middle of a pose's grasp (palm frame): the mean of the palm's and the five
        distal links' centroids, where an object held by it would sit."""
        cents = [local[self.link_of_point == CONTACT_LINKS.index(n)].mean(0) for n in MIDDLE_LINKS]
        return torch.stack(cents).mean(0)
