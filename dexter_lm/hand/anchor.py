"""Where the palm must be for the hand's links to touch given points: the anchor solve.

A grasp written as "which links touch the object where" plus the palm's rotation and the
joints fixes the palm's position up to a little: the links must meet their contact points.
:func:`solve_translation` finds that position from the hand's own geometry (its collision
capsules and boxes, moved by forward kinematics) and the points alone; it never looks at the
object. It is the decoding step of the anchored action encoding
(:mod:`dexter_lm.tokenizer.anchored`), in which a model writes only a small residual for the
palm position instead of the position itself.

The solve is a point-to-surface alignment over translation only: start with the contact
links' centres on their points (on average), then repeat: take each link's exact closest
surface point to its point and take a Gauss-Newton step on the point-to-plane distances. With
contacts whose normals span space it converges in a few rounds to the position where every
contact sits on its link's surface; a direction no normal constrains (one contact, or contacts
all facing one way) stays where the start put it, and the residual carries the rest.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import torch

from dexter_lm.grasp.constants import POSE_DIM
from dexter_lm.grasp.rotation import quat_to_matrix
from dexter_lm.hand.kinematics import HandKinematics
from dexter_lm.hand.model import ShadowHand
from dexter_lm.hand.names import CONTACT_LINKS

# links whose frame origins' mean is a pose's grasp middle, the anchor of a grasp that names
# no contact point (it is put at the object's centre)
MIDDLE_LINKS = ("rh_palm", "rh_ffdistal", "rh_mfdistal", "rh_rfdistal", "rh_lfdistal",
                "rh_thdistal")  # fmt: skip
SOLVE_ROUNDS = 16
# the rotation solve (:meth:`AnchorSolver.rotation`): seeded starts spread over SO(3), ICP rounds
# from each, the weight of the prior that the grasp middle sits at the object's centre (it
# fixes the turn about the line through two contacts), and the fewest contact points to solve
ROTATION_STARTS = 48
ROTATION_ROUNDS = 20
CENTRE_PRIOR = 0.05
ROTATION_MIN_CONTACTS = 2
DAMPING = 0.05  # of the normal equations: directions no normal constrains stay put
# the point-to-point patch fit (:meth:`AnchorSolver.fit_points`): iteratively reweighted, each
# contact weighted 1 / (1 + (gap / FIT_SCALE)^2) by its gap after the previous round (Cauchy),
# so that a contact the rest do not agree with (a sampled model's answers carry some) pulls the
# hand less than the ones that do, instead of the least-squares compromise that pushes every
# link off its point; a grasp whose contacts agree keeps weights near 1 and its exact fit
FIT_SCALE = 0.01  # m
FIT_ROUNDS = 8
# the weight of a pinned contact (a user's steering point) in that fit, against at most 1 for
# each of the model's own: in effect a hard constraint, so the hand meets the point and the
# model's contacts settle the rest of the pose about it
PIN_WEIGHT = 100.0
MAX_STEP = 0.01  # m per round: a poorly constrained direction must not run away


@dataclass(frozen=True)
class _Geom:
    kind: int  # mujoco.mjtGeom
    size: np.ndarray  # (3,)
    pos: np.ndarray  # (3,) in the link frame
    rot: np.ndarray  # (3, 3) geom → link frame


class HandShapes:
    """The collision geoms of every contact link, for exact closest points on its surface."""

    def __init__(self, hand: ShadowHand | None = None) -> None:
        hand = hand or ShadowHand()
        m = hand.model
        self.geoms: list[list[_Geom]] = []
        for link in CONTACT_LINKS:
            geoms = []
            for g in hand.collision_geoms[link]:
                geoms.append(
                    _Geom(
                        int(m.geom_type[g]),
                        m.geom_size[g].copy(),
                        m.geom_pos[g].copy(),
                        quat_to_matrix(m.geom_quat[g]),
                    )  # fmt: skip
                )
            self.geoms.append(geoms)
        self.centre = np.stack([np.mean([g.pos for g in gs], axis=0) for gs in self.geoms])

    def closest(self, link: int, points: np.ndarray) -> np.ndarray:
        """(N, 3) points in link ``link``'s frame → (N, 3) closest points on its surface (a
        point inside the link goes to the nearest face)."""
        best = np.full(len(points), np.inf)
        out = np.zeros_like(points)
        for g in self.geoms[link]:
            p = (points - g.pos) @ g.rot  # geom frame
            if g.kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
                r, h = g.size[0], g.size[1]
                axis = np.zeros_like(p)
                axis[:, 2] = np.clip(p[:, 2], -h, h)
                d = p - axis
                n = np.linalg.norm(d, axis=1, keepdims=True)
                d = np.where(n > 1e-12, d / np.maximum(n, 1e-12), [[1.0, 0.0, 0.0]])
                x = axis + r * d
                dist = np.abs(n[:, 0] - r)
            elif g.kind == mujoco.mjtGeom.mjGEOM_BOX:
                e = g.size[:3]
                x = np.clip(p, -e, e)
                inside = np.all(np.abs(p) <= e, axis=1)
                if inside.any():
                    gap = e - np.abs(p[inside])
                    ax = np.argmin(gap, axis=1)
                    xi = p[inside].copy()
                    rows = np.arange(len(xi))
                    xi[rows, ax] = np.sign(xi[rows, ax] + 1e-300) * e[ax]
                    x[inside] = xi
                dist = np.linalg.norm(p - x, axis=1)
            elif g.kind == mujoco.mjtGeom.mjGEOM_SPHERE:
                r = g.size[0]
                n = np.linalg.norm(p, axis=1, keepdims=True)
                x = r * np.where(n > 1e-12, p / np.maximum(n, 1e-12), [[1.0, 0.0, 0.0]])
                dist = np.abs(n[:, 0] - r)
            else:
                raise RuntimeError(f"unsupported collision geom type {g.kind}")
            better = dist < best
            best = np.where(better, dist, best)
            out[better] = (x @ g.rot.T + g.pos)[better]
        return out


def _starts(count: int) -> np.ndarray:
    """(count, 3, 3) rotations spread over SO(3), the same on every machine (a seeded draw of
    unit quaternions; the first is the identity)."""
    q = np.random.default_rng(20260).normal(size=(count, 4))
    q[0] = [1.0, 0.0, 0.0, 0.0]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return quat_to_matrix(q).reshape(count, 3, 3)


class AnchorSolver:
    """Builds the kinematics and shapes once; :meth:`translation` and :meth:`rotation` solve
    batches."""

    def __init__(self, kinematics: HandKinematics | None = None, hand: ShadowHand | None = None):
        self.kin = kinematics or HandKinematics(dtype=torch.float64)
        self.shapes = HandShapes(hand)
        self._middle = [CONTACT_LINKS.index(n) for n in MIDDLE_LINKS]
        self._starts = _starts(ROTATION_STARTS)

    def link_frames(self, joints: np.ndarray) -> np.ndarray:
        """(N, 22) joints → (N, L, 4, 4) each contact link's frame in the palm frame."""
        joints = np.atleast_2d(np.asarray(joints, np.float64))
        q = np.zeros((len(joints), POSE_DIM))
        q[:, 3] = 1.0
        q[:, 7:] = joints
        with torch.no_grad():
            poses = self.kin.forward(torch.as_tensor(q, dtype=self.kin.dtype), CONTACT_LINKS)
        return np.stack([poses[link].double().numpy() for link in CONTACT_LINKS], axis=1)

    def middle(self, frames: np.ndarray) -> np.ndarray:
        """(N, L, 4, 4) link frames → (N, 3) the grasp middle in the palm frame."""
        return frames[:, self._middle][:, :, :3, 3].mean(axis=1)

    def translation(
        self,
        quat: np.ndarray,
        joints: np.ndarray,
        contacts: list[list[tuple[int, np.ndarray]]],
        frames: np.ndarray | None = None,
        rounds: int = SOLVE_ROUNDS,
    ) -> np.ndarray:
        """Palm positions (N, 3) for palm rotations ``quat`` (N, 4) wxyz and ``joints``
        (N, 22) that put each row's contacts — (contact-link index, point) pairs, in the frame
        the positions are wanted in — on their links' surfaces. A row without contacts gets
        the position that puts its grasp middle at the frame's origin. ``frames``: the rows'
        :meth:`link_frames`, when already computed."""
        quat = np.atleast_2d(np.asarray(quat, np.float64))
        n = len(quat)
        if len(contacts) != n:
            raise ValueError(f"contacts: {len(contacts)} lists for {n} poses")
        R = quat_to_matrix(quat).reshape(n, 3, 3)
        frames = self.link_frames(joints) if frames is None else frames
        t = -np.einsum("nij,nj->ni", R, self.middle(frames))
        rows = np.array([r for r, cs in enumerate(contacts) for _ in cs], dtype=np.int64)
        if len(rows) == 0:
            return t
        links = np.array([li for cs in contacts for li, _ in cs], dtype=np.int64)
        points = np.stack([np.asarray(p, np.float64) for cs in contacts for _, p in cs])
        Tl = frames[rows, links]  # (P, 4, 4) link → palm
        Rp = R[rows]
        count = np.bincount(rows, minlength=n).astype(np.float64)
        has = count > 0
        # start: each link's geom centre on its point
        centre = np.einsum("pij,pj->pi", Tl[:, :3, :3], self.shapes.centre[links]) + Tl[:, :3, 3]
        gap = points - np.einsum("pij,pj->pi", Rp, centre)
        t0 = np.zeros((n, 3))
        np.add.at(t0, rows, gap)
        t[has] = t0[has] / count[has, None]
        for _ in range(rounds):
            # contact points in each link's frame, their closest surface points, the gaps
            u = np.einsum("pji,pj->pi", Rp, points - t[rows])  # palm frame
            local = np.einsum("pji,pj->pi", Tl[:, :3, :3], u - Tl[:, :3, 3])
            near = np.zeros_like(local)
            for li in np.unique(links):
                sel = links == li
                near[sel] = self.shapes.closest(int(li), local[sel])
            x = np.einsum("pij,pj->pi", Tl[:, :3, :3], near) + Tl[:, :3, 3]
            gap = np.einsum("pij,pj->pi", Rp, u - x)  # object frame, along the surface normal
            # Gauss-Newton on point-to-plane distances: each gap constrains the palm only along
            # its normal, so the step is (sum n n^T)^-1 sum gap (damped where the normals leave
            # a direction free: that direction is left where the start put it)
            size = np.linalg.norm(gap, axis=1, keepdims=True)
            normal = np.where(size > 1e-12, gap / np.maximum(size, 1e-12), 0.0)
            A = np.zeros((n, 3, 3))
            np.add.at(A, rows, normal[:, :, None] * normal[:, None, :])
            b = np.zeros((n, 3))
            np.add.at(b, rows, gap)
            A += DAMPING * np.eye(3)
            step = np.linalg.solve(A[has], b[has][..., None])[..., 0]
            norm = np.linalg.norm(step, axis=1, keepdims=True)
            t[has] += step * np.minimum(1.0, MAX_STEP / np.maximum(norm, 1e-12))
        return t

    def rotation(
        self,
        joints: np.ndarray,
        contacts: list[list[tuple[int, np.ndarray]]],
        frames: np.ndarray | None = None,
        rounds: int = ROTATION_ROUNDS,
    ) -> np.ndarray:
        """Palm rotations (N, 3, 3) that let the hand with ``joints`` (N, 22) touch each row's
        contacts — (contact-link index, point) pairs, in a frame centred on the object — with
        those links: rigid ICP of the links' surfaces onto the points (each link's closest
        surface point to its contact, then the best rotation and shift, Kabsch), from
        :data:`ROTATION_STARTS` fixed starts, the one with the smallest gaps kept. A weak prior
        puts the grasp middle at the frame's origin (the object's centre), so two contacts fix
        the turn about their line. A row with fewer than :data:`ROTATION_MIN_CONTACTS`
        contacts gets the identity. The object's surface is never read."""
        joints = np.atleast_2d(np.asarray(joints, np.float64))
        n = len(joints)
        if len(contacts) != n:
            raise ValueError(f"contacts: {len(contacts)} lists for {n} poses")
        out = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
        solve = [r for r, cs in enumerate(contacts) if len(cs) >= ROTATION_MIN_CONTACTS]
        if not solve:
            return out
        frames = self.link_frames(joints) if frames is None else frames
        S = len(self._starts)
        m = len(solve)
        rows = np.array([j for j, r in enumerate(solve) for _ in contacts[r]], dtype=np.int64)
        links = np.array([li for r in solve for li, _ in contacts[r]], dtype=np.int64)
        points = np.stack([np.asarray(p, np.float64) for r in solve for _, p in contacts[r]])
        Tl = frames[np.asarray(solve)[rows], links]  # (P, 4, 4) link → palm
        mid = self.middle(frames[solve])  # (m, 3) palm frame
        # candidate (row, start) pairs; every contact once per start
        R = np.broadcast_to(self._starts, (m, S, 3, 3)).copy()
        centre = np.einsum("pij,pj->pi", Tl[:, :3, :3], self.shapes.centre[links]) + Tl[:, :3, 3]
        a = np.broadcast_to(centre[:, None], (len(rows), S, 3)).copy()  # (P, S, 3) palm frame
        count = np.bincount(rows, minlength=m).astype(np.float64)
        c_mean = np.zeros((m, 3))
        np.add.at(c_mean, rows, points)
        c_mean /= count[:, None]
        a_mean = np.zeros((m, S, 3))
        np.add.at(a_mean, rows, a)
        a_mean /= count[:, None, None]
        t = c_mean[:, None] - np.einsum("msij,msj->msi", R, a_mean)
        w_sum = count + CENTRE_PRIOR
        for it in range(rounds + 1):
            if it:
                # the contacts in each link's frame, their closest points on the link
                u = np.einsum("psji,psj->psi", R[rows], points[:, None] - t[rows])  # palm
                local = np.einsum("pji,psj->psi", Tl[:, :3, :3], u - Tl[:, None, :3, 3])
                near = np.empty_like(local)
                for li in np.unique(links):
                    sel = links == li
                    near[sel] = self.shapes.closest(int(li), local[sel].reshape(-1, 3)).reshape(
                        -1, S, 3
                    )
                a = np.einsum("pij,psj->psi", Tl[:, :3, :3], near) + Tl[:, None, :3, 3]
            # weighted Kabsch per candidate: contacts weight 1, the middle → origin prior
            sa = np.zeros((m, S, 3))
            np.add.at(sa, rows, a)
            sa += CENTRE_PRIOR * mid[:, None]
            sc = np.zeros((m, 3))
            np.add.at(sc, rows, points)
            ca, cc = sa / w_sum[:, None, None], sc / w_sum[:, None]
            H = np.zeros((m, S, 3, 3))
            np.add.at(H, rows, points[:, None, :, None] * a[:, :, None, :])
            H -= w_sum[:, None, None, None] * cc[:, None, :, None] * ca[:, :, None, :]
            U, _, Vt = np.linalg.svd(H)
            d = np.sign(np.linalg.det(U @ Vt))
            D = np.broadcast_to(np.eye(3), H.shape).copy()
            D[..., 2, 2] = d
            R = U @ D @ Vt
            t = cc[:, None] - np.einsum("msij,msj->msi", R, ca)
        resid = points[:, None] - (np.einsum("psij,psj->psi", R[rows], a) + t[rows])
        cost = np.zeros((m, S))
        np.add.at(cost, rows, (resid**2).sum(-1))
        cost += CENTRE_PRIOR * ((np.einsum("msij,mj->msi", R, mid) + t) ** 2).sum(-1)
        best = np.argmin(cost, axis=1)
        out[solve] = R[np.arange(m), best]
        return out

    def _palm_points(self, frames: np.ndarray, links: np.ndarray, local: list) -> np.ndarray:
        """(P, 3) link-frame points ``local`` of ``links`` in the palm frame, for one pose's
        link frames (L, 4, 4)."""
        Tl = frames[links]
        loc = np.stack([np.asarray(x, np.float64) for x in local])
        return np.einsum("pij,pj->pi", Tl[:, :3, :3], loc) + Tl[:, :3, 3]

    def fit_points(
        self,
        joints: np.ndarray,
        contacts: list[list[tuple[int, np.ndarray]]],
        targets: list[list[np.ndarray]],
        frames: np.ndarray | None = None,
        fixed: list[np.ndarray] | None = None,
    ) -> np.ndarray:
        """Palm rotations (N, 3, 3) that put given points of the links onto the contacts,
        point to point: ``targets[r][k]`` (3,) is the point of contact k's link, in that
        link's frame, that touches contact k's point (a contact patch's centre,
        :mod:`dexter_lm.hand.patches`). Weighted Kabsch in closed form, with the same weak
        prior as :meth:`rotation` (the grasp middle at the frame's origin), so two contacts
        fix the turn about their line, reweighted :data:`FIT_ROUNDS` times by each contact's
        gap (:data:`FIT_SCALE`). A row with fewer than :data:`ROTATION_MIN_CONTACTS`
        contacts gets the identity. ``fixed[r]`` (bool, one per contact) pins contacts: a
        user's steering points, weighted :data:`PIN_WEIGHT` and never reweighted, so the hand
        meets them even where the model's own contacts disagree. The position for a rotation is
        :meth:`fit_translation`."""
        joints = np.atleast_2d(np.asarray(joints, np.float64))
        n = len(joints)
        if len(contacts) != n or len(targets) != n:
            raise ValueError(f"contacts / targets: {len(contacts)} / {len(targets)} lists for "
                             f"{n} poses")  # fmt: skip
        frames = self.link_frames(joints) if frames is None else frames
        mid = self.middle(frames)  # (N, 3) palm frame
        R = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
        for r, (cs, ts) in enumerate(zip(contacts, targets, strict=True)):
            if len(cs) != len(ts):
                raise ValueError(f"row {r}: {len(cs)} contacts but {len(ts)} target points")
            if len(cs) < ROTATION_MIN_CONTACTS:
                continue
            links = np.array([li for li, _ in cs], dtype=np.int64)
            p = np.stack([np.asarray(x, np.float64) for _, x in cs])  # object side
            a = self._palm_points(frames[r], links, ts)
            P = np.vstack([p, np.zeros(3)])
            A = np.vstack([a, mid[r]])
            keep = _fixed_row(fixed, r, len(p))
            w = np.where(keep, PIN_WEIGHT, 1.0)
            for _ in range(FIT_ROUNDS):
                Rr, t = _kabsch(P, A, np.r_[w, CENTRE_PRIOR])
                w = np.where(keep, PIN_WEIGHT, _cauchy(np.linalg.norm(a @ Rr.T + t - p, axis=1)))
            R[r] = _kabsch(P, A, np.r_[w, CENTRE_PRIOR])[0]
        return R

    def fit_translation(
        self,
        quat: np.ndarray,
        joints: np.ndarray,
        contacts: list[list[tuple[int, np.ndarray]]],
        targets: list[list[np.ndarray]],
        frames: np.ndarray | None = None,
        fixed: list[np.ndarray] | None = None,
    ) -> np.ndarray:
        """Palm positions (N, 3) for rotations ``quat`` (N, 4) that put the links' given
        points (``targets``, as in :meth:`fit_points`) onto the contacts, point to point (the
        mean offset, reweighted as :meth:`fit_points` reweights, ``fixed`` as there). A row
        with fewer than :data:`ROTATION_MIN_CONTACTS` contacts gets :meth:`translation`'s
        answer (one point onto its link's surface, or none: the middle at the origin)."""
        quat = np.atleast_2d(np.asarray(quat, np.float64))
        n = len(quat)
        frames = self.link_frames(joints) if frames is None else frames
        few = [r for r in range(n) if len(contacts[r]) < ROTATION_MIN_CONTACTS]
        t = np.zeros((n, 3))
        if few:
            t[few] = self.translation(quat[few], np.atleast_2d(joints)[few],
                                      [contacts[r] for r in few], frames[few])  # fmt: skip
        R = quat_to_matrix(quat).reshape(n, 3, 3)
        for r in range(n):
            if len(contacts[r]) < ROTATION_MIN_CONTACTS:
                continue
            links = np.array([li for li, _ in contacts[r]], dtype=np.int64)
            p = np.stack([np.asarray(x, np.float64) for _, x in contacts[r]])
            gap = p - self._palm_points(frames[r], links, targets[r]) @ R[r].T
            keep = _fixed_row(fixed, r, len(p))
            w = np.where(keep, PIN_WEIGHT, 1.0)
            for _ in range(FIT_ROUNDS):
                t[r] = (w[:, None] * gap).sum(0) / w.sum()
                w = np.where(keep, PIN_WEIGHT, _cauchy(np.linalg.norm(gap - t[r], axis=1)))
            t[r] = (w[:, None] * gap).sum(0) / w.sum()
        return t


def _kabsch(P: np.ndarray, A: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rotation R and shift t minimising sum w |R A + t - P|^2 (rows of points)."""
    cp = (w[:, None] * P).sum(0) / w.sum()
    ca = (w[:, None] * A).sum(0) / w.sum()
    H = ((P - cp) * w[:, None]).T @ (A - ca)
    U, _, Vt = np.linalg.svd(H)
    D = np.eye(3)
    D[2, 2] = np.sign(np.linalg.det(U @ Vt))
    R = U @ D @ Vt
    return R, cp - R @ ca


def _fixed_row(fixed: list[np.ndarray] | None, r: int, count: int) -> np.ndarray:
    """Row r's pinned contacts (none where ``fixed`` is None)."""
    if fixed is None:
        return np.zeros(count, bool)
    keep = np.asarray(fixed[r], bool)
    if keep.shape != (count,):
        raise ValueError(f"fixed: row {r} marks {keep.size} contacts, it has {count}")
    return keep


def _cauchy(gap: np.ndarray) -> np.ndarray:
    """Each contact's weight for its gap (m): 1 at none, 1/2 at :data:`FIT_SCALE`."""
    return 1.0 / (1.0 + (gap / FIT_SCALE) ** 2)
