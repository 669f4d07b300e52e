"""Reliability of verdicts: they do not depend on where the object's mesh origin lies, and a
grasp far past its joint limits is refused instead of being judged as the clamped pose."""

from __future__ import annotations

import json

import mujoco
import numpy as np
import pytest
from eval_fixtures import WRAP_QPOS, away_qpos, cylinder_pieces

from dexter_lm.geometry.convex_obj import load_convex_pieces, save_convex_pieces
from eval.judge import EvalItem, judge_grasp
from eval.protocols import ProtocolConfig
from eval.runner import evaluate_items, load_results, results_path
from eval.scene import GraspScene, SimOptions

OFFSETS = (0.0, 1.0, 10.0)  # metres, along (1, 1, 1)
DIRECTION = np.ones(3) / np.sqrt(3)
# real DexGraspNet grasps: two that hold (mug, banana) and one the mug drops
DGN_IDS = (
    "core-mug-8570d9a8d24cb0acbebd3c0c0c70fb03/00011",
    "core-mug-8570d9a8d24cb0acbebd3c0c0c70fb03/00028",
    "ddg-gd_banana_poisson_002/00352",
)


def _moved(pieces, qpos: np.ndarray, offset: float):
    shift = offset * DIRECTION
    q = np.array(qpos, dtype=np.float64)
    q[:3] += shift
    return [(v + shift, f) for v, f in pieces], q


def _verdict(rec: dict) -> tuple:
    return rec["success"], rec["reason"], rec.get("held_count")


def _judge_moved(pieces, poses: dict[str, np.ndarray]) -> dict[float, dict[str, dict]]:
    out: dict[float, dict[str, dict]] = {}
    for offset in OFFSETS:
        moved = _moved(pieces, WRAP_QPOS, offset)[0]
        scene = GraspScene(moved, SimOptions(visual_meshes=False))
        out[offset] = {}
        for name, q in poses.items():
            item = EvalItem(name, "obj", "", 1.0, _moved(pieces, q, offset)[1])
            out[offset][name] = judge_grasp(scene, item, ProtocolConfig("force"), metrics=())
    return out


def _assert_invariant(by_offset: dict[float, dict[str, dict]]) -> None:
    base = by_offset[0.0]
    for offset, recs in by_offset.items():
        assert {k: _verdict(r) for k, r in recs.items()} == {
            k: _verdict(r) for k, r in base.items()
        }, f"verdicts changed with the mesh moved by {offset} m"
        for name, rec in recs.items():
            if rec["success"]:  # a held object's motion reads the same wherever the mesh is
                a = [d["translation"] for d in rec["directions"]]
                b = [d["translation"] for d in base[name]["directions"]]
                np.testing.assert_allclose(a, b, atol=2e-4, err_msg=f"{name} at {offset} m")


def test_cylinder_verdicts_do_not_depend_on_the_mesh_origin():
    by_offset = _judge_moved(cylinder_pieces(), {"wrap": WRAP_QPOS, "away": away_qpos()})
    assert _verdict(by_offset[0.0]["wrap"]) == (True, None, 6)
    assert by_offset[0.0]["away"]["reason"] == "dropped"
    _assert_invariant(by_offset)


def test_dexgraspnet_verdicts_do_not_depend_on_the_mesh_origin(dexgraspnet_table):
    t = dexgraspnet_table
    rows = [t.grasp_id.index(g) for g in DGN_IDS]
    results: dict[float, dict[str, dict]] = {o: {} for o in OFFSETS}
    for r in rows:
        pieces = load_convex_pieces(t.object_path[r], float(t.object_scale[r]))
        one = _judge_moved(pieces, {t.grasp_id[r]: t.grasps.qpos[r]})
        for offset in OFFSETS:
            results[offset].update(one[offset])
    held = {k: r["success"] for k, r in results[0.0].items()}
    assert held == dict(zip(DGN_IDS, (True, False, True)))
    _assert_invariant(results)


def test_a_rotation_about_a_far_origin_is_not_a_translation():
    """The object turned in place by 3 degrees about its centre of mass: read at a mesh origin
    a metre away this was a 5 cm move (a failed verdict); at the centre of mass it is none."""
    pieces, _ = _moved(cylinder_pieces(), WRAP_QPOS, 1.0)
    scene = GraspScene(pieces, SimOptions(visual_meshes=False))
    scene.reset(WRAP_QPOS)
    d, body = scene.data, scene.object_body
    angle = np.radians(3.0)
    axis = np.array([1.0, -1.0, 0.0]) / np.sqrt(2)  # square to the arm from the mesh origin
    quat = np.array([np.cos(angle / 2), *(np.sin(angle / 2) * axis)])
    # turn the body about its centre of mass: the body frame moves so that xipos stays put
    com = d.xipos[body].copy()
    offset = scene.object_com0 - scene.object_origin  # the COM in the body frame
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, quat)
    d.qpos[scene.object_qadr : scene.object_qadr + 3] = com - rot.reshape(3, 3) @ offset
    d.qpos[scene.object_qadr + 3 : scene.object_qadr + 7] = quat
    mujoco.mj_forward(scene.model, d)
    translation, rotation = scene.object_motion()
    assert translation < 1e-9 and rotation == pytest.approx(3.0)
    # the mesh origin (the world origin at rest) turned about the centre of mass
    origin_moved = np.linalg.norm(com + rot.reshape(3, 3) @ -com)
    assert origin_moved > ProtocolConfig().max_translation  # what it reported before: "moved"


