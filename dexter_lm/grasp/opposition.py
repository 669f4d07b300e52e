"""Contact Web and two-point opposition: a dexterous grasp as a parallel-gripper pose.

A parallel gripper squeezes an object between two points along one axis. A dexterous grasp
squeezes it between two *virtual fingers* (Iberall's terms, which the Feix taxonomy uses): the
thumb against one or more fingers (pad and side opposition), or the palm against the curled
fingers (palm opposition). This module reduces a grasp to that one opposition:

1. **Contact Web.** Each finger that touches the object gets one representative contact: the
   distance-weighted average of the points where its distal link comes within ``threshold`` of
   the object (the finger's middle or proximal link when the distal one does not touch: a
   lateral pinch presses on the side of the index's middle link), with the object's surface
   normal there. The palm gets one the same way. Distances are MuJoCo's own (every pair of a
   link's collision geom and an object convex piece, as the simulator collides them), so a
   contact here is a contact for the evaluator too.
2. **Opposition points.** Each grasp type names its reference virtual finger (VF1) and the
   opposing one (VF2) (:data:`OPPOSITION`):

   - *pad/side* (precision and pinch types): OP1 is the thumb's contact; the contact vector
     runs from OP1 along the surface normal into the object; OP2 is where that vector meets the
     web, which is a fan of triangles around OP1 through the opposing fingers' contacts in
     finger order (OP1, C_i, C_i+1): the vector, projected into each triangle's plane, is
     intersected with the triangle's far edge C_i–C_i+1, and the triangle whose plane the
     vector leaves least is taken (with one opposing finger, OP2 is its contact; a vector that
     misses every edge takes the edge point nearest to it);
   - *palm* (ring-like power wraps): OP2 is the centroid of the opposing fingers' contacts,
     and OP1 the palm region opposite it: the foot of OP2 on the palm contact's tangent plane,
     so the axis runs along the palm's surface normal.

3. **Gripper pose.** The centre between OP1 and OP2, the closing axis OP1 → OP2, an approach
   axis (the direction the palm faces, made perpendicular to the closing axis: the hand came
   from there, so a gripper can too) and the width |OP1 OP2|.

The grasp's own opposition, which the conversion is measured against, is the virtual-finger
line: from the reference's contact (the thumb's, or the palm's) to the centroid of the opposing
fingers' contacts, centred between them. Its angle to the gripper's closing axis and the
distance between the two centres say how much of the grasp a two-point gripper keeps.

Gripper frame (:class:`GripperPose`): x is the closing axis (from the jaw at OP1, the thumb or
palm side, to the jaw at OP2), z the approach axis (pointing from the gripper towards the
object), y = z × x; ``position`` is the point between the jaws. This is Contact-GraspNet's
axis convention (x between the fingers, z along the approach); a planner whose frame origin
sits at the gripper's base moves it back along −z by its own depth.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from dexter_lm.geometry.convex_obj import load_convex_pieces
from dexter_lm.grasp.constants import CONTACT_THRESHOLD, POSE_DIM
from dexter_lm.grasp.grasp import check_array
from dexter_lm.grasp.rotation import matrix_to_quat, quat_to_matrix
from dexter_lm.grasp.table import GraspTable
from dexter_lm.hand.contact import HandObjectProximity
from dexter_lm.hand.names import CONTACT_LINKS
from dexter_lm.hand.templates import TEMPLATES

FINGER_ORDER = ("ff", "mf", "rf", "lf")  # the fan's order: adjacent fingers share an edge
# per finger, the links whose contact stands for it, distal first
FINGER_LINKS: dict[str, tuple[str, ...]] = {
    f: (f"rh_{f}distal", f"rh_{f}middle", f"rh_{f}proximal") for f in (*FINGER_ORDER, "th")
}
PALM = "palm"
PALM_LINK = "rh_palm"
# m: a pair this close counts fully in the distance-weighted average; farther ones weigh
# 1 / (distance + this), so a point touching weighs six times one 5 mm off
WEIGHT_FLOOR = 0.001
# below this length (m) a direction is taken as undefined
_EPS = 1e-9
# a palm facing within 45° of the closing axis gives no approach axis worth the name
FACING_MAX_COS = float(np.cos(np.radians(45.0)))


@dataclass(frozen=True)
class OppositionSpec:
    """How a grasp type opposes: ``mode`` "pad" (thumb contact against the web of the
    ``opposing`` fingers) or "palm" (the palm against their centroid)."""

    mode: str
    opposing: tuple[str, ...]

    def __post_init__(self) -> None:
        if self.mode not in ("pad", "palm"):
            raise ValueError(f"mode: must be 'pad' or 'palm', got {self.mode!r}")
        bad = [f for f in self.opposing if f not in FINGER_ORDER]
        if bad or not self.opposing:
            raise ValueError(f"opposing: fingers among {FINGER_ORDER}, got {self.opposing!r}")

    @property
    def reference_link(self) -> str:
        """The link steered to OP1 when a gripper pose prompts a grasp of this type."""
        return "rh_thdistal" if self.mode == "pad" else PALM_LINK


def _spec_from_template(name: str) -> OppositionSpec:
    # the synthesis templates say which fingers close and how the hand approaches: a pinch
    # approach opposes the thumb to its pinch fingers (Feix pad and side opposition), a palm
    # approach wraps the closing fingers against the palm (palm opposition; the thumb, when it
    # closes too, wraps beside them and is not part of the opposing finger centroid)
    t = TEMPLATES[name]
    if t.approach == "pinch":
        return OppositionSpec("pad", tuple(f for f in FINGER_ORDER if f in t.pinch_fingers))
    return OppositionSpec("palm", tuple(f for f in FINGER_ORDER if f in t.fingers))


OPPOSITION: dict[str, OppositionSpec] = {name: _spec_from_template(name) for name in TEMPLATES}


def opposition_spec(grasp_type: str) -> OppositionSpec:
    """The opposition of a known grasp type (ValueError listing the known ones)."""
    if grasp_type not in OPPOSITION:
        raise ValueError(f"unknown grasp type {grasp_type!r}; known: {', '.join(OPPOSITION)}")
    return OPPOSITION[grasp_type]


def infer_spec(web: ContactWeb) -> OppositionSpec | None:
    """An opposition for a grasp that names no type (imported datasets): palm opposition when
    the palm touches together with a finger, else pad opposition of the thumb against the
    touching fingers; None when neither can be formed."""
    fingers = tuple(f for f in FINGER_ORDER if f in web.contacts)
    if not fingers:
        return None
    if PALM in web.contacts:
        return OppositionSpec("palm", fingers)
    if "th" in web.contacts:
        return OppositionSpec("pad", fingers)
    return None


@dataclass(frozen=True)
class WebContact:
    """One finger's (or the palm's) representative contact, object frame: ``point`` on the
    object, ``normal`` the unit surface normal there pointing from the hand into the object,
    ``distance`` the signed distance of the closest pair (m), ``link`` the link it came from."""

    link: str
    point: np.ndarray
    normal: np.ndarray
    distance: float


@dataclass(frozen=True)
class ContactWeb:
    """Representative contacts by finger (``th``, ``ff`` … ``lf``) and ``palm``, and the
    palm's frame (its rotation in the object frame), which the approach axis comes from."""

    contacts: dict[str, WebContact]
    palm_rotation: np.ndarray


