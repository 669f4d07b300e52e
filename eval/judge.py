"""Judge one grasp in one scene: validate, derive missing stages, pre-check, simulate, measure.

This is the single success test: the runner, the Python API and the data engine all call
:func:`judge_grasp`. It never raises for a bad grasp; every failure is a verdict with a reason
(``non_finite``, ``bad_shape``, ``joint_limits``, ``penetration``, ``self_penetration``,
``dropped``, ``unstable``, ``timeout``, ``error``; the runner adds ``worker_lost``).

Joints past their limits: the simulator clamps them, so it judges the nearest pose the hand can
take. The verdict records the largest excess (``joint_limit_excess``, radians, over the grasp and
its stages) whenever it passes :data:`JOINT_LIMIT_SLACK`, and a grasp more than
``ProtocolConfig.joint_limit_cap`` past a limit is refused (``joint_limits``) rather than
judged as another grasp.
"""

from __future__ import annotations

import time
import traceback
from dataclasses import dataclass, field

import numpy as np

from dexter_lm.grasp.grasp import POSE_DIM
from dexter_lm.hand.names import JOINTS
from eval.derive import DeriveRule, derive_stages, unit_quat
from eval.metrics import GraspContext, grasp_metrics
from eval.protocols import ProtocolConfig, SimTimeout, SimUnstable, run_protocol
from eval.scene import GraspScene


@dataclass
class EvalItem:
    """One grasp to judge. Arrays are kept raw (NaN allowed) so bad rows become verdicts."""

    grasp_id: str
    object_id: str
    object_path: str
    scale: float
    qpos: np.ndarray
    pregrasp: np.ndarray | None = None
    squeeze: np.ndarray | None = None
    grasp_type: str | None = None
    extra: dict = field(default_factory=dict)

    @property
    def scene_key(self) -> tuple[str, float]:
        return (str(self.object_path), float(self.scale))


def _pose(name: str, value) -> np.ndarray:
    arr = np.array(value, dtype=np.float64).reshape(-1)  # a copy: never touch the caller's
    if arr.shape != (POSE_DIM,):
        raise _Reject("bad_shape", f"{name}: expected {POSE_DIM} values, got {arr.size}")
    if not np.isfinite(arr).all():
        i = int(np.argmin(np.isfinite(arr)))
        raise _Reject("non_finite", f"{name}: non-finite value {arr[i]} at index {i}")
    if np.abs(arr[3:7]).max() < 1e-6:
        raise _Reject("bad_shape", f"{name}: root quaternion has zero norm")
    q = unit_quat(arr[3:7])
    arr[3:7] = -q if q[0] < 0 else q  # w >= 0, as the grasp table stores it
    return arr


# radians past a limit that are float noise of an optimiser, as in
# :func:`dexter_lm.grasp.grasp.check_joint_limits`: not worth reporting
JOINT_LIMIT_SLACK = 0.02


def joint_limit_excess(
    poses: list[np.ndarray], lower: np.ndarray, upper: np.ndarray
) -> tuple[float, str]:
    """Largest distance (radians, >= 0) of any joint of ``poses`` past its limit, and which."""
    joints = np.stack([p[POSE_DIM - len(lower) :] for p in poses])
    excess = np.maximum(lower - joints, joints - upper).max(axis=0)
    k = int(np.argmax(excess))
    return max(float(excess[k]), 0.0), JOINTS[k]


class _Reject(Exception):
    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


def judge_grasp(
    scene: GraspScene,
    item: EvalItem,
    config: ProtocolConfig = ProtocolConfig(),
    rule: DeriveRule = DeriveRule(),
    metrics: tuple[str, ...] | None = None,
    lower: np.ndarray | None = None,
    upper: np.ndarray | None = None,
) -> dict:
    """Verdict for one grasp as a JSON-ready dict (``success``, ``reason``, per-direction…)."""
    t0 = time.perf_counter()
    out: dict = {
        "grasp_id": item.grasp_id,
        "object_id": item.object_id,
        "scale": float(item.scale),
        "grasp_type": item.grasp_type,
        "protocol": config.name,
        "success": False,
        "reason": None,
        "message": None,
    }
    try:
        grasp = _pose("qpos", item.qpos)
        pre = None if item.pregrasp is None else _pose("pregrasp", item.pregrasp)
        squeeze = None if item.squeeze is None else _pose("squeeze", item.squeeze)
        prox = scene.proximity
        if lower is None or upper is None:
            lower = prox.model.jnt_range[1:, 0]
            upper = prox.model.jnt_range[1:, 1]
        given = [p for p in (grasp, pre, squeeze) if p is not None]
        excess, joint = joint_limit_excess(given, lower, upper)
        if excess > JOINT_LIMIT_SLACK:
            out["joint_limit_excess"] = excess
        if excess > config.joint_limit_cap:
            raise _Reject(
                "joint_limits",
                f"{joint} is {excess:.3f} rad past its limit (cap {config.joint_limit_cap:.3f} "
                f"rad): the simulator would clamp it and judge another pose",
            )
        out["derived_stages"] = pre is None or squeeze is None
        if out["derived_stages"]:
            d_pre, d_sq = derive_stages(grasp, prox, lower, upper, rule)
            pre = d_pre if pre is None else pre
            squeeze = d_sq if squeeze is None else squeeze
        res = prox.query(grasp[None])
        pen = float(res.max_penetration[0])
        self_pen = float(res.self_penetration[0])
        out["max_penetration"] = pen
        out["self_penetration"] = self_pen
        pen_ok = pen <= config.penetration_cap and self_pen <= config.penetration_cap
        out["penetration_ok"] = bool(pen_ok)
        sim = None
        if pen_ok or config.name == "gravity":
            sim = run_protocol(scene, pre, grasp, squeeze, config)
            dirs = sim["directions"]
            out["directions"] = dirs
            out["n_steps"] = sim["n_steps"]
            held = [r["held"] for r in dirs]
            out["held_count"] = int(sum(held))
            out["all_six"] = bool(len(held) == 6 and all(held))
            if config.name == "gravity":
                out["any_of_six"] = bool(any(held))
        else:
            out["n_steps"] = 0
            out["all_six"] = False
        if not pen_ok and config.name == "force":
            out["reason"] = "penetration" if pen > config.penetration_cap else "self_penetration"
            out["message"] = f"hand-object {pen * 1e3:.1f} mm, hand-hand {self_pen * 1e3:.1f} mm"
        out["success"] = bool(out["all_six"] and pen_ok)
        if not out["success"] and out["reason"] is None:
            out["reason"] = "dropped" if out["all_six"] is False else "penetration"
        ctx = GraspContext(scene=scene, grasp=grasp, proximity=res, sim=sim, verdict=out)
        out["metrics"] = grasp_metrics(ctx, metrics)
    except _Reject as err:
        out["reason"], out["message"] = err.reason, str(err)
    except SimTimeout as err:
        out["reason"], out["message"] = "timeout", str(err)
    except SimUnstable as err:
        out["reason"], out["message"] = "unstable", str(err)
    except Exception as err:  # never let one grasp kill a run; the message says what broke
        out["reason"] = "error"
        out["message"] = f"{type(err).__name__}: {err} | " + traceback.format_exc(limit=3)
    out["time_s"] = time.perf_counter() - t0
    return out
