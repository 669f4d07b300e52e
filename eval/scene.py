"""One compiled MuJoCo scene per (object, scale): the hand, the object and the protocol settings.

Built with ``MjSpec`` from the foundation's free-floating hand (``dexter_lm.hand.mjcf``):

- the object's convex pieces sit on a free body ``object`` whose total mass is
  :attr:`SimOptions.object_mass` (split over the pieces by hull volume), placed so that at
  rest the pieces are where the file puts them: the grasp is in the object frame, so the
  world frame *is* the object frame. The body itself sits at the pieces' centre (precision,
  see ``__init__``), and the object's motion is measured at its centre of mass, so nothing
  depends on where the mesh's origin lies;
- a mocap body ``hand_mocap`` is welded to the palm, so the hand root follows a commanded pose
  while fingers and object interact through contacts (DexGraspBench holds the hand this way);
- option settings are DexGraspBench/Dexonomy's: timestep 0.004, ``implicitfast``, elliptic
  cone, impratio 10, 2 noslip iterations, gravity off, friction [0.6, 0.02], condim 4.

The scene compiles once and is reused for every grasp on that object: ``reset`` clears all
state (including the warm start), which keeps verdicts independent of evaluation order and of
how grasps are split over worker processes.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from scipy.spatial import ConvexHull

from dexter_lm.grasp.grasp import POSE_DIM
from dexter_lm.hand.contact import HandObjectProximity, add_object_pieces
from dexter_lm.hand.mjcf import HandModelOptions, hand_xml_path

Pieces = list[tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class SimOptions:
    """The protocol's physics settings (change them only to study the protocol itself)."""

    timestep: float = 0.004
    impratio: float = 10.0
    noslip_iterations: int = 2
    friction: tuple[float, float] = (0.6, 0.02)  # sliding, torsional
    condim: int = 4
    object_mass: float = 0.1
    kp: float = 5.0  # DexGraspBench's Shadow Hand position gains
    force_range: float = 3.0
    visual_meshes: bool = True  # STL visuals: only for rendering, never collide
    # -- collision cost (docs/scale.md): the defaults are the exact geometry ------------------
    # MuJoCo's several contact points per convex pair (a finger lying along a face touches it
    # along a line, not at a point); False keeps one point per pair: cheaper contacts and a
    # smaller constraint problem, but a different contact model, so some verdicts change
    multiccd: bool = True
    # at most this many vertices on each convex piece's hull (None: all): a cheaper collision
    # test per piece, on a slightly smaller object
    max_hull_vertices: int | None = None

    def __post_init__(self) -> None:
        for name in ("timestep", "impratio", "object_mass", "kp", "force_range"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"{name}: must be positive and finite, got {value}")
        if self.condim not in (1, 3, 4, 6):
            raise ValueError(f"condim: must be 1, 3, 4 or 6, got {self.condim}")
        if self.max_hull_vertices is not None and self.max_hull_vertices < 4:
            raise ValueError(
                f"max_hull_vertices: a hull needs at least 4 vertices, got {self.max_hull_vertices}"
            )

    @classmethod
    def preset(cls, name: str, **kwargs) -> SimOptions:
        """``exact`` (the default geometry and contacts) or ``fast`` (one contact point per
        convex pair; the hulls stay whole, since capping them changes more verdicts than it
        saves time): the collision presets of ``dexter eval --collision``; their verdict
        agreement and speed are measured in docs/scale.md."""
        if name not in COLLISION_PRESETS:
            raise ValueError(f"collision: must be one of {sorted(COLLISION_PRESETS)}, got {name!r}")
        return cls(**COLLISION_PRESETS[name], **kwargs)


COLLISION_PRESETS: dict[str, dict] = {
    "exact": {},
    "fast": {"multiccd": False},
}


def _hull_volume(vertices: np.ndarray) -> float:
    try:
        return float(ConvexHull(vertices).volume)
    except Exception:  # flat or degenerate scrap: weigh it as nothing
        return 0.0