class ContactWebBuilder:
    """Contact Webs of grasps on one object (one compiled MuJoCo scene, reused)."""

    def __init__(
        self, proximity: HandObjectProximity, threshold: float = CONTACT_THRESHOLD
    ) -> None:
        threshold = float(threshold)
        if not (np.isfinite(threshold) and 0 < threshold <= 0.02):
            raise ValueError(f"threshold: must be a distance in (0, 0.02] m, got {threshold}")
        self.proximity = proximity
        self.threshold = threshold
        m = proximity.model
        objects = set(proximity.object_geom_names)
        index = {link: i for i, link in enumerate(CONTACT_LINKS)}
        # geom id → contact-link index, -2 for object pieces, -1 for anything else
        self._role = np.full(m.ngeom, -1, dtype=np.int64)
        for g in range(m.ngeom):
            if m.geom(g).name in objects:
                self._role[g] = -2
                margin = float(m.geom_margin[g])
                if margin < threshold:
                    raise ValueError(f"threshold: {threshold} m is past the scene's collision "
                                     f"margin ({margin} m); build the proximity with a "
                                     "larger margin")  # fmt: skip
                continue
            body = m.body(m.geom_bodyid[g]).name
            if body in index and (m.geom_contype[g] or m.geom_conaffinity[g]):
                self._role[g] = index[body]
        self._palm_body = m.body(PALM_LINK).id

    def webs(self, qpos: np.ndarray) -> list[ContactWeb]:
        qpos = check_array("qpos", np.atleast_2d(qpos), (None, POSE_DIM))
        m, d = self.proximity.model, self.proximity.data
        out = []
        for q in qpos:
            d.qpos[:] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_collision(m, d)
            palm = d.xmat[self._palm_body].reshape(3, 3).copy()
            out.append(ContactWeb(self._read(d), palm))
        return out

    def _read(self, d: mujoco.MjData) -> dict[str, WebContact]:
        n = d.ncon
        if n == 0:
            return {}
        con = d.contact
        geom = np.asarray(con.geom[:n])
        dist = np.asarray(con.dist[:n])
        r1, r2 = self._role[geom[:, 0]], self._role[geom[:, 1]]
        obj_first = (r1 == -2) & (r2 >= 0)
        keep = (obj_first | ((r2 == -2) & (r1 >= 0))) & (dist <= self.threshold)
        if not keep.any():
            return {}
        link = np.where(obj_first, r2, r1)[keep]
        dist = dist[keep]
        # frame[:3] points geom1 → geom2: flip it to point from the hand into the object
        sign = np.where(obj_first, -1.0, 1.0)[keep]
        normal = np.asarray(con.frame[:n, :3])[keep] * sign[:, None]
        # pos is the midpoint of the two witness points; the object's lies dist/2 along normal
        point = np.asarray(con.pos[:n])[keep] + normal * (dist / 2.0)[:, None]
        by_link: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        for li in np.unique(link):
            sel = link == li
            by_link[CONTACT_LINKS[li]] = (point[sel], normal[sel], dist[sel])
        out: dict[str, WebContact] = {}
        groups = {**FINGER_LINKS, PALM: (PALM_LINK,)}
        for finger, links in groups.items():
            for name in links:
                if name in by_link:
                    out[finger] = _average(name, *by_link[name])
                    break
        return out


