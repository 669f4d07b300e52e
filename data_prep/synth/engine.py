"""Dexonomy-style grasp synthesis: sample a placement, close, keep what the simulator holds.

Per attempt: a placement for the template (palm facing a surface point, or thumb and fingers
on a pair of roughly opposite points), backed off until the open hand is clear of the object,
fingers closed kinematically, a contact check (enough of the template's links touch, no deep
penetration), then the force-protocol success test from ``eval`` with the pregrasp and squeeze
of its one derive rule for the squeeze; the pregrasp is the open pre-shape at the placement the
candidate started from (sweeping in along the palm normal, as the derive rule's pregrasp does,
knocks precision-grip objects away with the curled fingers). Only grasps that pass are kept,
with their grasp type.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from data_prep.objects.store import read_meta
from dexter_lm.geometry.convex_obj import load_convex_pieces
from dexter_lm.grasp.constants import POSE_DIM
from dexter_lm.grasp.rotation import quat_to_matrix, rotation_angle_between
from dexter_lm.hand.closing import FINGER_JOINTS, close_fingers
from dexter_lm.hand.names import CONTACT_LINKS, finger_of_link
from dexter_lm.hand.placement import (
    PALM_NORMAL,
    opposite_point,
    palm_placement,
    pinch_placement,
    roll_aligning,
)
from dexter_lm.hand.templates import GraspTemplate
from eval.derive import DeriveRule, derive_stages
from eval.judge import EvalItem, judge_grasp
from eval.protocols import ProtocolConfig
from eval.scene import GraspScene


@dataclass
class SynthObject:
    """What synthesis needs of an object (metres, object frame)."""

    object_id: str
    category: str
    mesh_path: str  # convex pieces OBJ, referenced by the grasp table
    pieces: list[tuple[np.ndarray, np.ndarray]]
    points: np.ndarray  # (P, 3) surface samples
    normals: np.ndarray  # (P, 3) outward unit normals
    scale: float = 1.0

    @classmethod
    def from_store_dir(cls, obj_dir: str | Path) -> SynthObject:
        obj_dir = Path(obj_dir)
        meta = read_meta(obj_dir)
        with np.load(obj_dir / "points.npz") as data:
            points, normals = data["points"].astype(np.float64), data["normals"].astype(np.float64)
        return cls(
            object_id=meta["object_id"],
            category=meta["category"],
            mesh_path=str((obj_dir / "convex.obj").resolve()),
            pieces=load_convex_pieces(obj_dir / "convex.obj"),
            points=points,
            normals=normals,
        )


@dataclass
class AttemptStats:
    attempts: int = 0
    # per placement (several per attempt):
    collide: int = 0  # the open hand could not be placed clear of the object
    no_pair: int = 0  # no opposite surface point within the hand's aperture
    # per attempt:
    contacts: int = 0  # no placement closed onto enough touching links without penetration
    duplicate: int = 0
    sim_fail: int = 0
    success: int = 0
    time_s: float = 0.0
    sim_time_s: float = 0.0

    def add(self, other: AttemptStats) -> None:
        for k in self.__dataclass_fields__:
            setattr(self, k, getattr(self, k) + getattr(other, k))

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


@dataclass
class SynthResult:
    qpos: list[np.ndarray] = field(default_factory=list)
    pregrasp: list[np.ndarray] = field(default_factory=list)
    squeeze: list[np.ndarray] = field(default_factory=list)
    stats: AttemptStats = field(default_factory=AttemptStats)


class TemplateGeometry:
    """Pad positions of a pinch template's pre-shape in the palm frame.

    A pad is the point of a distal collision capsule that faces the opposing digit. Aligning
    pads (not tip sites) with the sampled surface points is what puts the pads, not the nails
    or the sides, on the object.
    """

    def __init__(self, model: mujoco.MjModel) -> None:
        self.model = model
        self.data = mujoco.MjData(model)
        self._cache: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    def _pose(self, joints: np.ndarray) -> None:
        d = self.data
        d.qpos[:] = 0
        d.qpos[3] = 1.0
        d.qpos[7:POSE_DIM] = joints
        mujoco.mj_kinematics(self.model, d)

    def _geom(self, body: str) -> int:
        m = self.model
        bid = m.body(body).id
        for g in range(m.ngeom):
            if m.geom_bodyid[g] == bid and m.geom_contype[g]:
                return g
        raise RuntimeError(f"no collision geom on {body}")

    def _segment(self, g: int) -> tuple[np.ndarray, np.ndarray, float]:
        d, m = self.data, self.model
        axis = d.geom_xmat[g].reshape(3, 3)[:, 2] * m.geom_size[g, 1]
        return d.geom_xpos[g] - axis, d.geom_xpos[g] + axis, float(m.geom_size[g, 0])

    @staticmethod
    def _closest_on_segments(a0, a1, b0, b1) -> tuple[np.ndarray, np.ndarray]:
        # sample both segments densely: exact enough for a placement, and branch-free
        t = np.linspace(0.0, 1.0, 41)[:, None]
        pa, pb = a0 + t * (a1 - a0), b0 + t * (b1 - b0)
        dist = np.linalg.norm(pa[:, None] - pb[None], axis=2)
        i, j = np.unravel_index(np.argmin(dist), dist.shape)
        return pa[i], pb[j]

    def tips(self, template: GraspTemplate) -> tuple[np.ndarray, np.ndarray]:
        """(thumb pad, mean finger pad) of the open pre-shape, palm frame: on each distal
        capsule, the surface point facing the other capsule's axis."""
        if template.name in self._cache:
            return self._cache[template.name]
        thumb_g = self._geom("rh_thdistal")
        partners = (
            ["rh_ffmiddle"] if template.lateral
            else [f"rh_{f}distal" for f in template.pinch_fingers]
        )  # fmt: skip
        self._pose(template.open)
        t0, t1, t_r = self._segment(thumb_g)
        thumb_pads, finger_pads = [], []
        for body in partners:
            f0, f1, f_r = self._segment(self._geom(body))
            on_t, on_f = self._closest_on_segments(t0, t1, f0, f1)
            gap = on_f - on_t
            unit = gap / max(np.linalg.norm(gap), 1e-9)
            thumb_pads.append(on_t + t_r * unit)
            finger_pads.append(on_f - f_r * unit)
        out = (np.mean(thumb_pads, axis=0), np.mean(finger_pads, axis=0))
        self._cache[template.name] = out
        return out


