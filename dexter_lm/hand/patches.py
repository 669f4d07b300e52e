"""Contact patches: where on its link a contact sits, as one of K regions of the link's surface.

A contact point says only that its link passes through the point, and a point may slide over
its link's surface: a pose solve from points alone (:meth:`AnchorSolver.rotation`) is as content
at a wrong turn of the hand as at the right one. Naming the region of the link that touches
(the pad of the fingertip, its side, the back of the palm) fixes a correspondence, so the pose
can be fitted point to point.

The patches of a link are the cells of a k-means clustering of points sampled from its
collision surface, in the link's own frame, so they move with the joints; each patch's centre
is put back on the surface (the closest surface point to the cell's mean), so a contact at a
centre touches the link there. The clustering is
our own deterministic Lloyd iteration from a farthest-point start: the same centres on every
machine. A model's centres are saved with it (:meth:`LinkPatches.to_dict`), so a checkpoint
never depends on the sampler of the release that loads it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from dexter_lm.hand.anchor import HandShapes
from dexter_lm.hand.names import CONTACT_LINKS
from dexter_lm.hand.surface import HandSurface

SURFACE_SAMPLES = 1024  # per link, for the clustering
LLOYD_ROUNDS = 30


def _kmeans(points: np.ndarray, k: int) -> np.ndarray:
    """(k, 3) centres of ``points`` (N, 3): farthest-point start from the point nearest the
    mean, then Lloyd rounds (an emptied cell keeps its centre)."""
    first = int(np.argmin(np.linalg.norm(points - points.mean(0), axis=1)))
    chosen = [first]
    dist = np.linalg.norm(points - points[first], axis=1)
    for _ in range(1, k):
        nxt = int(np.argmax(dist))
        chosen.append(nxt)
        dist = np.minimum(dist, np.linalg.norm(points - points[nxt], axis=1))
    centres = points[chosen].copy()
    for _ in range(LLOYD_ROUNDS):
        cell = np.argmin(((points[:, None] - centres[None]) ** 2).sum(-1), axis=1)
        for j in range(k):
            members = points[cell == j]
            if len(members):
                centres[j] = members.mean(0)
    return centres


class LinkPatches:
    """``centres`` (len(CONTACT_LINKS), K, 3): each contact link's patch centres in its frame."""

    def __init__(self, centres: np.ndarray) -> None:
        c = np.asarray(centres, np.float64)
        if c.ndim != 3 or c.shape[0] != len(CONTACT_LINKS) or c.shape[2] != 3 or c.shape[1] < 1:
            raise ValueError(
                f"patch centres: expected shape ({len(CONTACT_LINKS)}, K, 3), got {c.shape}"
            )
        if not np.isfinite(c).all():
            raise ValueError("patch centres: non-finite values")
        self.centres = c

    @property
    def count(self) -> int:
        return int(self.centres.shape[1])

    @classmethod
    def build(cls, count: int) -> LinkPatches:
        """K = ``count`` patches per link from the hand's collision surface."""
        if int(count) < 1:
            raise ValueError(f"contact patches: count must be >= 1, got {count}")
        surface = HandSurface.sample(points_per_link=SURFACE_SAMPLES, seed=0)
        shapes = HandShapes()
        return cls(np.stack([shapes.closest(li, _kmeans(surface.points_local[link], int(count)))
                             for li, link in enumerate(CONTACT_LINKS)]))  # fmt: skip

    def label(self, link: int, local: np.ndarray) -> np.ndarray:
        """(N, 3) points in link ``link``'s frame → (N,) the patch each is nearest to."""
        d = ((np.asarray(local)[:, None] - self.centres[link][None]) ** 2).sum(-1)
        return np.argmin(d, axis=1)

    def local(self, links: Sequence[int], patches: Sequence[int]) -> np.ndarray:
        """(P, 3) the centres of ``patches`` on ``links`` (contact-link indices), link frames."""
        return self.centres[np.asarray(links, np.int64), np.asarray(patches, np.int64)]

    def to_dict(self) -> dict[str, Any]:
        return {"links": list(CONTACT_LINKS), "centres": self.centres.round(7).tolist()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> LinkPatches:
        if not isinstance(data, dict) or "centres" not in data:
            raise ValueError("contact patches: expected a mapping with 'centres'")
        if list(data.get("links", CONTACT_LINKS)) != list(CONTACT_LINKS):
            raise ValueError("contact patches: saved for another list of hand links")
        return cls(np.asarray(data["centres"], np.float64))