def _average(link: str, points: np.ndarray, normals: np.ndarray, dist: np.ndarray) -> WebContact:
    w = 1.0 / (np.clip(dist, 0.0, None) + WEIGHT_FLOOR)
    w = w / w.sum()
    normal = _unit(w @ normals)
    if normal is None:  # opposite normals cancelled: keep the closest pair's
        normal = normals[int(np.argmin(dist))]
    return WebContact(link, w @ points, normal, float(dist.min()))


def _unit(v: np.ndarray) -> np.ndarray | None:
    n = float(np.linalg.norm(v))
    return None if n < _EPS else v / n


@dataclass(frozen=True)
class Opposition:
    """The two-point opposition of one grasp (object frame, metres).

    ``op1`` / ``op2`` the opposition points, ``normal`` the contact vector at OP1 (unit, into
    the object), ``normal2`` the inward surface normal at OP2; ``vf1`` / ``vf2`` the grasp's own
    virtual fingers (the reference's contact and the opposing fingers' centroid);
    ``on_edge`` whether the contact vector met the web inside an edge (pad mode)."""

    mode: str
    op1: np.ndarray
    op2: np.ndarray
    normal: np.ndarray
    normal2: np.ndarray
    vf1: np.ndarray
    vf2: np.ndarray
    fingers: tuple[str, ...]
    on_edge: bool = True

    @property
    def width(self) -> float:
        return float(np.linalg.norm(self.op2 - self.op1))

    @property
    def centre(self) -> np.ndarray:
        return (self.op1 + self.op2) / 2.0

    @property
    def axis(self) -> np.ndarray:
        """Closing axis OP1 → OP2 (unit); the contact vector when OP1 and OP2 coincide."""
        a = _unit(self.op2 - self.op1)
        return self.normal if a is None else a

    @property
    def original_axis(self) -> np.ndarray:
        """The grasp's own opposition direction: reference contact → opposing centroid."""
        a = _unit(self.vf2 - self.vf1)
        return self.normal if a is None else a

    @property
    def original_centre(self) -> np.ndarray:
        return (self.vf1 + self.vf2) / 2.0

    @property
    def angle_deg(self) -> float:
        """Angle between the closing axis and the grasp's own opposition direction."""
        return axis_angle_deg(self.axis, self.original_axis, signed=True)

    @property
    def centre_offset(self) -> float:
        """Distance (m) between the gripper's centre and the grasp's own centre."""
        return float(np.linalg.norm(self.centre - self.original_centre))

    @property
    def score(self) -> float:
        """Antipodal alignment in [0, 1]: how squarely both surface normals face the closing
        axis (1: both along it), the quality a parallel-jaw grasp planner ranks by."""
        a = self.axis
        return float(np.clip(min(self.normal @ a, -(self.normal2 @ a)), 0.0, 1.0))