class GraspScene:
    """Hand + object for one object at one scale, plus its proximity model."""

    def __init__(self, pieces: Pieces, options: SimOptions = SimOptions()) -> None:
        if not pieces:
            raise ValueError("pieces: the object needs at least one convex piece")
        self.options = options
        self.pieces = pieces
        hand_opts = HandModelOptions(
            kp=options.kp, force_range=options.force_range, visual_meshes=options.visual_meshes
        )
        spec = mujoco.MjSpec.from_file(str(hand_xml_path(hand_opts)))
        spec.option.timestep = options.timestep
        spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
        spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
        spec.option.impratio = options.impratio
        spec.option.noslip_iterations = options.noslip_iterations
        spec.option.gravity = [0.0, 0.0, 0.0]
        if not options.multiccd:
            spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_MULTICCD
        friction = [options.friction[0], options.friction[1], 1e-4]
        for body in spec.bodies:
            if body.name.startswith("rh_"):
                # the gravity protocol loads the object only; the hand is held, not weighed
                body.gravcomp = 1.0
        for geom in spec.geoms:
            if geom.contype or geom.conaffinity:
                geom.friction = friction
                geom.condim = options.condim

        # the body sits at the pieces' bounding-box centre and holds them relative to it:
        # MuJoCo stores mesh vertices in single precision, which, far from the origin, would
        # round a mesh metres away by micrometres and make its physics differ from the same
        # mesh at the origin (the body's pose is double precision)
        everything = np.concatenate([np.asarray(v, np.float64) for v, _ in pieces])
        self.object_origin = (everything.min(0) + everything.max(0)) / 2
        obj = spec.worldbody.add_body(name="object", pos=self.object_origin.tolist())
        obj.add_freejoint(name="object_root")
        local = [(np.asarray(v, np.float64) - self.object_origin, f) for v, f in pieces]
        names = add_object_pieces(spec, local, body=obj)
        if options.max_hull_vertices is not None:
            for name in names:
                spec.mesh(name).maxhullvert = options.max_hull_vertices
        volumes = np.array([_hull_volume(v) for v, _ in pieces])
        if volumes.sum() <= 0:
            volumes = np.ones(len(pieces))
        for name, vol in zip(names, volumes):
            geom = spec.geom(name)
            geom.friction = friction
            geom.condim = options.condim
            # a piece's share of the mass by hull volume; a tiny floor keeps inertia positive
            geom.mass = max(options.object_mass * vol / volumes.sum(), 1e-6)

        mocap = spec.worldbody.add_body(name="hand_mocap", mocap=True)
        mocap.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.005, 0, 0], contype=0,
                       conaffinity=0, group=5, rgba=[0, 0, 0, 0])  # fmt: skip
        spec.add_equality(
            type=mujoco.mjtEq.mjEQ_WELD,
            name1="hand_mocap",
            name2="rh_palm",
            objtype=mujoco.mjtObj.mjOBJ_BODY,
            data=[0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 1, 0],
        )
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.object_body = m.body("object").id
        self.mocap_id = int(m.body_mocapid[m.body("hand_mocap").id])
        self.object_qadr = int(m.jnt_qposadr[m.joint("object_root").id])
        self.object_dofadr = int(m.jnt_dofadr[m.joint("object_root").id])
        if self.object_qadr != POSE_DIM:
            raise RuntimeError(f"object joint at qpos {self.object_qadr}, expected {POSE_DIM}")
        self.object_mass = float(m.body_subtreemass[self.object_body])
        # the object's centre of mass at rest (object frame = world frame at reset): motion is
        # measured there, never at the mesh's origin, which may lie anywhere
        self.object_com0 = self.object_origin + m.body_ipos[self.object_body]
        self._proximity: HandObjectProximity | None = None

    @property
    def proximity(self) -> HandObjectProximity:
        """Collision-distance model (margin 2 cm) of the same hand and pieces, built lazily."""
        if self._proximity is None:
            self._proximity = HandObjectProximity(self.pieces, margin=0.02)
        return self._proximity

    def reset(self, hand_qpos: np.ndarray) -> None:
        """Clear all state; hand at ``hand_qpos`` (29,), object at rest (its frame on the world
        frame), ctrl = joints."""
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[:POSE_DIM] = hand_qpos
        d.qpos[self.object_qadr : self.object_qadr + 7] = [*self.object_origin, 1, 0, 0, 0]
        self.command(hand_qpos)
        mujoco.mj_forward(m, d)

    def command(self, hand_qpos: np.ndarray) -> None:
        """Mocap root target and joint position targets from a (29,) hand pose."""
        d = self.data
        d.mocap_pos[self.mocap_id] = hand_qpos[:3]
        d.mocap_quat[self.mocap_id] = hand_qpos[3:7]
        d.ctrl[:] = hand_qpos[7:]

    def object_pose(self) -> np.ndarray:
        """The object body's pose in the world: xyz of the body (at rest, ``object_origin``:
        the pieces' bounding-box centre) and its wxyz rotation."""
        return self.data.qpos[self.object_qadr : self.object_qadr + 7].copy()

    def object_motion(self) -> tuple[float, float]:
        """How far the object moved since :meth:`reset`: (translation of its centre of mass
        in metres, rotation in degrees).

        Both are independent of where the mesh's origin lies: read at the frame origin, a
        small turn of an object whose origin is a metre from its body would count as a large
        move (the origin swings on a long arm), so the same grasp on the same object would
        pass or fail with the mesh file's choice of origin. The centre of mass is the point
        the simulator loads (``xfrc_applied`` and gravity act there), and a rotation's angle
        is the same about every point.
        """
        d = self.data
        translation = float(np.linalg.norm(d.xipos[self.object_body] - self.object_com0))
        return translation, rotation_angle_deg(d.xquat[self.object_body])


def rotation_angle_deg(quat: np.ndarray) -> float:
    """Angle of a rotation given as a wxyz quaternion, in degrees."""
    q = np.asarray(quat, dtype=np.float64)
    w = abs(q[0]) / max(np.linalg.norm(q), 1e-12)
    return float(np.degrees(2.0 * np.arccos(np.clip(w, -1.0, 1.0))))
