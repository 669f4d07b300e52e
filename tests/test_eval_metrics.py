"""Metrics on cases with known answers."""

from __future__ import annotations

import numpy as np
import pytest
from eval_fixtures import WRAP_QPOS, away_qpos, cylinder_pieces, inside_qpos

from eval.metrics import GraspContext, grasp_metrics, resolve
from eval.metrics.grasp_level import q1_metric
from eval.metrics.set_level import (
    SetHelper,
    chamfer,
    contact_map,
    coverage,
    diversity,
    frechet_distance,
    pfid,
)  # fmt: skip
from eval.scene import GraspScene, SimOptions


@pytest.fixture(scope="module")
def scene() -> GraspScene:
    return GraspScene(cylinder_pieces(), SimOptions(visual_meshes=False))


def _metrics(scene, q):
    res = scene.proximity.query(q[None])
    return grasp_metrics(GraspContext(scene, q, res, None, {}), None)


def test_q1_positive_for_an_enclosing_grasp_zero_for_one_side():
    # six contacts pushing inwards on a unit-ish box: force closure
    pts = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]]) * 0.03
    normals = -pts / 0.03
    assert q1_metric(pts, normals) == pytest.approx(0.0146969, rel=1e-4)
    one_side = q1_metric(pts[:1].repeat(3, 0) + [[0, 0, 0], [0, 0.01, 0], [0, 0, 0.01]],
                         normals[:1].repeat(3, 0))  # fmt: skip
    assert one_side == 0.0
    # DexGraspBench's convention: the same verdicts, and no dependence on the object's size
    from eval.metrics.grasp_level import q1_bench_metric

    small, big = q1_bench_metric(pts, normals), q1_bench_metric(pts * 10, normals)
    assert small == pytest.approx(0.244941, rel=1e-4) and small == pytest.approx(big, rel=1e-4)
    assert q1_bench_metric(pts[:1].repeat(2, 0) + [[0, 0, 0], [0, 0.01, 0]],
                           normals[:1].repeat(2, 0)) == 0.0  # fmt: skip


def test_grasp_metrics_separate_good_far_and_deep(scene):
    good, far, deep = (_metrics(scene, q) for q in (WRAP_QPOS, away_qpos(), inside_qpos()))
    # at DexGraspBench's halved friction (0.3) this DexGraspNet wrap is not force closure
    assert good["q1_bench"] == 0.0 and far["q1_bench"] == 0.0
    assert good["contact_count"] >= 10 and far["contact_count"] == 0
    assert good["contact_distance_mm"] < 1.0 < far["contact_distance_mm"]
    # pinned on one machine; another CPU type gives 0.0080214 (the contact points round
    # differently), so the pin allows a per cent
    assert good["q1"] == pytest.approx(0.0080456, rel=1e-2) and far["q1"] == 0
    assert good["valid_q1"] == good["q1"]  # the wrap is shallow enough for its Q1 to count
    assert deep["max_penetration_mm"] > 10 and deep["valid_q1"] == 0.0
    assert deep["penetration_volume_cm3"] > 1.0 > good["penetration_volume_cm3"]
    assert far["penetration_volume_cm3"] == 0.0


def test_set_metrics_identity_and_shift():
    helper = SetHelper(cylinder_pieces())
    rng = np.random.default_rng(0)
    gen = np.repeat(WRAP_QPOS[None], 6, 0)
    gen[:, 7:] += rng.normal(0, 0.05, (6, 22))
    ids = [f"g{i}" for i in range(6)]
    assert chamfer(gen, gen, ids, ids, helper)["chamfer_cm"] == pytest.approx(0, abs=1e-6)
    assert coverage(gen, gen, ids, ids, helper)["coverage"] == 1.0
    assert contact_map(gen, gen, ids, ids, helper)["contact_map_distance"] == pytest.approx(0)
    moved = gen.copy()
    moved[:, :3] += [0.05, 0, 0]
    helper2 = SetHelper(cylinder_pieces())
    far = chamfer(moved, gen, ids, ids, helper2)["chamfer_cm"]
    assert 1.0 < far <= 5.0  # a rigid 5 cm shift: nearest neighbours are at most 5 cm away
    assert coverage(moved, gen, ids, ids, helper2)["coverage"] == 0.0
    assert pfid(moved, gen, ids, ids, helper2)["pfid"] > pfid(gen, gen, ids, ids, helper2)["pfid"]
    div = diversity(gen, None, ids, None, helper)
    assert div["std_translation_m"] == pytest.approx(0) and div["std_joints_rad"] > 0.02


def test_frechet_distance_is_zero_for_equal_sets_and_grows_with_shift():
    a = np.random.default_rng(1).normal(size=(200, 4))
    assert frechet_distance(a, a) == pytest.approx(0, abs=1e-6)
    assert frechet_distance(a, a + 1.0) == pytest.approx(4.0, rel=1e-6)


def test_metric_switches():
    assert "q1" not in resolve(None, ["q1"])
    assert resolve(["q1", "contact"], None) == ("q1", "contact")
    with pytest.raises(ValueError, match="unknown metric"):
        resolve(None, ["nope"])


def test_set_metrics_pair_references_by_object_and_scale():
    from eval.judge import EvalItem
    from eval.report import build_info, set_metrics_per_object

    def items(prefix, scale, qs):
        return [EvalItem(f"{prefix}{i}", "cyl", "unused.obj", scale, q) for i, q in enumerate(qs)]

    good = np.repeat(WRAP_QPOS[None], 4, 0)
    far = good.copy()
    far[:, :3] += [0.05, 0, 0]
    # references exist at scale 1 only; at scale 1 the generated grasps equal them
    gen = items("a", 1.0, good) + items("b", 0.8, far)
    ref = items("r", 1.0, good)
    out = set_metrics_per_object(gen, ref, ("chamfer", "diversity"))
    assert set(out) == {"cyl@1", "cyl@0.8"}
    assert out["cyl@1"]["chamfer_cm"] == pytest.approx(0, abs=1e-6)
    assert "chamfer_cm" not in out["cyl@0.8"]  # no references at that scale: not compared
    assert "std_translation_m" in out["cyl@0.8"]
    # one scale: keyed by the object id, as before
    single = set_metrics_per_object(items("a", 1.0, good), ref, ("chamfer",))
    assert set(single) == {"cyl"}
    records = [{"object_id": "cyl", "grasp_type": "Wrap", "success": True}]
    info = build_info(records, {}, out)
    assert set(info["per_object"]["cyl"]["set_metrics"]) == {"1", "0.8"}