class OppositionError(ValueError):
    """A grasp that has no two-point opposition of the asked kind (the reason says why)."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


def two_point_opposition(web: ContactWeb, spec: OppositionSpec) -> Opposition:
    """OP1 and OP2 of a Contact Web for an opposition ``spec`` (OppositionError if the web
    lacks the contacts it needs: the reference or every opposing finger out of contact)."""
    c = web.contacts
    fingers = tuple(f for f in spec.opposing if f in c)
    if not fingers:
        raise OppositionError(
            "no_opposing_contact",
            f"none of the opposing fingers {spec.opposing} touches the object",
        )
    pts = np.stack([c[f].point for f in fingers])
    nrm = np.stack([c[f].normal for f in fingers])
    vf2 = pts.mean(axis=0)
    if spec.mode == "pad":
        if "th" not in c:
            raise OppositionError("no_reference_contact", "the thumb does not touch the object")
        op1, n = c["th"].point, c["th"].normal
        op2, n2, on_edge = _meet_web(op1, n, pts, nrm)
        return Opposition("pad", op1, op2, n, n2, op1, vf2, fingers, on_edge)
    if PALM not in c:
        raise OppositionError("no_reference_contact", "the palm does not touch the object")
    palm, n = c[PALM].point, c[PALM].normal
    op1 = vf2 - ((vf2 - palm) @ n) * n  # foot of OP2 on the palm contact's tangent plane
    n2 = _unit(nrm.sum(axis=0))
    return Opposition("palm", op1, vf2, n, -n if n2 is None else n2, palm, vf2, fingers)


def _meet_web(
    op1: np.ndarray, n: np.ndarray, pts: np.ndarray, nrm: np.ndarray
) -> tuple[np.ndarray, np.ndarray, bool]:
    """Where the contact vector from ``op1`` along ``n`` meets the fan's far edges."""
    if len(pts) == 1:
        return pts[0], nrm[0], True
    best: tuple[float, np.ndarray, np.ndarray] | None = None
    for i in range(len(pts) - 1):
        a, b = pts[i], pts[i + 1]
        m = _unit(np.cross(a - op1, b - op1))
        if m is None:
            continue  # a degenerate triangle (the three points in a line)
        p = _unit(n - (n @ m) * m)
        if p is None:
            continue  # the vector stands square to this triangle
        # op1 + t p = a + s (b - a), solved in the triangle's plane (least squares on 3 rows)
        (t, s), *_ = np.linalg.lstsq(np.stack([p, a - b], axis=1), a - op1, rcond=None)
        if t <= 0 or not 0.0 <= s <= 1.0:
            continue
        leave = float(np.arccos(np.clip(p @ n, -1.0, 1.0)))  # how far the vector left
        if best is None or leave < best[0]:
            point = a + s * (b - a)
            normal = _unit((1 - s) * nrm[i] + s * nrm[i + 1])
            best = (leave, point, nrm[i] if normal is None else normal)
    if best is not None:
        return best[1], best[2], True
    # the vector misses every edge: the edge point nearest to its ray
    cand = []
    for i in range(len(pts) - 1):
        a, b = pts[i], pts[i + 1]
        s = _segment_ray_closest(a, b, op1, n)
        q = a + s * (b - a)
        t = max((q - op1) @ n, 0.0)
        cand.append((float(np.linalg.norm(op1 + t * n - q)), q, i, s))
    _, q, i, s = min(cand, key=lambda x: x[0])
    normal = _unit((1 - s) * nrm[i] + s * nrm[i + 1])
    return q, nrm[i] if normal is None else normal, False


