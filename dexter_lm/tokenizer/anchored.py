"""The anchored action encoding: a grasp written relative to the contacts before it.

In the paper's format the action section carries the palm position in the object frame, which
a small model learns only to a few centimetres. In the anchored layout (``anchored29`` in the
spec) the answer is written in the order contacts → palm rotation → joints → position, and the
position is only a residual ``r`` in the palm frame:

    t = t_anchor(contacts, R, q) + R r

where ``t_anchor`` (:class:`~dexter_lm.hand.anchor.AnchorSolver`) is the palm position that
puts the contacts written (the links and their points, those with a position) on their links'
surfaces, for the rotation ``R`` and joints ``q`` written. The object's geometry enters only
through the contact points the model wrote; decoding reads nothing of the object. A grasp that
names no contact point is anchored at the object's centre (its grasp middle there), and ``r``
then carries the whole position.

In the solved layout (``solved29``) the rotation is anchored too, and the answer is written
contacts → joints → rotation → position:

    R = R_anchor(contacts, q) R_res,    t = t_anchor(contacts, R, q) + R r

where ``R_anchor`` (:meth:`~dexter_lm.hand.anchor.AnchorSolver.rotation`) is the palm rotation
that lets the hand with the joints written touch the contacts written with the links named
(rigid ICP of the links' surfaces onto the points). The model then writes a correction
``R_res`` near the identity instead of a rotation anywhere in SO(3): the contacts and the
grasp's shape (the joints) already fix most of the hand's orientation, the way DRO-Grasp
solves its pose from predicted hand-object distances.

Vectors here are in the frame the contacts are given in (the processor's centred frame).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from dexter_lm.grasp.constants import POSE_DIM
from dexter_lm.grasp.rotation import canonical_quat, matrix_to_quat, quat_to_matrix
from dexter_lm.hand.anchor import AnchorSolver
from dexter_lm.hand.names import CONTACT_LINKS

ANCHORED_LAYOUT = "anchored29"
SOLVED_LAYOUT = "solved29"
Contacts = Sequence[tuple[str, "np.ndarray | None"]]
# where the model's own correction sits in an anchored vector: the position residual (both
# layouts) and the rotation correction (solved29)
RESIDUAL = slice(26, 29)
TURN = slice(22, 26)


def _anchors(contacts: Contacts) -> list[tuple[int, np.ndarray]]:
    """The contacts the solve can use: a link with a collision surface and a point."""
    return [
        (CONTACT_LINKS.index(link), np.asarray(xyz, np.float64))
        for link, xyz in contacts
        if xyz is not None and link in CONTACT_LINKS
    ]


def _key(joints: np.ndarray, anchors: list[tuple[int, np.ndarray]]) -> bytes:
    return joints.tobytes() + b"".join(bytes([li]) + p.tobytes() for li, p in anchors)


class AnchoredEncoding:
    """dexter29 ↔ anchored29 (or solved29: ``layout``), given each grasp's contacts. Link
    frames and solved rotations are cached (per joint vector, per joints and contacts): a
    training set encodes the same grasps epoch after epoch."""

    def __init__(
        self,
        solver: AnchorSolver | None = None,
        cache_size: int = 200_000,
        layout: str = ANCHORED_LAYOUT,
    ) -> None:
        if layout not in (ANCHORED_LAYOUT, SOLVED_LAYOUT):
            raise ValueError(f"layout: {layout!r} is not an anchored layout")
        self.solver = solver or AnchorSolver()
        self.layout = layout
        self._frames: dict[bytes, np.ndarray] = {}
        self._rotations: dict[bytes, np.ndarray] = {}
        self._cache_size = cache_size

    @property
    def solves_rotation(self) -> bool:
        return self.layout == SOLVED_LAYOUT

    def rotation_anchor(self, joints: np.ndarray, contacts: Sequence[Contacts]) -> np.ndarray:
        """(N, 3, 3) rotations the solve puts the hand in for joints (N, 22) and contacts."""
        joints = np.ascontiguousarray(np.atleast_2d(joints), dtype=np.float64)
        anchors = [_anchors(c) for c in contacts]
        keys = [_key(j, a) for j, a in zip(joints, anchors)]
        missing = [i for i, k in enumerate(keys) if k not in self._rotations]
        if missing:
            got = self.solver.rotation(
                joints[missing], [anchors[i] for i in missing], self._link_frames(joints[missing])
            )
            if len(self._rotations) + len(missing) > self._cache_size:
                self._rotations.clear()
            for i, r in zip(missing, got):
                self._rotations[keys[i]] = r
        return np.stack([self._rotations[k] for k in keys])

    def _link_frames(self, joints: np.ndarray) -> np.ndarray:
        keys = [j.tobytes() for j in joints]
        missing = [i for i, k in enumerate(keys) if k not in self._frames]
        if missing:
            got = self.solver.link_frames(joints[missing])
            if len(self._frames) + len(missing) > self._cache_size:
                self._frames.clear()
            for i, f in zip(missing, got):
                self._frames[keys[i]] = f
        return np.stack([self._frames[k] for k in keys])

    def anchor(self, quat: np.ndarray, joints: np.ndarray, contacts: Sequence[Contacts]):
        """(N, 3) anchor positions for rotations (N, 4) and joints (N, 22)."""
        joints = np.ascontiguousarray(np.atleast_2d(joints), dtype=np.float64)
        frames = self._link_frames(joints)
        return self.solver.translation(quat, joints, [_anchors(c) for c in contacts], frames)

    def encode(self, actions: np.ndarray, contacts: Sequence[Contacts]) -> np.ndarray:
        """(N, 29) dexter29 grasps and their contacts → (N, 29) anchored29 vectors."""
        a = np.atleast_2d(np.asarray(actions, np.float64))
        if a.shape[1] != POSE_DIM:
            raise ValueError(f"actions: expected shape (N, {POSE_DIM}), got {a.shape}")
        quat = canonical_quat(a[:, 3:7])
        t0 = self.anchor(quat, a[:, 7:], contacts)
        R = quat_to_matrix(quat).reshape(-1, 3, 3)
        residual = np.einsum("nji,nj->ni", R, a[:, :3] - t0)  # palm frame
        if self.solves_rotation:
            Ra = self.rotation_anchor(a[:, 7:], contacts)
            turn = matrix_to_quat(np.einsum("nji,njk->nik", Ra, R)).reshape(-1, 4)
            return np.concatenate([a[:, 7:], turn, residual], axis=1)
        return np.concatenate([quat, a[:, 7:], residual], axis=1)

    def without_correction(self, anchored: np.ndarray) -> np.ndarray:
        """(N, 29) anchored vectors with what the model writes beyond the solve set to none:
        no position residual and, in the solved layout, no rotation correction (decoded, it is
        the pose the solve alone gives for the contacts and joints)."""
        v = np.atleast_2d(np.asarray(anchored, np.float64)).copy()
        v[:, RESIDUAL] = 0.0
        if self.solves_rotation:
            v[:, TURN] = [1.0, 0.0, 0.0, 0.0]
        return v

    def decode(self, anchored: np.ndarray, contacts: Sequence[Contacts]) -> np.ndarray:
        """(N, 29) anchored29 vectors and the contacts written with them → (N, 29) dexter29."""
        v = np.atleast_2d(np.asarray(anchored, np.float64))
        if v.shape[1] != POSE_DIM:
            raise ValueError(f"anchored actions: expected shape (N, {POSE_DIM}), got {v.shape}")
        if self.solves_rotation:
            joints, quat = v[:, :22], v[:, TURN].copy()
        else:
            quat, joints = v[:, :4].copy(), v[:, 4:26]
        tiny = np.linalg.norm(quat, axis=1) < 1e-6
        quat[tiny] = [1.0, 0.0, 0.0, 0.0]
        quat = canonical_quat(quat)
        if self.solves_rotation:
            Ra = self.rotation_anchor(joints, contacts)
            R = np.einsum("nij,njk->nik", Ra, quat_to_matrix(quat).reshape(-1, 3, 3))
            quat = matrix_to_quat(R).reshape(-1, 4)
        t0 = self.anchor(quat, joints, contacts)
        R = quat_to_matrix(quat).reshape(-1, 3, 3)
        t = t0 + np.einsum("nij,nj->ni", R, v[:, RESIDUAL])
        return np.concatenate([t, quat, joints], axis=1)
