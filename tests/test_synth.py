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
from data_prep.synth.engine import AttemptStats, Synthesizer, SynthObject, SynthOptions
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


def _cylinder_store(root: Path, radius: float = 0.03, object_id: str = "cyl-0") -> ObjectStore:
    mesh = trimesh.creation.cylinder(radius=radius, height=0.14, sections=24)
    pts, faces = trimesh.sample.sample_surface(mesh, 2000, seed=0)
    store = ObjectStore(root)
    store.write(
        ObjectRecord(
            object_id=object_id, category="cylinder", mesh=mesh, convex=[mesh],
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


def test_tucked_templates_fold_only_the_idle_curled_fingers():
    from dexter_lm.hand.names import JOINTS
    from dexter_lm.hand.templates import TUCK, tucked

    def joints(q, finger):
        return [float(q[JOINTS.index(f"{finger}{j}")]) for j in TUCK]

    s3 = get_template("Sphere 3 Finger")
    before = s3.open.copy()
    t = tucked(s3)
    np.testing.assert_array_equal(s3.open, before)  # the shared template is left as it was
    for q in (t.open, t.close):
        assert joints(q, "RF") == joints(q, "LF") == list(TUCK.values())
    for finger in ("FF", "MF", "TH"):  # the fingers that close keep their motion
        idx = [i for i, name in enumerate(JOINTS) if name.startswith(finger)]
        np.testing.assert_array_equal(t.open[idx], s3.open[idx])
        np.testing.assert_array_equal(t.close[idx], s3.close[idx])
    # a lateral pinch's index is idle but not curled away (the thumb presses on it): kept
    lateral = get_template("Lateral")
    tl = tucked(lateral)
    assert joints(tl.open, "FF") == joints(lateral.open, "FF")
    assert joints(tl.open, "MF") == list(TUCK.values())
    power = get_template("Power Sphere")  # every finger closes: nothing to tuck
    np.testing.assert_array_equal(tucked(power).open, power.open)


def test_tucked_fingers_let_the_palm_reach_the_object(cylinder):
    # curled at the knuckle, the idle ring and little fingers of a Sphere 3 Finger stand in
    # the object's way: most of its palm placements cannot be backed off clear of it
    _, obj = cylinder
    template = get_template("Sphere 3 Finger")
    curled = Synthesizer(obj).run(template, attempts=6, seed=3).stats
    tuck = Synthesizer(obj, options=SynthOptions(tuck_idle_fingers=True))
    folded = tuck.run(template, attempts=6, seed=3).stats
    placements = 6 * 4
    assert curled.collide >= placements // 2 > folded.collide, (curled, folded)


def test_pinch_facing_turns_the_palm():
    from dexter_lm.grasp.rotation import quat_to_matrix
    from dexter_lm.hand.placement import PALM_NORMAL, pinch_placement

    rng = np.random.default_rng(0)
    thumb, finger = np.array([0.0, -0.04, 0.06]), np.array([0.0, -0.04, 0.12])  # palm frame
    cos = {"centre": [], "side": []}
    for _ in range(40):
        axis, off = rng.normal(size=(2, 3))
        axis /= np.linalg.norm(axis)
        off -= (off @ axis) * axis
        mid_obj = 0.04 * off / np.linalg.norm(off)  # a pinched pair 4 cm beside the centroid
        p_th, p_f = mid_obj + 0.02 * axis, mid_obj - 0.02 * axis
        for facing in cos:
            t, quat = pinch_placement(p_th, p_f, thumb, finger, np.zeros(3), rng, facing=facing)
            rot = quat_to_matrix(quat[None])[0]
            mid = t + rot @ ((thumb + finger) / 2)
            np.testing.assert_allclose(mid, mid_obj, atol=1e-9)  # pads centred on the pair
            to_centre = -mid_obj / np.linalg.norm(mid_obj)
            cos[facing].append(float(rot @ PALM_NORMAL @ to_centre))
    assert np.mean(cos["centre"]) > 0.8  # the palm faces the ball
    assert np.mean(np.abs(cos["side"])) < 0.3  # side-on to it
    with pytest.raises(ValueError, match="facing"):
        pinch_placement(p_th, p_f, thumb, finger, np.zeros(3), rng, facing="up")
    with pytest.raises(ValueError, match="pinch_facing"):
        SynthOptions(pinch_facing="up")


def test_pinch_clearance_starts_the_hand_clear(cylinder, tmp_path):
    # a 2.4 cm handle: thin enough to pinch across
    store = _cylinder_store(tmp_path, radius=0.012, object_id="handle-0")
    obj = SynthObject.from_store_dir(store.path("handle-0"))
    synth = Synthesizer(obj, options=SynthOptions(pinch_com_radius=0.01, pad_alignment=True))
    template = get_template("Tripod")
    rng = np.random.default_rng(0)
    cleared = farther = 0
    for _ in range(12):
        q, away = synth._place(template, rng, AttemptStats())
        if q is None:
            continue
        loose = synth._clear(q, away)
        clear = synth._clear(q, away, clearance=0.003)
        if clear is None:
            continue
        cleared += 1
        assert synth.prox.query(clear[None]).distance[0].min() >= 0.003
        assert loose is not None  # touching counts as clear without the margin, so no farther
        backed = np.linalg.norm(clear[:3] - q[:3]) - np.linalg.norm(loose[:3] - q[:3])
        assert backed >= -1e-12
        farther += backed > 1e-6
    assert cleared >= 6 and farther >= 1, (cleared, farther)
    with pytest.raises(ValueError, match="pinch_clearance"):
        SynthOptions(pinch_clearance=0.0)
    # a lateral pinch keeps the palm rule; other pinches get the margin, palm approaches none
    fast = Synthesizer(cylinder[1], options=SynthOptions(pinch_clearance=0.003))
    assert fast._clearance(get_template("Lateral")) is None
    assert fast._clearance(get_template("Tip Pinch")) == 0.003
    assert fast._clearance(get_template("Power Sphere")) is None


def test_runs_recorded_before_an_option_existed_resume(tmp_path):
    record_options(tmp_path, SynthOptions(pad_alignment=True))
    path = tmp_path / "synth_options.json"
    old = json.loads(path.read_text())
    for key in ("tuck_idle_fingers", "pinch_facing", "pinch_clearance"):
        del old[key]  # as a run made before these options wrote it
    path.write_text(json.dumps(old))
    record_options(tmp_path, SynthOptions(pad_alignment=True))  # the same engine: resumes
    with pytest.raises(ValueError, match="other options .*tuck_idle_fingers"):
        record_options(tmp_path, SynthOptions(pad_alignment=True, tuck_idle_fingers=True))


def test_fast_is_every_faster_synthesis_option():
    import argparse

    from data_prep.cli_synth import add_arguments, synth_options
    from data_prep.recipe import SynthStep, synth_flags

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    base = ["--objects", "objs", "--out", "out"]
    fast = synth_options(parser.parse_args([*base, "--fast"]))
    assert fast.screen is not None and fast.fallback and fast.pad_alignment
    assert fast.tuck_idle_fingers and fast.pinch_facing == "side"
    assert (fast.pinch_com_radius, fast.pinch_clearance) == (0.01, 0.003)
    plain = synth_options(parser.parse_args(base))
    assert plain == SynthOptions()  # no option: the original engine
    own = synth_options(parser.parse_args([*base, "--fast", "--pinch-facing", "centre",
                                           "--pinch-clearance", "0.005"]))  # fmt: skip
    assert (own.pinch_facing, own.pinch_clearance, own.tuck_idle_fingers) == ("centre", 0.005, True)
    with pytest.raises(ValueError, match="--pinch-clearance: must be > 0"):
        synth_options(parser.parse_args([*base, "--pinch-clearance", "0"]))
    step = SynthStep(tuck=True, pinch_facing="side", pinch_clearance=0.004)
    assert synth_flags(step) == ["--tuck", "--pinch-facing", "side", "--pinch-clearance", "0.004"]
    assert synth_flags(SynthStep()) == []


def test_compare_tabulates_runs_and_writes_the_docs_block(cylinder, tmp_path, capsys):
    # two real runs on the same units, the idle fingers curled and tucked
    from data_prep.cli_compare import markers
    from dexter_lm.cli import main

    store, _ = cylinder
    runs = {}
    for name, options in (
        ("curled", SynthOptions()),
        ("tucked", SynthOptions(tuck_idle_fingers=True)),
    ):
        units = plan_units([store.path("cyl-0")], ["Sphere 3 Finger", "Large Diameter"],
                           chunks=1, attempts=3, seed=3, options=options)  # fmt: skip
        record_options(tmp_path / name, options)
        runs[name] = run_synthesis(units, tmp_path / name, workers=1, progress=False)
    DOCS_BEGIN, DOCS_END = markers("my runs")
    page = tmp_path / "page.md"
    page.write_text(f"intro\n{DOCS_BEGIN}\nold\n{DOCS_END}\noutro\n")
    argv = ["prep", "compare", str(tmp_path / "curled"), str(tmp_path / "tucked"),
            "--names", "before,after", "--docs", str(page), "--block", "my runs"]  # fmt: skip
    assert main(argv) == 0
    out = capsys.readouterr().out
    rows = {line.split(" | ")[0].lstrip("| "): line for line in out.splitlines() if "|" in line}
    assert rows["grasp type"].startswith("| grasp type | before | after |")
    for t in ("Sphere 3 Finger", "Large Diameter"):
        cells = [f"{100 * runs[n]['per_type'][t]['yield']:.1f} %" for n in ("curled", "tucked")]
        assert rows[t] == f"| {t} | {cells[0]} | {cells[1]} |"
    # the wrap closes every finger: the same grasps either way; only the option differs
    a, b = (runs[n]["per_type"]["Large Diameter"] for n in ("curled", "tucked"))
    assert (a["attempts"], a["success"], a["collide"]) == (
        b["attempts"],
        b["success"],
        b["collide"],
    )
    assert rows["option `tuck_idle_fingers`"] == "| option `tuck_idle_fingers` | off | true |"
    assert not any(k.startswith("option `screen") for k in rows)  # the same in both: not shown
    text = page.read_text()
    assert (
        text.startswith("intro\n") and text.endswith(f"{DOCS_END}\noutro\n") and "old" not in text
    )
    command = (
        f"dexter prep compare {tmp_path / 'curled'} {tmp_path / 'tucked'} --names before,after"
    )
    assert f"{command} --block 'my runs'" in text
    assert rows["Sphere 3 Finger"] in text
    # clear errors: a folder that is not a finished run, names that do not match
    code = main(["prep", "compare", str(tmp_path / "curled"), str(tmp_path)])
    assert code == 2 and "no synth_report.json" in capsys.readouterr().err
    assert main(["prep", "compare", str(tmp_path / "curled"), "--names", "a,b"]) == 2
    assert "--names: 2 names for 1 runs" in capsys.readouterr().err