def _segment_ray_closest(a: np.ndarray, b: np.ndarray, o: np.ndarray, d: np.ndarray) -> float:
    """Parameter s in [0, 1] of the point of segment a–b closest to the ray o + t d (t >= 0)."""
    best_s, best = 0.0, np.inf
    # the closest point is at an end of the segment or where the two lines come closest
    u = b - a
    w = a - o
    uu, ud, dd, uw, dw = u @ u, u @ d, d @ d, u @ w, d @ w
    den = uu * dd - ud * ud
    cands = [0.0, 1.0]
    if den > _EPS:
        cands.append(float(np.clip((ud * dw - dd * uw) / den, 0.0, 1.0)))
    for s in cands:
        q = a + s * u
        t = max((q - o) @ d / dd, 0.0)
        dist = float(np.linalg.norm(o + t * d - q))
        if dist < best:
            best_s, best = s, dist
    return best_s


@dataclass(frozen=True)
class GripperPose:
    """A parallel-gripper grasp in the object frame: ``position`` the point between the jaws,
    ``rotation`` (3, 3) whose columns are the closing (x), y = z × x and approach (z) axes,
    ``width`` the jaw opening at the contacts (m), ``score`` its antipodal alignment."""

    position: np.ndarray
    rotation: np.ndarray
    width: float
    score: float = 1.0
    extra: dict = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", check_array("position", self.position, (3,)))
        rot = check_array("rotation", self.rotation, (3, 3))
        if not np.allclose(rot.T @ rot, np.eye(3), atol=1e-6) or np.linalg.det(rot) < 0:
            raise ValueError("rotation: not a rotation matrix (orthonormal, determinant +1)")
        object.__setattr__(self, "rotation", rot)
        if not (np.isfinite(self.width) and self.width >= 0):
            raise ValueError(f"width: must be a finite distance >= 0 m, got {self.width}")

    @property
    def closing_axis(self) -> np.ndarray:
        return self.rotation[:, 0]

    @property
    def approach_axis(self) -> np.ndarray:
        return self.rotation[:, 2]

    @property
    def quat(self) -> np.ndarray:
        """The rotation as a unit quaternion, scalar first (w, x, y, z), w >= 0."""
        return matrix_to_quat(self.rotation)

    @property
    def jaws(self) -> tuple[np.ndarray, np.ndarray]:
        """The two jaw contact points: OP1 side, OP2 side."""
        half = self.width / 2.0 * self.closing_axis
        return self.position - half, self.position + half

    @classmethod
    def from_vector(cls, values, score: float = 1.0) -> GripperPose:
        """From ``[x, y, z, qw, qx, qy, qz, width]`` (metres; the quaternion is normalised)."""
        v = check_array("gripper", np.asarray(values, dtype=np.float64).reshape(-1), (8,))
        norm = float(np.linalg.norm(v[3:7]))
        if norm < 1e-6:
            raise ValueError("gripper: the quaternion (values 4-7) has zero norm")
        return cls(v[:3], quat_to_matrix(v[3:7] / norm), float(v[7]), score)

    def to_vector(self) -> np.ndarray:
        return np.concatenate([self.position, self.quat, [self.width]])


def gripper_pose(opp: Opposition, palm_rotation: np.ndarray) -> GripperPose:
    """The parallel-gripper pose of an opposition. The approach axis is the direction the
    palm faces (−y of the palm frame) made perpendicular to the closing axis; where the palm
    faces along the closing axis (a palm opposition squeezes along the palm's normal), the
    direction the fingers point (+z of the palm frame) instead. Either way y = z × x runs
    across the fingers: from the index towards the little finger in a pad grasp, the other way
    in a palm grasp."""
    x = opp.axis
    rot = np.asarray(palm_rotation)
    facing, fingers = -rot[:, 1], rot[:, 2]
    base = facing if abs(facing @ x) <= FACING_MAX_COS else fingers
    z = _unit(base - (base @ x) * x)
    if z is None:
        raise OppositionError("degenerate", "no approach axis perpendicular to the closing")
    y = np.cross(z, x)
    return GripperPose(opp.centre, np.stack([x, y, z], axis=1), opp.width, opp.score)


@dataclass(frozen=True)
class Conversion:
    """One grasp's conversion: the ``gripper`` pose and the ``opposition`` it came from, or
    ``reason`` (and ``message``) when it has none."""

    grasp_type: str | None
    spec: OppositionSpec | None
    opposition: Opposition | None = None
    gripper: GripperPose | None = None
    reason: str | None = None
    message: str | None = None

    @property
    def ok(self) -> bool:
        return self.gripper is not None