class Synthesizer:
    """Synthesis for one object: one compiled scene, reused for every attempt."""

    def __init__(
        self,
        obj: SynthObject,
        protocol: ProtocolConfig = ProtocolConfig(),
        rule: DeriveRule = DeriveRule(),
        max_penetration: float = 0.002,
        contact_distance: float = 0.002,
        placements_per_attempt: int = 4,
        squeeze_rule: str = "auto",
    ) -> None:
        self.obj = obj
        self.scene = GraspScene(obj.pieces)
        self.prox = self.scene.proximity
        self.protocol, self.rule = protocol, rule
        self.max_penetration, self.contact_distance = max_penetration, contact_distance
        self.lower = self.prox.model.jnt_range[1:, 0].copy()
        self.upper = self.prox.model.jnt_range[1:, 1].copy()
        self.geometry = TemplateGeometry(self.prox.model)
        self.centroid = obj.points.mean(axis=0)
        centred = obj.points - self.centroid
        self.principal_axis = np.linalg.svd(centred, full_matrices=False)[2][0]
        self.aligned_roll_fraction = 0.75
        self.link_index = {link: i for i, link in enumerate(CONTACT_LINKS)}
        self.link_part = [finger_of_link(link) for link in CONTACT_LINKS]
        self.placements_per_attempt = placements_per_attempt
        if squeeze_rule not in ("auto", "template", "derive"):
            raise ValueError(f"squeeze_rule: 'auto', 'template' or 'derive', got {squeeze_rule!r}")
        self.squeeze_rule = squeeze_rule

    def _clear(self, q: np.ndarray, away: np.ndarray) -> np.ndarray | None:
        """Back the open hand off along ``away`` until clear (≤ 3 cm), else None. Touching
        within ``max_penetration`` counts as clear: a wrap starts with the palm on the surface."""
        for k in range(16):
            trial = q.copy()
            trial[:3] += away * 0.002 * k
            res = self.prox.query(trial[None])
            if (
                res.max_penetration[0] <= self.max_penetration / 2
                and res.self_penetration[0] <= 0.002
            ):
                return trial
        return None

    def _place(self, template: GraspTemplate, rng: np.random.Generator, stats: AttemptStats):
        pts, nrm = self.obj.points, self.obj.normals
        i = int(rng.integers(len(pts)))
        q = np.zeros(POSE_DIM)
        q[7:] = template.open
        if template.approach == "palm":
            standoff = rng.uniform(*template.standoff)
            roll = None
            if rng.random() < self.aligned_roll_fraction:
                # power grasps wrap the fingers round the object's long axis
                roll = roll_aligning(nrm[i], self.principal_axis)
            if roll is None:
                roll = rng.uniform(0, 2 * np.pi)
            else:
                roll += np.pi * rng.integers(2) + rng.normal(0, np.deg2rad(20))
            t, quat = palm_placement(pts[i], nrm[i], standoff, roll)
            q[:3], q[3:7] = t, quat
            return q, nrm[i] / np.linalg.norm(nrm[i])
        thumb, finger = self.geometry.tips(template)
        aperture = float(np.linalg.norm(finger - thumb))
        j = opposite_point(pts, nrm, i, (0.004, aperture - 0.006), rng)
        if j is None:
            stats.no_pair += 1
            return None, None
        p_th, p_f = (pts[i], pts[j]) if rng.random() < 0.5 else (pts[j], pts[i])
        t, quat = pinch_placement(p_th, p_f, thumb, finger, self.centroid, rng)
        q[:3], q[3:7] = t, quat
        away = -(quat_to_matrix(quat[None])[0] @ PALM_NORMAL)
        return q, away

    def _squeeze(self, q: np.ndarray, template: GraspTemplate) -> np.ndarray:
        """Keep closing along the template's own motion, per finger scaled to a largest joint
        step of ``rule.delta`` (the derive rule's δ, on the template's closing direction)."""
        u = template.close - template.open
        for f in template.fingers:
            sl = slice(FINGER_JOINTS[f].start - 7, FINGER_JOINTS[f].stop - 7)
            peak = np.abs(u[sl]).max()
            if peak > 1e-9:
                u[sl] /= peak
        for f in set(FINGER_JOINTS) - set(template.fingers):
            u[FINGER_JOINTS[f].start - 7 : FINGER_JOINTS[f].stop - 7] = 0.0
        out = q.copy()
        out[7:] = np.clip(q[7:] + self.rule.delta * u, self.lower, self.upper)
        return out

    def _is_duplicate(self, q: np.ndarray, kept: list[np.ndarray]) -> bool:
        if not kept:
            return False
        arr = np.asarray(kept)
        close_t = np.linalg.norm(arr[:, :3] - q[:3], axis=1) < 0.01
        close_r = rotation_angle_between(arr[:, 3:7], np.broadcast_to(q[3:7], arr[:, 3:7].shape))
        return bool(np.any(close_t & (close_r < np.deg2rad(15))))

    def run(self, template: GraspTemplate, attempts: int, seed: int) -> SynthResult:
        rng = np.random.default_rng(seed)
        out = SynthResult()
        st = out.stats
        t0 = time.perf_counter()
        wanted = [self.link_index[link] for link in template.contacts]
        for _ in range(attempts):
            st.attempts += 1
            best = None
            # a few placements per attempt, closed kinematically (cheap); only the best goes on
            # to the simulator (expensive): the score counts touching hand parts and rewards
            # an opposing pair (thumb or palm against fingers), which holding needs
            for _k in range(self.placements_per_attempt):
                q, away = self._place(template, rng, st)
                if q is None:
                    continue
                q = self._clear(q, away)
                if q is None:
                    st.collide += 1
                    continue
                # the approach is the synthesis's own: open pre-shape where it was placed clear
                pre = q.copy()
                q = close_fingers(q, template, self.prox)
                res = self.prox.query(q[None])
                near = res.distance[0] <= self.contact_distance
                # the template's links are what it aims for; any links count towards holding
                if (
                    int(near.sum()) < template.min_contacts
                    or not near[wanted].any()
                    or res.max_penetration[0] > self.max_penetration
                    or res.self_penetration[0] > 0.005
                ):
                    continue
                parts = {self.link_part[i] for i in np.flatnonzero(near)}
                score = len(parts) + 2 * (bool(parts & {"th", "palm"}) and len(parts) >= 2)
                if best is None or score > best[0]:
                    best = (score, q, pre)
            if best is None:
                st.contacts += 1
                continue
            _, q, pre = best
            if self._is_duplicate(q, out.qpos):
                st.duplicate += 1
                continue
            if self.squeeze_rule == "template" or (
                self.squeeze_rule == "auto" and template.approach == "palm"
            ):
                squeeze = self._squeeze(q, template)
            else:
                _, squeeze = derive_stages(q, self.prox, self.lower, self.upper, self.rule)
            ts = time.perf_counter()
            verdict = judge_grasp(
                self.scene,
                EvalItem(
                    "candidate",
                    self.obj.object_id,
                    self.obj.mesh_path,
                    self.obj.scale,
                    q,
                    pre,
                    squeeze,
                    template.name,
                ),  # fmt: skip
                self.protocol,
                self.rule,
                metrics=(),
                lower=self.lower,
                upper=self.upper,
            )
            st.sim_time_s += time.perf_counter() - ts
            if verdict["success"]:
                st.success += 1
                out.qpos.append(q)
                out.pregrasp.append(pre)
                out.squeeze.append(squeeze)
            else:
                st.sim_fail += 1
        st.time_s = time.perf_counter() - t0
        return out
