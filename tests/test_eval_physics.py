"""Physical soundness of the success test on known cases (real MuJoCo, no mocks)."""

from __future__ import annotations

import numpy as np
import pytest
from eval_fixtures import WRAP_QPOS, away_qpos, cylinder_pieces, inside_qpos

from eval.api import SuccessTest
from eval.derive import DeriveRule, closing_direction, derive_stages
from eval.protocols import ProtocolConfig
from eval.scene import GraspScene, SimOptions


@pytest.fixture(scope="module")
def scene() -> GraspScene:
    return GraspScene(cylinder_pieces(), SimOptions(visual_meshes=False))


def test_scene_follows_the_protocol_settings(scene):
    import mujoco

    m = scene.model
    assert m.opt.timestep == pytest.approx(0.004)
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert m.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    assert m.opt.impratio == pytest.approx(10) and m.opt.noslip_iterations == 2
    assert np.allclose(m.opt.gravity, 0)
    assert scene.object_mass == pytest.approx(0.1)
    obj_geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == scene.object_body]
    assert len(obj_geoms) == 2
    assert np.allclose(m.geom_friction[obj_geoms[0]][:2], [0.6, 0.02])
    assert m.geom_condim[obj_geoms[0]] == 4
    assert m.neq == 1 and m.nmocap == 1  # the palm is held by a mocap weld
    assert np.allclose(m.actuator_gainprm[:, 0], 5.0)


def test_firm_wrap_of_a_cylinder_holds_in_all_six_directions(scene):
    verdict = SuccessTest(scene).check(WRAP_QPOS)
    rec = verdict.record
    assert verdict.success, rec
    assert rec["reason"] is None and rec["held_count"] == 6
    assert [d["direction"] for d in rec["directions"]] == ["+x", "-x", "+y", "-y", "+z", "-z"]
    assert max(d["translation"] for d in rec["directions"]) < 0.05
    assert rec["derived_stages"] is True


def test_hand_three_cm_away_with_clearance_fails(scene):
    q = away_qpos(0.03)
    clearance = scene.proximity.query(q[None]).distance.min()
    assert clearance >= 0.005, f"test setup: the hand must clear the object, got {clearance}"
    rec = SuccessTest(scene).check(q).record
    assert not rec["success"] and rec["reason"] == "dropped"
    assert rec["directions"][0]["translation"] > 0.05  # nothing holds the object


def test_hand_deep_inside_fails_before_simulation(scene):
    q = inside_qpos(0.03)
    rec = SuccessTest(scene).check(q).record
    assert not rec["success"] and rec["reason"] == "penetration"
    assert rec["max_penetration"] > 0.01 and rec["n_steps"] == 0


def test_nan_grasp_is_a_failed_verdict_not_a_crash(scene):
    q = WRAP_QPOS.copy()
    q[9] = np.nan
    verdict = SuccessTest(scene).check(q)
    assert not verdict.success and verdict.reason == "non_finite"
    assert "index 9" in verdict.record["message"]
    assert SuccessTest(scene).check(np.zeros(5)).reason == "bad_shape"


def test_derived_stages_open_back_off_and_close(scene):
    prox = scene.proximity
    lo, hi = prox.model.jnt_range[1:, 0], prox.model.jnt_range[1:, 1]
    u = closing_direction(WRAP_QPOS, prox)
    # every finger touches: each finger's largest step is 1, flexion (J1 of FF) closes (> 0)
    for sl in (slice(0, 4), slice(4, 8), slice(8, 12), slice(12, 17), slice(17, 22)):
        assert np.max(np.abs(u[sl])) == pytest.approx(1.0)
    assert u[2] > 0
    pre, squeeze = derive_stages(WRAP_QPOS, prox, lo, hi, DeriveRule())
    d_pre = prox.query(pre[None]).distance.min()
    d_grasp = prox.query(WRAP_QPOS[None]).distance.min()
    d_sq = prox.query(squeeze[None]).distance.min()
    assert d_pre > d_grasp > d_sq  # pregrasp clear of the object, squeeze presses into it
    assert np.linalg.norm(pre[:3] - WRAP_QPOS[:3]) == pytest.approx(0.015)
    assert np.allclose(squeeze[:7], WRAP_QPOS[:7])