def convert_grasps(
    qpos: np.ndarray,
    grasp_types: list[str | None],
    proximity: HandObjectProximity,
    threshold: float = CONTACT_THRESHOLD,
    builder: ContactWebBuilder | None = None,
) -> list[Conversion]:
    """Gripper poses of grasps (N, 29) on one object; ``grasp_types`` names each one's type
    (None: inferred from its contacts, :func:`infer_spec`). An unknown type name is a
    ValueError; a grasp without the contacts its opposition needs gets a reason instead."""
    qpos = check_array("qpos", np.atleast_2d(qpos), (None, POSE_DIM))
    if len(grasp_types) != len(qpos):
        raise ValueError(f"grasp_types: {len(grasp_types)} names for {len(qpos)} grasps")
    specs = [None if t is None else opposition_spec(t) for t in grasp_types]
    builder = builder or ContactWebBuilder(proximity, threshold)
    out = []
    for web, gtype, spec in zip(builder.webs(qpos), grasp_types, specs):
        spec = spec or infer_spec(web)
        if spec is None:
            msg = "neither the thumb nor the palm opposes a finger"
            out.append(Conversion(gtype, None, reason="no_opposition", message=msg))
            continue
        try:
            opp = two_point_opposition(web, spec)
            out.append(Conversion(gtype, spec, opp, gripper_pose(opp, web.palm_rotation)))
        except OppositionError as err:
            out.append(Conversion(gtype, spec, reason=err.reason, message=str(err)))
    return out


