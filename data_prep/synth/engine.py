"""Dexonomy-style grasp synthesis: sample a placement, close, keep what the simulator holds.

Per attempt: a placement for the template (palm facing a surface point, or thumb and fingers
on a pair of roughly opposite points), backed off until the open hand is clear of the object,
fingers closed kinematically, a contact check (enough of the template's links touch, no deep
penetration), then the force-protocol success test from ``eval`` with the pregrasp and squeeze
of its one derive rule for the squeeze; the pregrasp is the open pre-shape at the placement the
candidate started from (sweeping in along the palm normal, as the derive rule's pregrasp does,
knocks precision-grip objects away with the curled fingers). Only grasps that pass are kept,
with their grasp type.

:class:`SynthOptions` switches on what the default leaves as it was (the default recipe's grasps
are the basis of the project's test rows, so its defaults reproduce them): a geometric screen
that skips the simulation of candidates it judges hopeless (:mod:`data_prep.synth.screen`), the
next-best placement of an attempt when the best one fails the screen, pinch pairs whose axis
passes near the object's centre of mass, pinch pads aligned where closing brings them to the
pinched width, and an audit that simulates screened-out candidates too, to measure what the
screen wrongly rejects.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from data_prep.objects.store import read_meta
from data_prep.synth.screen import ScreenRule, candidate_features
from dexter_lm.geometry.convex_obj import load_convex_pieces
from dexter_lm.grasp.constants import POSE_DIM
from dexter_lm.grasp.rotation import quat_to_matrix, rotation_angle_between
from dexter_lm.hand.closing import FINGER_JOINTS, close_fingers
from dexter_lm.hand.names import CONTACT_LINKS, finger_of_link
from dexter_lm.hand.placement import (
    PALM_NORMAL,
    PINCH_FACINGS,
    opposite_point,
    palm_placement,
    pinch_placement,
    roll_aligning,
)
from dexter_lm.hand.templates import GraspTemplate, tucked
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


PAD_CLEARANCE = 0.004  # m, pads aligned this much wider than the pinched width


@dataclass(frozen=True)
class SynthOptions:
    """What synthesis does beyond the original engine; the defaults are the original engine.

    - ``screen``: a :class:`~data_prep.synth.screen.ScreenRule`, or None; a candidate it
      rejects is not simulated (it never loosens what is kept: every kept grasp still passed
      the simulation).
    - ``fallback``: when the best-scoring placement of an attempt fails the screen, simulate
      the best of the others that passes it (without it a screened attempt is lost).
    - ``audit``: simulate the candidate the screen rejected as well and count the four cases
      (pass/fail × kept/rejected); what is kept is still what the screen keeps, so an audited
      run keeps the grasps of the same run without the audit.
    - ``placements_per_attempt``: placements closed per attempt (the best one goes on).
    - ``pad_alignment``: align a pinch with the pads where closing brings them as far apart
      as the two surface points (plus :data:`PAD_CLEARANCE`), not with the open pre-shape's
      pads: the pads then close onto the points, directly opposite, instead of off them
      (off-line pads squeeze the object into a spin).
    - ``pinch_com_radius``: pinch templates pick their first surface point among those whose
      inward normal passes within this distance (m) of the object's centre of mass: a pinch
      whose axis misses the centre of mass turns the object about it under the protocol's
      pushes. None: any point.
    - ``tuck_idle_fingers``: the fingers a template holds curled out of the way are tucked
      instead (:func:`~dexter_lm.hand.templates.tucked`): curled at the knuckle they stand out
      of the palm into the object, and most palm placements of those types cannot get clear.
    - ``pinch_facing``: how a pinch placement turns the palm about the pinch line
      (:func:`~dexter_lm.hand.placement.pinch_placement`): ``"centre"`` towards the object's
      centroid, ``"side"`` side-on to it, so that the fingertips, not the middle phalanges,
      meet the pinched points.
    - ``pinch_clearance``: a pinch's open hand is backed off until no link is within this
      distance (m) of the object (None: until it penetrates no more than half
      ``max_penetration``, as a palm approach is): a finger brushing the object on the way in
      sets the free object drifting before the pads arrive. A lateral pinch, whose thumb
      closes onto the side of the index with the object between them, keeps the palm rule.
    """

    screen: ScreenRule | None = None
    fallback: bool = False
    audit: bool = False
    placements_per_attempt: int = 4
    pinch_com_radius: float | None = None
    pad_alignment: bool = False
    tuck_idle_fingers: bool = False
    pinch_facing: str = "centre"
    pinch_clearance: float | None = None

    def __post_init__(self) -> None:
        if self.placements_per_attempt < 1:
            raise ValueError(
                f"placements_per_attempt: must be >= 1, got {self.placements_per_attempt}"
            )
        if self.pinch_com_radius is not None and not self.pinch_com_radius > 0:
            raise ValueError(f"pinch_com_radius: must be > 0 m, got {self.pinch_com_radius}")
        if self.audit and self.screen is None:
            raise ValueError("audit: needs a screen to audit")
        if self.pinch_facing not in PINCH_FACINGS:
            raise ValueError(
                f"pinch_facing: one of {', '.join(PINCH_FACINGS)}, got {self.pinch_facing!r}"
            )
        if self.pinch_clearance is not None and not self.pinch_clearance > 0:
            raise ValueError(f"pinch_clearance: must be > 0 m, got {self.pinch_clearance}")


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
    screened: int = 0  # attempts whose every candidate failed the screen (not simulated)
    time_s: float = 0.0
    sim_time_s: float = 0.0
    # CPU seconds of this process (immune to other processes on the machine, unlike the wall
    # clock above): the whole unit, and its steps
    cpu_s: float = 0.0
    place_cpu_s: float = 0.0  # placements and backing off until clear
    close_cpu_s: float = 0.0  # closing the fingers and the contact check
    screen_cpu_s: float = 0.0
    sim_pass_cpu_s: float = 0.0  # simulations that passed
    sim_fail_cpu_s: float = 0.0  # simulations that failed (audited ones included)
    # the audit (SynthOptions.audit): simulated candidates by verdict × screen decision
    audit_pass_kept: int = 0
    audit_pass_rejected: int = 0  # would have held, but the screen rejected it
    audit_fail_kept: int = 0  # simulated for nothing
    audit_fail_rejected: int = 0
    audit_sim_cpu_s: float = 0.0  # simulations made only for the audit (rejected candidates)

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
    # with SynthOptions.audit: per simulated candidate, its screen features and verdict
    audit: list[dict] = field(default_factory=list)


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
        self._path: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}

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
        out = self._pads(template, template.open)
        self._cache[template.name] = out
        return out

    def pads_at_width(self, template: GraspTemplate, width: float) -> tuple[np.ndarray, np.ndarray]:
        """(thumb pad, mean finger pad), palm frame, where the template's closing motion has
        brought them ``width`` apart (the open pads if they are closer already, the closed
        ones if they never get that close): aligned with a pair of surface points that far
        apart, closing puts the pads on the points instead of wherever the open pads pointed."""
        key = f"{template.name}/closing"
        if key not in self._path:
            fractions = np.linspace(0.0, 1.0, 21)
            moving = np.zeros(len(template.open), dtype=bool)
            for f in template.fingers:
                moving[FINGER_JOINTS[f].start - 7 : FINGER_JOINTS[f].stop - 7] = True
            pads = []
            for t in fractions:
                joints = template.open.copy()
                joints[moving] += t * (template.close[moving] - template.open[moving])
                pads.append(self._pads(template, joints))
            self._path[key] = pads
        pads = self._path[key]
        apertures = np.array([np.linalg.norm(f - t) for t, f in pads])
        k = int(np.argmin(np.abs(apertures - width)))
        return pads[k]

    def _pads(self, template: GraspTemplate, joints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        thumb_g = self._geom("rh_thdistal")
        partners = (
            ["rh_ffmiddle"] if template.lateral
            else [f"rh_{f}distal" for f in template.pinch_fingers]
        )  # fmt: skip
        self._pose(joints)
        t0, t1, t_r = self._segment(thumb_g)
        thumb_pads, finger_pads = [], []
        for body in partners:
            f0, f1, f_r = self._segment(self._geom(body))
            on_t, on_f = self._closest_on_segments(t0, t1, f0, f1)
            gap = on_f - on_t
            unit = gap / max(np.linalg.norm(gap), 1e-9)
            thumb_pads.append(on_t + t_r * unit)
            finger_pads.append(on_f - f_r * unit)
        return np.mean(thumb_pads, axis=0), np.mean(finger_pads, axis=0)


class Synthesizer:
    """Synthesis for one object: one compiled scene, reused for every attempt."""

    def __init__(
        self,
        obj: SynthObject,
        # a direction ends once the candidate's failure is certain: the same verdicts, so the
        # same kept grasps, in fewer steps (a kept grasp's directions all ran their full 2 s)
        protocol: ProtocolConfig = ProtocolConfig(stop_when_dropped=True),
        rule: DeriveRule = DeriveRule(),
        max_penetration: float = 0.002,
        contact_distance: float = 0.002,
        placements_per_attempt: int | None = None,
        squeeze_rule: str = "auto",
        options: SynthOptions = SynthOptions(),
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
        self.options = options
        self.placements_per_attempt = (
            options.placements_per_attempt
            if placements_per_attempt is None
            else placements_per_attempt
        )
        self._pinch_starts: np.ndarray | None = None
        if options.pinch_com_radius is not None:
            # distance of the centre of mass from each point's inward normal line
            rel = self.prox.centre - obj.points
            unit = obj.normals / np.linalg.norm(obj.normals, axis=1, keepdims=True)
            off = rel - np.sum(rel * unit, axis=1, keepdims=True) * unit
            line = np.linalg.norm(off, axis=1)
            starts = np.flatnonzero(line <= options.pinch_com_radius)
            if len(starts) < 8:  # a shape with few such points: the closest few percent
                starts = np.argsort(line)[: max(8, len(line) // 32)]
            self._pinch_starts = starts
        if squeeze_rule not in ("auto", "template", "derive"):
            raise ValueError(f"squeeze_rule: 'auto', 'template' or 'derive', got {squeeze_rule!r}")
        self.squeeze_rule = squeeze_rule

    def _clear(
        self, q: np.ndarray, away: np.ndarray, clearance: float | None = None
    ) -> np.ndarray | None:
        """Back the open hand off along ``away`` until clear (≤ 3 cm), else None. Without a
        ``clearance``, touching within half ``max_penetration`` counts as clear (a wrap starts
        with the palm on the surface); with one, every link must stand that far off."""
        for k in range(16):
            trial = q.copy()
            trial[:3] += away * 0.002 * k
            res = self.prox.query(trial[None])
            if clearance is None:
                clear = res.max_penetration[0] <= self.max_penetration / 2
            else:
                clear = float(np.min(res.distance[0])) >= clearance
            if clear and res.self_penetration[0] <= 0.002:
                return trial
        return None

    def _place(self, template: GraspTemplate, rng: np.random.Generator, stats: AttemptStats):
        pts, nrm = self.obj.points, self.obj.normals
        if template.approach == "pinch" and self._pinch_starts is not None:
            i = int(self._pinch_starts[rng.integers(len(self._pinch_starts))])
        else:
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
        if self.options.pad_alignment:
            width = float(np.linalg.norm(p_f - p_th))
            thumb, finger = self.geometry.pads_at_width(template, width + PAD_CLEARANCE)
        t, quat = pinch_placement(
            p_th, p_f, thumb, finger, self.centroid, rng, facing=self.options.pinch_facing
        )
        q[:3], q[3:7] = t, quat
        away = -(quat_to_matrix(quat[None])[0] @ PALM_NORMAL)
        return q, away

    def _clearance(self, template: GraspTemplate) -> float | None:
        if template.approach != "pinch" or template.lateral:
            return None
        return self.options.pinch_clearance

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
        if self.options.tuck_idle_fingers:
            template = tucked(template)
        rng = np.random.default_rng(seed)
        out = SynthResult()
        st = out.stats
        opts = self.options
        t0, c0 = time.perf_counter(), time.process_time()
        wanted = [self.link_index[link] for link in template.contacts]
        for _ in range(attempts):
            st.attempts += 1
            # a few placements per attempt, closed kinematically (cheap); only the best goes on
            # to the simulator (expensive): the score counts touching hand parts and rewards
            # an opposing pair (thumb or palm against fingers), which holding needs
            candidates = self._candidates(template, rng, wanted, st)
            if not candidates:
                st.contacts += 1
                continue
            # best first; equal scores keep their placement order (the first best is the
            # original engine's choice)
            ranked = sorted(candidates, key=lambda c: -c[0])
            if opts.screen is None:
                _, q, pre = ranked[0]
                if self._is_duplicate(q, out.qpos):
                    st.duplicate += 1
                    continue
                self._simulate(template, q, pre, self._squeeze_of(q, template), out)
                continue
            self._screened_attempt(template, ranked, out)
        st.time_s = time.perf_counter() - t0
        st.cpu_s = time.process_time() - c0
        return out

    def _candidates(
        self,
        template: GraspTemplate,
        rng: np.random.Generator,
        wanted: list[int],
        st: AttemptStats,
    ) -> list[tuple[int, np.ndarray, np.ndarray]]:
        """(score, closed pose, pregrasp) of the attempt's placements that pass the contact
        check, in placement order."""
        out = []
        for _k in range(self.placements_per_attempt):
            c = time.process_time()
            q, away = self._place(template, rng, st)
            if q is not None:
                q = self._clear(q, away, self._clearance(template))
                if q is None:
                    st.collide += 1
            st.place_cpu_s += time.process_time() - c
            if q is None:
                continue
            c = time.process_time()
            # the approach is the synthesis's own: open pre-shape where it was placed clear
            pre = q.copy()
            q = close_fingers(q, template, self.prox)
            res = self.prox.query(q[None])
            st.close_cpu_s += time.process_time() - c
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
            out.append((score, q, pre))
        return out

    def _squeeze_of(self, q: np.ndarray, template: GraspTemplate) -> np.ndarray:
        if self.squeeze_rule == "template" or (
            self.squeeze_rule == "auto" and template.approach == "palm"
        ):
            return self._squeeze(q, template)
        _, squeeze = derive_stages(q, self.prox, self.lower, self.upper, self.rule)
        return squeeze

    def _screened_attempt(self, template: GraspTemplate, ranked: list, out: SynthResult) -> None:
        """Screen the attempt's candidates best first; simulate the first that passes (only
        the best one is tried without ``fallback``). With ``audit``, a rejected candidate is
        simulated too, counted, and never kept."""
        opts, st = self.options, out.stats
        tried = ranked if opts.fallback else ranked[:1]
        fresh = 0
        for _, q, pre in tried:
            if self._is_duplicate(q, out.qpos):
                continue
            fresh += 1
            c = time.process_time()
            squeeze = self._squeeze_of(q, template)
            features = candidate_features(self.prox, q, squeeze, template)
            accepted = opts.screen.accepts(features)
            st.screen_cpu_s += time.process_time() - c
            if accepted:
                held = self._simulate(template, q, pre, squeeze, out, features)
                if opts.audit:
                    if held:
                        st.audit_pass_kept += 1
                    else:
                        st.audit_fail_kept += 1
                return
            if opts.audit:
                held = self._simulate(template, q, pre, squeeze, out, features, keep=False)
                if held:
                    st.audit_pass_rejected += 1
                else:
                    st.audit_fail_rejected += 1
        if fresh:
            st.screened += 1
        else:
            st.duplicate += 1

    def _simulate(
        self,
        template: GraspTemplate,
        q: np.ndarray,
        pre: np.ndarray,
        squeeze: np.ndarray,
        out: SynthResult,
        features: dict | None = None,
        keep: bool = True,
    ) -> bool:
        """Judge one candidate with the force protocol; keep it if it holds (and ``keep``).
        An audited run records the candidate's features and verdict."""
        st = out.stats
        ts, cs = time.perf_counter(), time.process_time()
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
        held = bool(verdict["success"])
        spent = time.process_time() - cs
        if held:
            st.sim_pass_cpu_s += spent
        else:
            st.sim_fail_cpu_s += spent
        if not keep:
            st.audit_sim_cpu_s += spent
        if keep:
            if held:
                st.success += 1
                out.qpos.append(q)
                out.pregrasp.append(pre)
                out.squeeze.append(squeeze)
            else:
                st.sim_fail += 1
        if self.options.audit and features is not None:
            out.audit.append(
                {**features, "held": held, "kept": keep and held, "reason": verdict["reason"],
                 "held_count": verdict.get("held_count"), "n_steps": verdict.get("n_steps")}
            )  # fmt: skip
        return held
