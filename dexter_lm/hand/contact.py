"""Hand–object proximity with MuJoCo's own collision engine.

One compiled scene holds the hand (its capsule/box collision geoms) and the object as convex
mesh pieces. For a grasp, ``mj_kinematics`` + ``mj_collision`` with a margin on the object
geoms returns every hand-geom/piece pair closer than the margin, with signed distance (negative
= penetration depth), the witness points and the normal. Per link we keep the closest pair.
This is the distance the simulator itself sees, so the contact annotation, ``dexter inspect``
and the evaluator's penetration pre-check agree with the physics by construction.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import mujoco
import numpy as np
import trimesh

from dexter_lm.grasp.grasp import POSE_DIM, check_array
from dexter_lm.hand.mjcf import HandModelOptions, hand_xml_path
from dexter_lm.hand.names import CONTACT_LINKS

FAR = np.inf


@dataclass
class ProximityResult:
    """Per grasp (N) and contact link (L = 17, :data:`CONTACT_LINKS` order).

    ``distance`` (N, L): signed distance of the link to the object, ``inf`` beyond the margin;
    ``object_point`` (N, L, 3): closest point on the object surface (object frame), NaN if far;
    ``normal`` (N, L, 3): unit normal at that point pointing from the hand into the object;
    ``self_penetration`` (N,): deepest hand–hand overlap among the model's self-collision pairs
    (0 if none); ``self_penetration_link`` (N, L): the same per link involved.
    """

    distance: np.ndarray
    object_point: np.ndarray
    normal: np.ndarray
    self_penetration: np.ndarray
    self_penetration_link: np.ndarray | None = None

    @property
    def max_penetration(self) -> np.ndarray:  # (N,) depth ≥ 0 of the hand into the object
        return np.clip(-np.min(self.distance, axis=1), 0.0, None)

    def links_within(self, threshold: float) -> np.ndarray:  # (N, L) bool
        return self.distance <= threshold


def add_object_pieces(
    spec: mujoco.MjSpec,
    pieces: list[tuple[np.ndarray, np.ndarray]],
    *,
    body: mujoco.MjsBody | None = None,
    margin: float = 0.0,
    prefix: str = "object",
    rgba: tuple[float, float, float, float] = (0.85, 0.55, 0.3, 1.0),
) -> list[str]:
    """Add convex mesh pieces (object frame) as geoms of ``body`` (world if None)."""
    parent = spec.worldbody if body is None else body
    names = []
    for i, (v, f) in enumerate(pieces):
        name = f"{prefix}_{i}"
        spec.add_mesh(name=name, uservert=np.asarray(v, np.float64).ravel(),
                      userface=np.asarray(f, np.int32).ravel())  # fmt: skip
        parent.add_geom(
            name=name,
            type=mujoco.mjtGeom.mjGEOM_MESH,
            meshname=name,
            contype=0,
            conaffinity=1,
            margin=margin,
            group=2,
            rgba=rgba,
        )
        names.append(name)
    return names


class HandObjectProximity:
    """Closest distances between each hand link and one object (convex pieces, object frame)."""

    def __init__(
        self,
        pieces: list[tuple[np.ndarray, np.ndarray]],
        margin: float = 0.02,
        options: HandModelOptions = HandModelOptions(visual_meshes=False),
    ) -> None:
        self._pieces = [(np.asarray(v, np.float64), np.asarray(f)) for v, f in pieces]
        spec = mujoco.MjSpec.from_file(str(hand_xml_path(options)))
        self.object_geom_names = add_object_pieces(spec, pieces, margin=margin)
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        m = self.model
        link_index = {link: i for i, link in enumerate(CONTACT_LINKS)}
        # geom id → contact-link index (hand), -2 for object pieces, -1 otherwise
        self._geom_role = np.full(m.ngeom, -1, dtype=np.int64)
        for g in range(m.ngeom):
            body = m.body(m.geom_bodyid[g]).name
            if m.geom(g).name in self.object_geom_names:
                self._geom_role[g] = -2
            elif body in link_index and (m.geom_contype[g] or m.geom_conaffinity[g]):
                self._geom_role[g] = link_index[body]

    @cached_property
    def centre(self) -> np.ndarray:
        """(3,) the object's centre of mass at uniform density (object frame): the point the
        simulator loads, about which force closure's torques are taken."""
        total, moment = 0.0, np.zeros(3)
        for v, f in self._pieces:
            hull = trimesh.Trimesh(v, f, process=False).convex_hull
            vol = float(hull.volume)
            if vol > 0:
                total += vol
                moment += vol * np.asarray(hull.center_mass, np.float64)
        if total <= 0:
            every = np.concatenate([np.asarray(v, np.float64) for v, _ in self._pieces])
            return (every.min(0) + every.max(0)) / 2
        return moment / total

    def query(self, qpos: np.ndarray) -> ProximityResult:
        qpos = check_array("qpos", np.atleast_2d(qpos), (None, POSE_DIM))
        n, nl = len(qpos), len(CONTACT_LINKS)
        dist = np.full((n, nl), FAR)
        point = np.full((n, nl, 3), np.nan)
        normal = np.full((n, nl, 3), np.nan)
        self_pen = np.zeros(n)
        self_link = np.zeros((n, nl))
        m, d, role = self.model, self.data, self._geom_role
        # the contact lists of all poses gathered as arrays and reduced in one pass: a Python
        # object per contact, or numpy calls per pose, cost more than the collision itself
        poses, geom1, geom2, c_dist, frame, pos = [], [], [], [], [], []
        for i in range(n):
            d.qpos[:] = qpos[i]
            mujoco.mj_kinematics(m, d)
            mujoco.mj_collision(m, d)
            if d.ncon:
                con = d.contact
                poses.append(np.full(d.ncon, i))
                geom1.append(con.geom1.copy())
                geom2.append(con.geom2.copy())
                c_dist.append(con.dist.copy())
                frame.append(con.frame[:, :3].copy())
                pos.append(con.pos.copy())
        if not poses:
            return ProximityResult(dist, point, normal, self_pen, self_link)
        pose = np.concatenate(poses)
        r1, r2 = role[np.concatenate(geom1)], role[np.concatenate(geom2)]
        c_dist, frame, pos = np.concatenate(c_dist), np.concatenate(frame), np.concatenate(pos)
        hand_hand = (r1 >= 0) & (r2 >= 0)
        if hand_hand.any():
            depth = -c_dist[hand_hand]
            at = pose[hand_hand]
            np.maximum.at(self_pen, at, depth)
            np.maximum.at(self_link, (at, r1[hand_hand]), depth)
            np.maximum.at(self_link, (at, r2[hand_hand]), depth)
        obj_first = (r1 == -2) & (r2 >= 0)  # frame normal points geom1 (object) → geom2 (hand)
        k = np.flatnonzero(obj_first | ((r2 == -2) & (r1 >= 0)))
        if len(k):
            link = np.where(obj_first[k], r2[k], r1[k])
            # per pose and link the closest contact, the first listed where several are as close
            order = np.lexsort((k, c_dist[k], link, pose[k]))
            key = pose[k][order] * len(CONTACT_LINKS) + link[order]
            first = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
            best = k[order[first]]
            at, links = pose[best], link[order[first]]
            sign = np.where(obj_first[best], -1.0, 1.0)[:, None]
            n_hand_to_obj = sign * frame[best]
            dist[at, links] = c_dist[best]
            # contact pos is the midpoint of the two witness points
            point[at, links] = pos[best] + n_hand_to_obj * c_dist[best, None] / 2.0
            normal[at, links] = n_hand_to_obj
        return ProximityResult(dist, point, normal, self_pen, self_link)
