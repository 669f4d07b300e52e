"""The simulated success tests: DexGraspBench's force protocol and DexGraspNet's gravity one.

Both run the same approach: reset to the pregrasp, interpolate the commanded pose (mocap root +
joint targets) pregrasp → grasp in 0.4 s and grasp → squeeze in 0.4 s. The state at the end of
the approach is saved once and restored for each of the six loads (simulation is
deterministic, so this equals re-running the approach six times, at a sixth of the cost).

- ``force``: push the object with ``10·m`` newtons along ±x, ±y, ±z for 2 s each; success only
  if in all six it ends < 5 cm and < 15° from its initial pose. A hand that penetrates the
  object or itself by more than 1 cm fails before simulation. Stops at the first failing
  direction (the verdict is the same; the remaining directions are reported as not run).
- ``gravity``: gravity of 9.81 m/s² on the object (the hand is gravity-compensated, it is held)
  along each of the six directions for 2 s; all six are always run, and the verdict reports
  ``all 6`` and ``at least 1 of 6`` (DextER's DexGYS port counts the latter). Penetration is not
  a pre-check here but a separate flag, ``penetration_ok``.

Two options end a direction before its 2 s (both off by default; :func:`_hold`):
``stop_when_dropped`` once the object's failure is certain, ``stop_when_settled`` once it has
come to rest well inside the thresholds (an extrapolation, measured against full runs).

Thresholds are measured against the object's initial pose, so a squeeze that knocks the
object away fails as it should; the translation is that of the object's centre of mass (see
:meth:`GraspScene.object_motion`), so a verdict never depends on where the mesh's origin is.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field

import mujoco
import numpy as np

from dexter_lm.grasp.constants import PENETRATION_CAP
from eval.derive import unit_quat
from eval.scene import GraspScene

DIRECTIONS = ("+x", "-x", "+y", "-y", "+z", "-z")
DIRECTION_VECTORS = {
    "+x": (1, 0, 0), "-x": (-1, 0, 0), "+y": (0, 1, 0), "-y": (0, -1, 0),
    "+z": (0, 0, 1), "-z": (0, 0, -1),
}  # fmt: skip
PROTOCOLS = ("force", "gravity")


class SimTimeout(RuntimeError):
    pass


class SimUnstable(RuntimeError):
    pass


@dataclass(frozen=True)
class ProtocolConfig:
    """Protocol numbers; the defaults *are* the protocol (never soften them for speed)."""

    name: str = "force"
    approach_time: float = 0.4  # each of pregrasp → grasp and grasp → squeeze, seconds
    hold_time: float = 2.0
    force_per_mass: float = 10.0  # force protocol: N per kg of object
    gravity: float = 9.81  # gravity protocol: m/s²
    max_translation: float = 0.05
    max_rotation_deg: float = 15.0
    penetration_cap: float = PENETRATION_CAP  # hand–object and hand–hand, metres
    # radians past a joint limit beyond which a grasp is refused (``joint_limits``) instead of
    # simulated: the simulator clamps joints to their limits, so it would judge another pose.
    # A little past a limit is an optimiser's slack or another hand model's limits (the verdict
    # then records how far, ``joint_limit_excess``); 45 degrees past is a different grasp.
    joint_limit_cap: float = float(np.pi / 4)
    stop_at_first_failure: bool | None = None  # None: force stops, gravity runs all six
    # end a direction as soon as its failure is certain (see :func:`_hold`): the same verdicts
    # in fewer steps; the dropped direction's motion is then the one at the stop. Off by
    # default, so that the published records are the full 2 s ones; left out of the repr while
    # off, so that the digests of verdicts judged without it stay as they were
    stop_when_dropped: bool = field(default=False, repr=False)
    # end a direction once the object has come to rest well inside the thresholds (see
    # :func:`_hold`): fewer steps, not a certainty, so off by default and measured
    stop_when_settled: bool = field(default=False, repr=False)
    timeout_s: float = 60.0  # wall clock per grasp: an unstable simulation never hangs a run

    def __post_init__(self) -> None:
        if self.name not in PROTOCOLS:
            raise ValueError(f"protocol: must be one of {PROTOCOLS}, got {self.name!r}")
        for field_name in ("approach_time", "hold_time", "max_translation", "max_rotation_deg",
                           "penetration_cap", "joint_limit_cap", "timeout_s"):  # fmt: skip
            value = getattr(self, field_name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"{field_name}: must be positive and finite, got {value}")

    @property
    def stops_early(self) -> bool:
        if self.stop_at_first_failure is None:
            return self.name == "force"
        return self.stop_at_first_failure


class _Clock:
    def __init__(self, limit: float) -> None:
        self.start, self.limit, self.steps = time.perf_counter(), limit, 0

    def step(self, m: mujoco.MjModel, d: mujoco.MjData, n: int) -> None:
        for k in range(n):
            mujoco.mj_step(m, d)
            if k % 25 == 0:
                if (
                    not np.isfinite(d.qpos).all()
                    or d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number
                ):
                    raise SimUnstable("simulation became unstable (non-finite state)")
                if time.perf_counter() - self.start > self.limit:
                    raise SimTimeout(f"per-grasp time limit of {self.limit:g} s exceeded")
        self.steps += n


def _interpolate(scene: GraspScene, a: np.ndarray, b: np.ndarray, steps: int, clock: _Clock):
    m, d = scene.model, scene.data
    for k in range(1, steps + 1):
        t = k / steps
        target = (1 - t) * a + t * b
        q = target[3:7]
        if np.dot(a[3:7], b[3:7]) < 0:  # shortest path between the two root rotations
            q = (1 - t) * a[3:7] - t * b[3:7]
        target[3:7] = unit_quat(q)
        scene.command(target)
        clock.step(m, d, 1)


# the options that end a direction early: left out of the config's repr, so a verdict's
# digest names those that are on (eval.runner.input_key) and a full run's stays as it was
EARLY_ENDS = ("stop_when_dropped", "stop_when_settled")
DROP_CHECK_STEPS = 25  # how often a direction looks for a certain drop, or for rest
SETTLE_MIN_S = 0.4  # stop_when_settled: no direction ends before this
SETTLE_WINDOW_S = 0.2  # the speeds it extrapolates are the fastest over this last stretch


def _hold(
    scene: GraspScene, clock: _Clock, n: int, vec: np.ndarray, config: ProtocolConfig
) -> dict:
    """Run one direction's ``n`` steps, or fewer where the config allows; returns what to add
    to the direction's record (nothing for a full run).

    - ``stop_when_dropped``: stop once the object is certain to fail: beyond the translation
      threshold along the push, moving on along it, and touching nothing. A free object under
      a constant push (the force protocol's load, or the gravity protocol's, with the hand held
      still) only gets farther along it from then on, so its translation at the end of the 2 s
      would be past the threshold too ("stopped_at_s").
    - ``stop_when_settled``: stop once the object has come to rest well inside the thresholds:
      after :data:`SETTLE_MIN_S`, where its motion plus its fastest speed over the last
      :data:`SETTLE_WINDOW_S` kept up for the rest of the 2 s stays within half of each
      threshold ("settled_at_s"). An extrapolation, not a certainty: a grasp that slips late
      would be judged held, so its agreement with full runs is measured (docs/scale.md).
    """
    m, d = scene.model, scene.data
    if not (config.stop_when_dropped or config.stop_when_settled):
        clock.step(m, d, n)
        return {}
    body = scene.object_body
    dt = float(m.opt.timestep)
    window = max(1, round(SETTLE_WINDOW_S / (DROP_CHECK_STEPS * dt)))
    speeds: deque[tuple[float, float]] = deque(maxlen=window)  # the last window's
    done = 0
    while done < n:
        k = min(DROP_CHECK_STEPS, n - done)
        clock.step(m, d, k)
        done += k
        if config.stop_when_dropped:
            along = float((d.xipos[body] - scene.object_com0) @ vec)
            if (
                along > config.max_translation
                and float(d.cvel[body, 3:] @ vec) >= 0
                and not np.any(m.geom_bodyid[d.contact.geom[: d.ncon]] == body)
            ):
                return {"stopped_at_s": done * dt}
        if config.stop_when_settled:
            speeds.append((float(np.linalg.norm(d.cvel[body, 3:])),
                           float(np.degrees(np.linalg.norm(d.cvel[body, :3])))))  # fmt: skip
            if done * dt < SETTLE_MIN_S or len(speeds) < window:
                continue
            left = (n - done) * dt
            v = max(a for a, _ in speeds)
            w = max(b for _, b in speeds)
            translation, rotation = scene.object_motion()
            if (
                translation + v * left < 0.5 * config.max_translation
                and rotation + w * left < 0.5 * config.max_rotation_deg
            ):
                return {"settled_at_s": done * dt}
    return {}


def run_protocol(
    scene: GraspScene,
    pregrasp: np.ndarray,
    grasp: np.ndarray,
    squeeze: np.ndarray,
    config: ProtocolConfig,
) -> dict:
    """Simulate one grasp; returns ``{"directions": [...], "n_steps", "approach_pose",
    "approach_motion"}`` (the object's pose and its (translation, rotation) after the approach).

    Each direction entry: ``{"direction", "translation", "rotation_deg", "held"}``; directions
    skipped after an early stop are absent. Raises :class:`SimTimeout` / :class:`SimUnstable`.
    """
    m, d = scene.model, scene.data
    clock = _Clock(config.timeout_s)
    n_approach = max(1, round(config.approach_time / m.opt.timestep))
    n_hold = max(1, round(config.hold_time / m.opt.timestep))
    scene.reset(pregrasp)
    _interpolate(scene, pregrasp, grasp, n_approach, clock)
    _interpolate(scene, grasp, squeeze, n_approach, clock)
    approach_pose = scene.object_pose()
    approach_motion = scene.object_motion()
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    state = np.empty(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, d, state, spec)
    body = scene.object_body
    results = []
    try:
        for name in DIRECTIONS:
            mujoco.mj_setState(m, d, state, spec)
            vec = np.asarray(DIRECTION_VECTORS[name], dtype=np.float64)
            d.xfrc_applied[:] = 0.0
            if config.name == "force":
                d.xfrc_applied[body, :3] = config.force_per_mass * scene.object_mass * vec
            else:
                m.opt.gravity[:] = config.gravity * vec
            stop = _hold(scene, clock, n_hold, vec, config)
            translation, rotation = scene.object_motion()
            held = translation < config.max_translation and rotation < config.max_rotation_deg
            results.append({"direction": name, "translation": translation,
                            "rotation_deg": rotation, "held": bool(held), **stop})  # fmt: skip
            if not held and config.stops_early:
                break
    finally:
        m.opt.gravity[:] = 0.0
        d.xfrc_applied[:] = 0.0
    return {"directions": results, "n_steps": clock.steps, "approach_pose": approach_pose,
            "approach_motion": approach_motion}  # fmt: skip
