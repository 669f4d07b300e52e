"""Grasp synthesis: kept grasps really hold, units are deterministic, a killed run resumes."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh

from data_prep.cli_synth import record_options
from data_prep.objects.store import ObjectRecord, ObjectStore
from data_prep.synth.engine import Synthesizer, SynthObject, SynthOptions
from data_prep.synth.runner import plan_units, run_synthesis
from data_prep.synth.screen import ScreenRule, candidate_features, force_closure
from dexter_lm.grasp.table import read_grasp_table
from dexter_lm.hand.templates import TEMPLATES, get_template
from eval.judge import EvalItem, judge_grasp

# what the engine gives at the tests' seeds (see the tests)
# (attempts, collide, no_pair, contacts, duplicate, sim_fail) of the wrap: the same with the
# engine before SynthOptions existed
EXPECTED_WRAP_COUNTS = (8, 0, 0, 1, 0, 6)
EXPECTED_WRAP_LINKS = (7, 7)  # links touching at the kept wrap's grasp and squeeze poses
# (pass_kept, pass_rejected, fail_kept, fail_rejected) of the audited Power Sphere run
EXPECTED_AUDIT_COUNTS = (2, 0, 2, 1)
EXPECTED_PINCH_STARTS = 275


def _cylinder_store(root: Path) -> ObjectStore:
    mesh = trimesh.creation.cylinder(radius=0.03, height=0.14, sections=24)
    pts, faces = trimesh.sample.sample_surface(mesh, 2000, seed=0)
    store = ObjectStore(root)
    store.write(
        ObjectRecord(
            object_id="cyl-0", category="cylinder", mesh=mesh, convex=[mesh],
            points=np.asarray(pts, np.float32), normals=mesh.face_normals[faces].astype(np.float32),
            parts=np.zeros(len(pts), np.int16), part_names=["body"],
        )
    )  # fmt: skip
    return store


@pytest.fixture(scope="module")
def cylinder(tmp_path_factory):
    store = _cylinder_store(tmp_path_factory.mktemp("objs"))
    return store, SynthObject.from_store_dir(store.path("cyl-0"))


def test_templates_are_named_by_feix_and_within_limits():
    from dexter_lm.hand.model import ShadowHand

    hand = ShadowHand()
    assert list(TEMPLATES) == [
        "Large Diameter", "Small Diameter", "Medium Wrap", "Adducted Thumb", "Prismatic 4 Finger",
        "Prismatic 3 Finger", "Prismatic 2 Finger", "Palmar Pinch", "Power Sphere", "Power Disk",
        "Precision Sphere", "Tripod", "Tip Pinch", "Parallel Extension", "Quadpod", "Lateral",
        "Fixed Hook", "Sphere 4 Finger", "Sphere 3 Finger",
    ]  # fmt: skip
    assert len({t.feix_id for t in TEMPLATES.values()}) == len(TEMPLATES)
    for t in TEMPLATES.values():
        for q in (t.open, t.close):
            assert np.all(q >= hand.joint_lower - 1e-9) and np.all(q <= hand.joint_upper + 1e-9)
    with pytest.raises(ValueError, match="unknown grasp type 'Spiderman'"):
        get_template("Spiderman")


@pytest.fixture(scope="module")
def wrap(cylinder):
    _, obj = cylinder
    synth = Synthesizer(obj)
    return synth, synth.run(get_template("Large Diameter"), attempts=8, seed=1)


def test_kept_grasps_pass_the_success_test_again(wrap):
    synth, result = wrap
    assert result.stats.success == 1, result.stats  # at this seed: one of eight attempts holds
    assert len(result.qpos) == 1
    assert result.stats.attempts == 8
    for q, pre, sq in zip(result.qpos, result.pregrasp, result.squeeze):
        verdict = judge_grasp(synth.scene, EvalItem("g", "cyl-0", "", 1.0, q, pre, sq), metrics=())
        assert verdict["success"], verdict["reason"]
        res = synth.prox.query(q[None])
        assert res.max_penetration[0] <= 0.002
        assert (res.distance[0] <= 0.002).sum() >= 3


def test_default_options_are_the_original_engine(wrap):
    # the counts of the engine before SynthOptions existed, at this seed: the default
    # recipe's grasps depend on the defaults staying the original engine
    _, result = wrap
    st = result.stats
    counts = (st.attempts, st.collide, st.no_pair, st.contacts, st.duplicate, st.sim_fail)
    assert counts == EXPECTED_WRAP_COUNTS
    assert st.screened == 0 and result.audit == []


def test_screen_accepts_the_kept_wrap_and_rejects_a_hand_in_the_air(wrap):
    synth, result = wrap
    q, squeeze = result.qpos[0], result.squeeze[0]
    feats = candidate_features(synth.prox, q, squeeze)
    assert (feats["grasp_links"], feats["squeeze_links"]) == EXPECTED_WRAP_LINKS
    assert feats["grasp_opposed"] and feats["grasp_closure"] and feats["squeeze_closure"]
    assert ScreenRule().accepts(feats)
    away = q.copy()
    away[0] += 0.3  # the same hand 30 cm to the side, in the air
    feats = candidate_features(synth.prox, away, away)
    assert feats["grasp_links"] == feats["squeeze_links"] == 0
    assert not (feats["grasp_closure"] or feats["squeeze_closure"])
    assert not ScreenRule().accepts(feats)
    # one missing condition is enough to reject
    held = candidate_features(synth.prox, q, squeeze)
    for key in ("grasp_closure", "squeeze_closure"):
        held[key] = False
    assert not ScreenRule().accepts(held) and ScreenRule(closure=False).accepts(held)


def test_force_closure_agrees_with_q1(wrap):
    # the screen's linear program against Q1's hull on subsets of the kept wrap's contacts
    synth, result = wrap
    from dexter_lm.grasp.quality import q1_metric

    res = synth.prox.query(result.qpos[0][None])
    near = np.flatnonzero(res.distance[0] <= 0.01)
    levers, normals = res.object_point[0] - synth.prox.centre, res.normal[0]
    rng = np.random.default_rng(0)
    closed = []
    for _ in range(80):
        sub = rng.choice(near, size=int(rng.integers(2, 6)), replace=False)
        fc = force_closure(levers[sub], normals[sub])
        assert fc == (q1_metric(levers[sub], normals[sub]) > 1e-9), sub  # Q1 > 0 beyond noise
        closed.append(fc)
    assert sum(closed) == 33  # of 80: both outcomes at this seed
    # two opposed point contacts cannot resist a turn about their axis; one-sided ones nothing
    pair = np.array([[0.03, 0, 0], [-0.03, 0, 0]])
    assert not force_closure(pair, -pair)
    assert not force_closure(pair[:1].repeat(3, 0) + [[0, 0, 0], [0, 0.01, 0], [0, 0, 0.01]],
                             np.tile([-1.0, 0, 0], (3, 1)))  # fmt: skip


def test_audit_keeps_what_the_screen_keeps(cylinder):
    _, obj = cylinder
    fast = SynthOptions(screen=ScreenRule(), fallback=True, pinch_com_radius=0.01)
    plain = Synthesizer(obj, options=fast).run(get_template("Power Sphere"), attempts=4, seed=7)
    audit = SynthOptions(screen=ScreenRule(), fallback=True, pinch_com_radius=0.01, audit=True)
    audited = Synthesizer(obj, options=audit).run(get_template("Power Sphere"), attempts=4, seed=7)
    np.testing.assert_array_equal(np.asarray(plain.qpos), np.asarray(audited.qpos))
    a = audited.stats
    assert (a.success, a.sim_fail, a.screened) == (plain.stats.success, plain.stats.sim_fail,
                                                   plain.stats.screened)  # fmt: skip
    assert a.audit_pass_kept == a.success and a.audit_fail_kept == a.sim_fail
    audited_counts = (a.audit_pass_kept, a.audit_pass_rejected, a.audit_fail_kept,
                      a.audit_fail_rejected)  # fmt: skip
    assert sum(audited_counts) == len(audited.audit)
    assert audited_counts == EXPECTED_AUDIT_COUNTS
    assert [r["kept"] for r in audited.audit].count(True) == a.success


def test_pinch_starts_face_the_centre_of_mass(cylinder):
    _, obj = cylinder
    synth = Synthesizer(obj, options=SynthOptions(pinch_com_radius=0.01))
    starts = synth._pinch_starts
    rel = synth.prox.centre - obj.points[starts]
    n = obj.normals[starts] / np.linalg.norm(obj.normals[starts], axis=1, keepdims=True)
    off = rel - np.sum(rel * n, axis=1, keepdims=True) * n
    assert np.linalg.norm(off, axis=1).max() <= 0.01
    assert len(starts) == EXPECTED_PINCH_STARTS  # the side wall's band about mid-height
    with pytest.raises(ValueError, match="pinch_com_radius"):
        SynthOptions(pinch_com_radius=0.0)
    with pytest.raises(ValueError, match="audit: needs a screen"):
        SynthOptions(audit=True)


def test_pads_at_width_follow_the_closing_motion(wrap):
    synth, _ = wrap
    for name in ("Tip Pinch", "Palmar Pinch", "Tripod"):
        t = get_template(name)
        thumb, finger = synth.geometry.tips(t)  # the open pre-shape's pads
        opened = float(np.linalg.norm(finger - thumb))
        for width in (0.005, 0.02, 0.04):  # within the closing motion: the pads that far apart
            got = np.linalg.norm(np.subtract(*synth.geometry.pads_at_width(t, width)))
            assert abs(got - width) < 0.0025, (name, width, got)
        # wider than the open hand: the open pads
        wide = synth.geometry.pads_at_width(t, 0.2)
        assert np.linalg.norm(wide[1] - wide[0]) == pytest.approx(opened)


def test_resume_with_other_options_is_refused(tmp_path):
    record_options(tmp_path, SynthOptions())
    record_options(tmp_path, SynthOptions())  # the same options: resumes
    with pytest.raises(ValueError, match="other options .*screen"):
        record_options(tmp_path, SynthOptions(screen=ScreenRule()))


def test_same_seed_same_grasps(cylinder):
    _, obj = cylinder
    a = Synthesizer(obj).run(get_template("Power Sphere"), attempts=4, seed=7)
    b = Synthesizer(obj).run(get_template("Power Sphere"), attempts=4, seed=7)
    assert a.stats.success == b.stats.success
    np.testing.assert_array_equal(np.asarray(a.qpos), np.asarray(b.qpos))


def _synth_cmd(objects: Path, out: Path) -> list[str]:
    return [sys.executable, "-m", "dexter_lm.cli", "prep", "synth", "--objects", str(objects),
            "--out", str(out), "--types", "Large Diameter,Small Diameter", "--attempts", "3",
            "--chunks", "2", "--workers", "1"]  # fmt: skip


def test_killed_run_resumes_without_duplicates(cylinder, tmp_path):
    store, _ = cylinder
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    straight = tmp_path / "straight"
    subprocess.run(_synth_cmd(store.root, straight), check=True, env=env, capture_output=True)
    resumed = tmp_path / "resumed"
    proc = subprocess.Popen(_synth_cmd(store.root, resumed), env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    deadline = time.time() + 120
    while time.time() < deadline and not list((resumed / "shards").rglob("*.json")):
        time.sleep(0.2)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done_before = len(list((resumed / "shards").rglob("*.json")))
    assert 1 <= done_before < 4, "kill should land mid-run"
    subprocess.run(_synth_cmd(store.root, resumed), check=True, env=env, capture_output=True)
    a = read_grasp_table(straight / "grasps.parquet")
    b = read_grasp_table(resumed / "grasps.parquet")
    assert sorted(a.grasp_id) == sorted(b.grasp_id)
    assert len(set(b.grasp_id)) == len(b.grasp_id)
    order_a, order_b = np.argsort(a.grasp_id), np.argsort(b.grasp_id)
    np.testing.assert_array_equal(a.grasps.qpos[order_a], b.grasps.qpos[order_b])
    report = json.loads((resumed / "synth_report.json").read_text())
    assert report["attempts"] == 2 * 2 * 3 and not list(resumed.rglob(".*tmp*"))


def test_runner_skips_finished_units(cylinder, tmp_path):
    store, _ = cylinder
    units = plan_units([store.path("cyl-0")], ["Power Sphere"], chunks=1, attempts=2, seed=0)
    first = run_synthesis(units, tmp_path, workers=1, progress=False)
    again = run_synthesis(units, tmp_path, workers=1, progress=False)
    assert first["units_ran_now"] == 1 and again["units_ran_now"] == 0
    assert again["validated"] == first["validated"]
    # the report's speed and family figures (the store's object is "cyl-0": family "cyl")
    assert again["per_family"]["cyl"]["attempts"] == 2
    steps = again["step_cpu_s"]
    assert set(steps) == {"place", "close", "screen", "simulate_pass", "simulate_fail", "other"}
    assert steps["screen"] == 0.0 and sum(steps.values()) == pytest.approx(again["process_cpu_s"])
    # the screen's false rejects on the grasps that held (python -m data_prep.synth.screen_check)
    from data_prep.synth.screen_check import false_rejects

    checked = false_rejects(tmp_path / "grasps.parquet")
    assert checked["all"]["grasps"] == again["validated"] > 0
    assert checked["all"]["rejected"] == 0  # the held Power Spheres all pass the screen