def test_placement_does_not_change_verdicts_through_files(tmp_path):
    """The same through OBJ files and the runner, as ``dexter eval`` reads them."""
    records = {}
    for offset in OFFSETS:
        pieces, wrap = _moved(cylinder_pieces(), WRAP_QPOS, offset)
        path = tmp_path / f"cylinder_{offset:g}.obj"
        save_convex_pieces(path, pieces)
        away = _moved(cylinder_pieces(), away_qpos(), offset)[1]
        items = [EvalItem(n, "cyl", str(path), 1.0, q) for n, q in (("wrap", wrap), ("away", away))]
        records[offset] = [_verdict(r) for r in evaluate_items(items, metrics=(), progress=False)]
    assert records[0.0] == [(True, None, 6), (False, "dropped", 0)]
    assert records[1.0] == records[0.0] and records[10.0] == records[0.0]


def test_q1_in_the_report_does_not_depend_on_the_mesh_origin():
    """Q1 takes torques about the object's centre of mass: about the mesh origin, the same
    grasp's score fell as the mesh moved away from it."""
    values = []
    for offset in OFFSETS:
        pieces, wrap = _moved(cylinder_pieces(), WRAP_QPOS, offset)
        scene = GraspScene(pieces, SimOptions(visual_meshes=False))
        rec = judge_grasp(scene, EvalItem("wrap", "cyl", "", 1.0, wrap), metrics=("q1",))
        values.append(rec["metrics"]["q1"])
    assert values[0] > 0.001  # a force-closure grasp
    np.testing.assert_allclose(values, values[0], rtol=1e-3)


def test_joints_far_past_their_limits_are_refused_and_near_ones_reported():
    scene = GraspScene(cylinder_pieces(), SimOptions(visual_meshes=False))
    cfg = ProtocolConfig("force")
    far = WRAP_QPOS.copy()
    far[7 + 1] = 3.0  # FFJ2 (upper limit pi/2) bent past any real hand
    rec = judge_grasp(scene, EvalItem("far", "cyl", "", 1.0, far), cfg, metrics=())
    assert rec["reason"] == "joint_limits" and not rec["success"]
    assert "FFJ2 is 1.429 rad past its limit" in rec["message"]
    assert rec["joint_limit_excess"] == pytest.approx(3.0 - np.pi / 2, abs=1e-3)
    # a stage counts too: a pregrasp with the thumb far out
    pre = WRAP_QPOS.copy()
    pre[7 + 21] = -3.0  # THJ0 (lower limit -pi/2)
    rec = judge_grasp(scene, EvalItem("pre", "cyl", "", 1.0, WRAP_QPOS, pre, WRAP_QPOS), cfg,
                      metrics=())  # fmt: skip
    assert rec["reason"] == "joint_limits" and "THJ0" in rec["message"]
    # a little past a limit (another hand model's limits) is judged, and the excess recorded
    near = WRAP_QPOS.copy()
    near[7 + 0] = -0.349 - 0.1  # FFJ3 (lower limit -0.349)
    rec = judge_grasp(scene, EvalItem("near", "cyl", "", 1.0, near), cfg, metrics=())
    assert rec["reason"] != "joint_limits"
    assert rec["joint_limit_excess"] == pytest.approx(0.1, abs=1e-3)
    ok = judge_grasp(scene, EvalItem("ok", "cyl", "", 1.0, WRAP_QPOS), cfg, metrics=())
    assert "joint_limit_excess" not in ok and ok["success"]


def test_a_damaged_resume_log_is_judged_again(tmp_path):
    """Lines of results_<protocol>.jsonl that are not verdicts (cut short, rotted into other
    JSON) are skipped: those grasps are judged again, nothing breaks the resume."""
    path = results_path(tmp_path, "force")
    good = {"grasp_id": "a", "success": True, "input_key": "k"}
    path.write_text(
        "\n".join(
            [
                json.dumps(good),
                "[1, 2]",
                '{"grasp_id": 7}',
                '"text"',
                '{"success": false}',
                '{"grasp_id": "b", "succ',
            ]
        )
        + "\n"
    )
    assert load_results(tmp_path, "force") == {"a": good}