def axis_angle_deg(a: np.ndarray, b: np.ndarray, signed: bool = False) -> float:
    """Angle (degrees) between two axes; unsigned (a gripper's closing axis has no sign, the
    jaws being alike) unless ``signed``."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    dot = float(a @ b)
    # atan2 of the cross and dot products: exact near 0° and 180°, where arccos is not
    angle = float(np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b)), dot)))
    return angle if signed else min(angle, 180.0 - angle)


# a grasp is where a gripper is when its own two-point opposition's closing axis and centre are
# this close to the gripper's (issue targets: 15° and 1.5 cm)
WITHIN_ANGLE_DEG = 15.0
WITHIN_CENTRE_CM = 1.5


def gripper_agreement(
    gripper: GripperPose, conversion: Conversion, max_angle: float, max_centre_cm: float
) -> dict:
    """How a generated grasp sits against the gripper that prompted it: its two-point
    opposition (the gripper pose it converts to: closing axis OP1 → OP2 and centre;
    ``angle_deg``, ``centre_cm``, ``within``; where OP1 and OP2 land against the gripper's
    jaws, ``op1_cm`` / ``op2_cm``, and its contact vector's angle to the closing axis,
    ``normal_deg``) and its virtual-finger line (reference contact →
    opposing fingers' centroid and their midpoint; ``vf_*``, which also counts the
    conversion's own deviation from that line)."""
    if not conversion.ok:
        return {"converted": False, "within": False, "vf_within": False,
                "reason": conversion.reason}  # fmt: skip
    o, g = conversion.opposition, conversion.gripper
    angle = axis_angle_deg(g.closing_axis, gripper.closing_axis)
    centre = float(np.linalg.norm(g.position - gripper.position)) * 100
    vf_angle = axis_angle_deg(o.original_axis, gripper.closing_axis)
    vf_centre = float(np.linalg.norm(o.original_centre - gripper.position)) * 100
    jaw1, jaw2 = gripper.jaws
    return {
        "converted": True,
        "mode": o.mode,
        "angle_deg": angle,
        "centre_cm": centre,
        # where its opposition lands against the gripper's: each opposition point's distance to
        # the gripper's jaw on its side, and the contact vector's angle to the closing axis
        # (the axis follows it: a palm grasp's is the palm contact's normal, a pad grasp's the
        # thumb contact's normal turned into the plane of the opposing fingers' web)
        "op1_cm": float(np.linalg.norm(o.op1 - jaw1)) * 100,
        "op2_cm": float(np.linalg.norm(o.op2 - jaw2)) * 100,
        "normal_deg": axis_angle_deg(o.normal, gripper.closing_axis),
        "within": bool(angle <= max_angle and centre <= max_centre_cm),
        "vf_angle_deg": vf_angle,
        "vf_centre_cm": vf_centre,
        "vf_within": bool(vf_angle <= max_angle and vf_centre <= max_centre_cm),
    }


# m: the cloud points within this distance of a gripper's closing line are where its jaws
# can meet the object (doubled once when too few lie that close)
LINE_RADIUS = 0.003
LINE_MIN_POINTS = 3


def jaw_contacts(gripper: GripperPose, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where the gripper's jaws meet the object: of the cloud points near the closing line,
    the first one each jaw reaches closing from its side (OP1 side, OP2 side). The given width
    need not be exact (a planner's opening); ValueError if the line misses the object."""
    points = check_array("points", points, (None, 3))
    x = gripper.closing_axis
    rel = points - gripper.position
    t = rel @ x
    off = np.linalg.norm(rel - t[:, None] * x, axis=1)
    for radius in (LINE_RADIUS, 2 * LINE_RADIUS):
        near = off <= radius
        if near.sum() >= LINE_MIN_POINTS:
            break
    else:
        raise ValueError(
            f"gripper: its closing line passes {off.min() * 1e3:.1f} mm from the object's "
            f"nearest point; the jaws would close on nothing (is the pose in the object frame?)"
        )
    idx = np.flatnonzero(near)
    return points[idx[np.argmin(t[idx])]], points[idx[np.argmax(t[idx])]]


# m: fingertip contacts sit about this far apart across the hand (the pitch of the index,
# middle and ring knuckles in the hand model), along the gripper's y axis
FINGER_PITCH = 0.022
# m: a gripper's own jaw point this close to the cloud is taken as the contact (a pose from
# `dexter convert` puts its jaws on OP1 and OP2); farther (a planner's opening), the point
# where the closing line meets the cloud is
JAW_ON_SURFACE = 0.01


def gripper_steering(
    gripper: GripperPose, points: np.ndarray, grasp_type: str | None = None
) -> list[tuple[str, np.ndarray]]:
    """Steering contacts that ask for a dexterous grasp holding the object where the gripper
    would: the reference link of the type's opposition (thumb tip, or palm) at the OP1 jaw's
    contact, and the opposing fingertips side by side around the OP2 jaw's, one finger pitch
    apart along the gripper's y axis in the order the hand puts them (so that the opposing
    virtual finger is centred on OP2), each point moved to the nearest cloud point. Without a
    type, a thumb–index pinch."""
    points = check_array("points", points, (None, 3))
    spec = OppositionSpec("pad", ("ff",)) if grasp_type is None else opposition_spec(grasp_type)
    c1, c2 = jaw_contacts(gripper, points)

    def nearest(p: np.ndarray) -> np.ndarray:
        return points[int(np.argmin(np.linalg.norm(points - p, axis=1)))]

    jaws = []
    for own, hit in zip(gripper.jaws, (c1, c2)):
        on = float(np.min(np.linalg.norm(points - own, axis=1))) <= JAW_ON_SURFACE
        jaws.append(own if on else hit)
    # the hand puts its fingers along +y of a pad grasp's gripper frame, along -y of a palm's
    sign = 1.0 if spec.mode == "pad" else -1.0
    k = len(spec.opposing)
    out = [(spec.reference_link, nearest(jaws[0]))]
    for i, f in enumerate(spec.opposing):
        offset = sign * (i - (k - 1) / 2.0) * FINGER_PITCH
        out.append((f"rh_{f}distal", nearest(jaws[1] + offset * gripper.rotation[:, 1])))
    return out


def convert_table(
    table: GraspTable,
    threshold: float = CONTACT_THRESHOLD,
    grasp_type: str | None = None,
) -> list[Conversion]:
    """:func:`convert_grasps` for every row of a grasp table, object by object (one compiled
    scene each); ``grasp_type`` stands for every row's type when given."""
    if grasp_type is not None:
        opposition_spec(grasp_type)
    out: list[Conversion | None] = [None] * len(table)
    for (_, path, scale), rows in table.groups().items():
        prox = HandObjectProximity(load_convex_pieces(path, scale), margin=max(0.02, threshold))
        types = [grasp_type or table.grasp_type[i] for i in rows]
        # a type the templates do not know (another dataset's taxonomy) is inferred instead
        types = [t if t in OPPOSITION else None for t in types]
        for i, conv in zip(rows, convert_grasps(table.grasps.qpos[rows], types, prox, threshold)):
            out[i] = conv
    return out  # type: ignore[return-value]
