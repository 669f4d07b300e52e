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

With contact patches (:mod:`dexter_lm.hand.patches`), each contact also names where on its
link it sits, and ``R_anchor`` and ``t_anchor`` put those patches' centres onto the contact
points (a point-to-point fit, reweighted so that a contact the others disagree with pulls
less, :meth:`AnchorSolver.fit_points` and :meth:`~AnchorSolver.fit_translation`), where the
points alone leave the hand free to slide.
The patches of a training grasp are read off its own pose
(:meth:`AnchoredEncoding.patch_labels`); a model writes them as tokens after each contact.

Vectors here are in the frame the contacts are given in (the processor's centred frame).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from dexter_lm.grasp.constants import POSE_DIM
from dexter_lm.grasp.rotation import canonical_quat, matrix_to_quat, quat_to_matrix
from dexter_lm.hand.anchor import AnchorSolver
from dexter_lm.hand.names import CONTACT_LINKS
from dexter_lm.hand.patches import LinkPatches

ANCHORED_LAYOUT = "anchored29"
SOLVED_LAYOUT = "solved29"
Contacts = Sequence[tuple[str, "np.ndarray | None"]]
Patches = Sequence["int | None"]  # per contact: its patch, None where it has no point
# where the model's own correction sits in an anchored vector: the position residual (both
# layouts) and the rotation correction (solved29)
RESIDUAL = slice(26, 29)
TURN = slice(22, 26)


def _solvable(link: str, xyz) -> bool:
    """Whether the solve can use a contact: a link with a collision surface, and a point."""
    return xyz is not None and link in CONTACT_LINKS


def _anchors(contacts: Contacts) -> list[tuple[int, np.ndarray]]:
    """The contacts the solve can use: a link with a collision surface and a point."""
    return [
        (CONTACT_LINKS.index(link), np.asarray(xyz, np.float64))
        for link, xyz in contacts
        if _solvable(link, xyz)
    ]


def _anchor_patches(contacts: Contacts, patches: Patches | None) -> list[int] | None:
    """The patches of the contacts :func:`_anchors` keeps, in its order (None: no patches)."""
    if patches is None:
        return None
    if len(patches) != len(contacts):
        raise ValueError(f"patches: {len(patches)} for {len(contacts)} contacts")
    out = []
    for (link, xyz), k in zip(contacts, patches):
        if not _solvable(link, xyz):
            continue
        if k is None:
            raise ValueError(f"patches: contact {link!r} has a point but no patch")
        out.append(int(k))
    return out


def _pinned(contacts: Contacts, flags: Sequence[bool]) -> np.ndarray:
    """Of the contacts :func:`_anchors` keeps, in its order, those a flag marks (``flags[i]``
    for written contact i, none past the flags' end)."""
    return np.array(
        [i < len(flags) and bool(flags[i]) for i, (link, xyz) in enumerate(contacts)
         if _solvable(link, xyz)],
        dtype=bool,
    )  # fmt: skip


def _fixed(contacts: Sequence[Contacts], pinned) -> list[np.ndarray] | None:
    """Per row, which of the contacts the solve keeps are pinned (None: none)."""
    if pinned is None or not any(any(f) for f in pinned):
        return None
    if len(pinned) != len(contacts):
        raise ValueError(f"pinned: {len(pinned)} lists for {len(contacts)} rows")
    return [_pinned(c, f) for c, f in zip(contacts, pinned)]


def _key(
    joints: np.ndarray, anchors: list[tuple[int, np.ndarray]], patches=None, pinned=None
) -> bytes:
    key = joints.tobytes() + b"".join(bytes([li]) + p.tobytes() for li, p in anchors)
    key = key if patches is None else key + b"|" + bytes(patches)
    return key if pinned is None else key + b"#" + pinned.tobytes()


class AnchoredEncoding:
    """dexter29 ↔ anchored29 (or solved29: ``layout``), given each grasp's contacts. Link
    frames and solved rotations are cached (per joint vector, per joints and contacts): a
    training set encodes the same grasps epoch after epoch."""

    def __init__(
        self,
        solver: AnchorSolver | None = None,
        cache_size: int = 200_000,
        layout: str = ANCHORED_LAYOUT,
        patches: LinkPatches | None = None,
    ) -> None:
        if layout not in (ANCHORED_LAYOUT, SOLVED_LAYOUT):
            raise ValueError(f"layout: {layout!r} is not an anchored layout")
        if patches is not None and layout != SOLVED_LAYOUT:
            raise ValueError(f"patches: contact patches need the {SOLVED_LAYOUT} layout, not "
                             f"{layout!r}")  # fmt: skip
        self.solver = solver or AnchorSolver()
        self.layout = layout
        self.patches = patches
        self._frames: dict[bytes, np.ndarray] = {}
        self._rotations: dict[bytes, np.ndarray] = {}
        self._cache_size = cache_size

    @property
    def solves_rotation(self) -> bool:
        return self.layout == SOLVED_LAYOUT

    def _patch_list(self, contacts: Sequence[Contacts], patches) -> list:
        if self.patches is None:
            if patches is not None:
                raise ValueError("patches: this encoding has no contact patches")
            return [None] * len(contacts)
        if patches is None:
            raise ValueError("patches: an encoding with contact patches needs each row's patches")
        if len(patches) != len(contacts):
            raise ValueError(f"patches: {len(patches)} lists for {len(contacts)} rows")
        return [_anchor_patches(c, p) for c, p in zip(contacts, patches)]

    def patch_labels(self, actions: np.ndarray, contacts: Sequence[Contacts]) -> list[list]:
        """Each contact's patch on its link at the grasp's own pose: (N, 29) dexter29 grasps
        and their contacts → per row, per contact, the patch nearest the point (None for a
        contact without a point or a link without a surface)."""
        if self.patches is None:
            raise ValueError("patch_labels: this encoding has no contact patches")
        a = np.atleast_2d(np.asarray(actions, np.float64))
        R = quat_to_matrix(canonical_quat(a[:, 3:7])).reshape(-1, 3, 3)
        frames = self._link_frames(np.ascontiguousarray(a[:, 7:]))
        out = []
        for r, cs in enumerate(contacts):
            row = []
            for link, xyz in cs:
                if not _solvable(link, xyz):
                    row.append(None)
                    continue
                li = CONTACT_LINKS.index(link)
                T = frames[r, li]
                u = R[r].T @ (np.asarray(xyz, np.float64) - a[r, :3])  # palm frame
                local = T[:3, :3].T @ (u - T[:3, 3])
                row.append(int(self.patches.label(li, local[None])[0]))
            out.append(row)
        return out

    def rotation_anchor(
        self,
        joints: np.ndarray,
        contacts: Sequence[Contacts],
        patches=None,
        pinned: Sequence[Sequence[bool]] | None = None,
    ) -> np.ndarray:
        """(N, 3, 3) rotations the solve puts the hand in for joints (N, 22) and contacts (and,
        with contact patches, each contact's patch; ``pinned[r][i]`` pins a contact in the
        fit, :meth:`AnchorSolver.fit_points`)."""
        joints = np.ascontiguousarray(np.atleast_2d(joints), dtype=np.float64)
        anchors = [_anchors(c) for c in contacts]
        plist = self._patch_list(contacts, patches)
        fixed = _fixed(contacts, pinned)
        keys = [_key(j, a, p, None if fixed is None else fixed[r])
                for r, (j, a, p) in enumerate(zip(joints, anchors, plist))]  # fmt: skip
        missing = [i for i, k in enumerate(keys) if k not in self._rotations]
        if missing:
            frames = self._link_frames(joints[missing])
            if self.patches is None:
                got = self.solver.rotation(joints[missing], [anchors[i] for i in missing], frames)
            else:
                targets = self._targets([anchors[i] for i in missing], [plist[i] for i in missing])
                got = self.solver.fit_points(
                    joints[missing], [anchors[i] for i in missing], targets, frames,
                    None if fixed is None else [fixed[i] for i in missing],
                )  # fmt: skip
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

    def anchor(
        self,
        quat: np.ndarray,
        joints: np.ndarray,
        contacts: Sequence[Contacts],
        patches=None,
        pinned: Sequence[Sequence[bool]] | None = None,
    ):
        """(N, 3) anchor positions for rotations (N, 4) and joints (N, 22) (with contact
        patches: the point-to-point fit of the patches' centres onto the points, the
        ``pinned`` contacts pinned, as in :meth:`rotation_anchor`)."""
        joints = np.ascontiguousarray(np.atleast_2d(joints), dtype=np.float64)
        frames = self._link_frames(joints)
        anchors = [_anchors(c) for c in contacts]
        if self.patches is None:
            return self.solver.translation(quat, joints, anchors, frames)
        targets = self._targets(anchors, self._patch_list(contacts, patches))
        fixed = _fixed(contacts, pinned)
        return self.solver.fit_translation(quat, joints, anchors, targets, frames, fixed)

    def _targets(self, anchors: list, plist: list) -> list[list[np.ndarray]]:
        """Each anchor's patch centre in its link's frame."""
        return [list(self.patches.local([li for li, _ in a], p)) for a, p in zip(anchors, plist)]

    def encode(self, actions: np.ndarray, contacts: Sequence[Contacts], patches=None) -> np.ndarray:
        """(N, 29) dexter29 grasps and their contacts → (N, 29) anchored29 vectors. With
        contact patches, ``patches`` (per row, per contact) default to the grasps' own
        (:meth:`patch_labels`)."""
        a = np.atleast_2d(np.asarray(actions, np.float64))
        if a.shape[1] != POSE_DIM:
            raise ValueError(f"actions: expected shape (N, {POSE_DIM}), got {a.shape}")
        quat = canonical_quat(a[:, 3:7])
        if self.patches is not None and patches is None:
            patches = self.patch_labels(a, contacts)
        t0 = self.anchor(quat, a[:, 7:], contacts, patches)
        R = quat_to_matrix(quat).reshape(-1, 3, 3)
        residual = np.einsum("nji,nj->ni", R, a[:, :3] - t0)  # palm frame
        if self.solves_rotation:
            Ra = self.rotation_anchor(a[:, 7:], contacts, patches)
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

    def decode(
        self,
        anchored: np.ndarray,
        contacts: Sequence[Contacts],
        patches=None,
        pinned: Sequence[Sequence[bool]] | None = None,
    ) -> np.ndarray:
        """(N, 29) anchored29 vectors and the contacts written with them (and, with contact
        patches, their patches) → (N, 29) dexter29. ``pinned[r][i]`` marks row r's contact i
        as a user's (a steering contact with its point given), which the patch fit pins
        (:data:`~dexter_lm.hand.anchor.PIN_WEIGHT`): the hand meets it even where the model's
        own contacts disagree."""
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
            Ra = self.rotation_anchor(joints, contacts, patches, pinned)
            R = np.einsum("nij,njk->nik", Ra, quat_to_matrix(quat).reshape(-1, 3, 3))
            quat = matrix_to_quat(R).reshape(-1, 4)
        t0 = self.anchor(quat, joints, contacts, patches, pinned)
        R = quat_to_matrix(quat).reshape(-1, 3, 3)
        t = t0 + np.einsum("nij,nj->ni", R, v[:, RESIDUAL])
        return np.concatenate([t, quat, joints], axis=1)