def test_gravity_protocol_reports_all_six_and_flags_penetration(scene):
    test = SuccessTest(scene, protocol=ProtocolConfig("gravity"))
    rec = test.check(WRAP_QPOS).record
    assert len(rec["directions"]) == 6  # no early stop
    assert rec["all_six"] and rec["any_of_six"] and rec["penetration_ok"] and rec["success"]
    deep = test.check(inside_qpos(0.03)).record  # simulated anyway, flagged
    assert deep["penetration_ok"] is False and not deep["success"]
    assert len(deep["directions"]) == 6


def test_per_grasp_time_limit_gives_a_timeout_verdict(scene):
    rec = SuccessTest(scene, protocol=ProtocolConfig("force", timeout_s=1e-4)).check(WRAP_QPOS)
    assert rec.reason == "timeout" and not rec.success


def test_stopping_a_dropped_direction_keeps_the_verdicts_in_fewer_steps(scene):
    full = SuccessTest(scene)
    quick = SuccessTest(scene, protocol=ProtocolConfig(stop_when_dropped=True))
    # an object nothing holds: its first direction ends once it is past 5 cm and free
    a, b = full.check(away_qpos(0.03)).record, quick.check(away_qpos(0.03)).record
    assert a["success"] == b["success"] is False and a["reason"] == b["reason"] == "dropped"
    assert b["n_steps"] < a["n_steps"]
    stop = b["directions"][0]
    assert (
        0 < stop["stopped_at_s"] < 2.0
        and 0.05 < stop["translation"] < a["directions"][0]["translation"]
    )
    # a grasp that holds is never stopped: the same record, step for step
    a, b = full.check(WRAP_QPOS).record, quick.check(WRAP_QPOS).record
    assert b["success"] and a["n_steps"] == b["n_steps"]
    assert [d["translation"] for d in a["directions"]] == [
        d["translation"] for d in b["directions"]
    ]
    assert not any("stopped_at_s" in d for d in b["directions"])
    # gravity: the same rule (a constant pull, the hand held still)
    g_full = SuccessTest(scene, protocol=ProtocolConfig("gravity"))
    g_quick = SuccessTest(scene, protocol=ProtocolConfig("gravity", stop_when_dropped=True))
    a, b = g_full.check(away_qpos(0.03)).record, g_quick.check(away_qpos(0.03)).record
    assert [d["held"] for d in a["directions"]] == [d["held"] for d in b["directions"]]
    assert a["success"] == b["success"] and b["n_steps"] < a["n_steps"]


def test_stopping_a_settled_direction_keeps_these_verdicts_in_fewer_steps(scene):
    full = SuccessTest(scene)
    quick = SuccessTest(scene, protocol=ProtocolConfig(stop_when_settled=True))
    # a firm wrap comes to rest within the thresholds: each direction ends early, held
    a, b = full.check(WRAP_QPOS).record, quick.check(WRAP_QPOS).record
    assert a["success"] and b["success"] and b["held_count"] == 6
    assert b["n_steps"] < a["n_steps"] / 2
    settled = [d["settled_at_s"] for d in b["directions"] if "settled_at_s" in d]
    assert len(settled) >= 3 and all(0.4 <= t < 2.0 for t in settled), b["directions"]
    # it stops only inside half the thresholds, so the motion it records is within them
    assert max(d["translation"] for d in b["directions"]) < 0.025
    # an object nothing holds never settles: the same failure as the full run
    a, b = full.check(away_qpos(0.03)).record, quick.check(away_qpos(0.03)).record
    assert a["reason"] == b["reason"] == "dropped"
    assert not any("settled_at_s" in d for d in b["directions"])
