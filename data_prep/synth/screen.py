"""A geometric screen before the simulation: skip candidates the force protocol would reject.

Simulating a candidate (the approach, the squeeze and six pushes) is most of synthesis's cost,
and most candidates fail it. The screen looks at the closed grasp and its squeeze pose with
MuJoCo's distances only (no dynamics) and rejects a candidate whose contacts cannot hold the
object: too few links touching, no opposition (thumb or palm against the fingers, for the
types that close the thumb), or contact wrenches whose friction cones do not contain the
origin (no force closure; the contacts are soft fingers with the simulator's torsional
friction), at both the closed grasp and the squeeze pose the protocol ends its approach with.

It can only remove candidates, never admit one: every grasp synthesis keeps still passed the
simulation. What it costs is the candidates it rejects that would have held; synthesis's audit
(``SynthOptions.audit``) simulates rejected candidates as well and counts them, and
docs/data.md gives the measured share beside the command that printed it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy.optimize import linprog

from dexter_lm.grasp.constants import FRICTION, Q1_CONTACT_DISTANCE
from dexter_lm.grasp.quality import Q1_EDGES
from dexter_lm.hand.contact import HandObjectProximity
from dexter_lm.hand.names import CONTACT_LINKS, finger_of_link
from dexter_lm.hand.templates import GraspTemplate
from eval.scene import SimOptions

_PART_OF_LINK = [finger_of_link(link) for link in CONTACT_LINKS]
TOUCH = 0.002  # m: a link this close counts as touching (the synthesis's contact check)
TORSION = SimOptions().friction[1]  # m: the simulator's torsional friction (soft contacts)


def force_closure(
    levers: np.ndarray,
    normals: np.ndarray,
    mu: float = FRICTION,
    edges: int = Q1_EDGES,
    torsion: float = 0.0,
) -> bool:
    """Whether the contacts' linearised friction cones (``edges`` forces each, as Q1's) span
    every wrench: the origin strictly inside the hull of the contact wrenches, i.e. Q1 > 0
    when ``torsion`` is 0, decided by one small linear program instead of the 6-D hull Q1
    measures.

    ``levers`` (C, 3): contact points relative to the centre of mass; ``normals`` (C, 3) from
    the hand into the object. ``torsion`` (m) makes the contacts soft fingers, as the
    simulator's (condim 4: a torque about the normal of up to ``torsion`` × the normal force):
    two opposed fingertips then resist a turn about their axis, which point contacts never do.
    Force closure needs wrenches of rank 6 and a strictly positive combination of them that
    sums to zero (max s: Wᵀλ = 0, Σλ = 1, λ ≥ s; s > 0).
    """
    levers = np.asarray(levers, np.float64).reshape(-1, 3)
    if len(levers) < 2:
        return False
    n = np.asarray(normals, np.float64).reshape(-1, 3)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    helper = np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
    t1 = np.cross(n, helper)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(n, t1)
    angle = 2 * np.pi * np.arange(edges) / edges
    forces = n[:, None] + mu * (np.cos(angle)[None, :, None] * t1[:, None]
                                + np.sin(angle)[None, :, None] * t2[:, None])  # fmt: skip
    # torques in units of the contacts' size: closure does not depend on the torques' scale,
    # and the rank test is better conditioned with rows of one magnitude
    scale = float(np.linalg.norm(levers, axis=1).mean()) or 1.0
    torques = np.cross(levers[:, None] / scale, forces)
    w = np.concatenate([forces, torques], axis=2).reshape(-1, 6)
    if torsion > 0:  # the normal force with the largest twist either way, per contact
        twist = (
            np.cross(levers / scale, n)[:, None]
            + np.array([1.0, -1.0])[None, :, None] * (torsion / scale) * n[:, None]
        )
        w = np.concatenate([w, np.concatenate([np.repeat(n[:, None], 2, 1), twist], 2)
                            .reshape(-1, 6)])  # fmt: skip
    if np.linalg.matrix_rank(w, tol=1e-9) < 6:
        return False
    m = len(w)
    res = linprog(
        c=np.r_[np.zeros(m), -1.0],
        A_eq=np.r_[np.c_[w.T, np.zeros(6)], [np.r_[np.ones(m), 0.0]]],
        b_eq=np.r_[np.zeros(6), 1.0],
        A_ub=np.c_[-np.eye(m), np.ones(m)],
        b_ub=np.zeros(m),
        bounds=[(0, None)] * m + [(None, None)],
        method="highs",
    )
    return bool(res.status == 0 and -res.fun > _CLOSURE_MARGIN / m)


# the share of the combination each wrench must carry, at least, times their count: far above
# the solver's tolerance, far below any grasp that holds (whose wrenches all take part)
_CLOSURE_MARGIN = 1e-6


def candidate_features(
    proximity: HandObjectProximity,
    grasp: np.ndarray,
    squeeze: np.ndarray,
    template: GraspTemplate | None = None,
) -> dict:
    """The screen's inputs for one candidate: the closed ``grasp`` and its ``squeeze`` pose
    (29,), from one proximity query of the two poses; ``template`` says whether the grasp type
    opposes anything to the fingers (a hook closes its fingers without the thumb)."""
    res = proximity.query(np.stack([grasp, squeeze]))
    centre = proximity.centre
    out: dict = {"type_opposes": template is None or "th" in template.fingers}
    for k, name in enumerate(("grasp", "squeeze")):
        dist = res.distance[k]
        touch = dist <= TOUCH
        parts = {_PART_OF_LINK[i] for i in np.flatnonzero(touch)}
        near = dist <= Q1_CONTACT_DISTANCE
        out[f"{name}_links"] = int(touch.sum())
        out[f"{name}_parts"] = len(parts)
        out[f"{name}_opposed"] = bool(parts & {"th", "palm"}) and len(parts) >= 2
        out[f"{name}_closure"] = force_closure(
            res.object_point[k][near] - centre, res.normal[k][near], torsion=TORSION
        )
        out[f"{name}_depth"] = float(res.max_penetration[k])
        out[f"{name}_self_depth"] = float(res.self_penetration[k])
    return out


@dataclass(frozen=True)
class ScreenRule:
    """What a candidate must show to be simulated, at its grasp or its squeeze pose.

    Chosen on audited synthesis (candidates simulated whatever the screen said, their features
    recorded) to reject failing candidates while keeping the share of holding ones it rejects
    within a few percent; docs/data.md has the measurement. Either pose counts because a grasp
    that holds is force-closed at one of them or both: the squeeze closes contacts the grasp
    pose leaves a millimetre open, and it can also lift a link off.
    """

    min_links: int = 2  # links touching (within TOUCH)
    opposed: bool = True  # the thumb or the palm against a finger (types with the thumb)
    closure: bool = True  # force closure of the contacts within Q1's 1 cm
    max_depth: float = 0.01  # m, at the grasp: the protocol's own penetration cap

    def accepts(self, features: dict) -> bool:
        links = max(features["grasp_links"], features["squeeze_links"])
        opposed = features["grasp_opposed"] or features["squeeze_opposed"]
        closure = features["grasp_closure"] or features["squeeze_closure"]
        return bool(
            links >= self.min_links
            and (opposed or not self.opposed or not features.get("type_opposes", True))
            and (closure or not self.closure)
            and features["grasp_depth"] <= self.max_depth
        )

    def to_dict(self) -> dict:
        return asdict(self)


# a rule that rejects nothing: an audit with it records every candidate's features
ACCEPT_ALL = ScreenRule(min_links=0, opposed=False, closure=False, max_depth=np.inf)
