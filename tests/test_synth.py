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

from data_prep.objects.store import ObjectRecord, ObjectStore
from data_prep.synth.engine import Synthesizer, SynthObject
from data_prep.synth.runner import plan_units, run_synthesis
from dexter_lm.grasp.table import read_grasp_table
from dexter_lm.hand.templates import TEMPLATES, get_template
from eval.judge import EvalItem, judge_grasp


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


def test_kept_grasps_pass_the_success_test_again(cylinder):
    _, obj = cylinder
    synth = Synthesizer(obj)
    result = synth.run(get_template("Large Diameter"), attempts=8, seed=1)
    assert result.stats.success == 1, result.stats  # at this seed: one of eight attempts holds
    assert len(result.qpos) == 1
    assert result.stats.attempts == 8
    for q, pre, sq in zip(result.qpos, result.pregrasp, result.squeeze):
        verdict = judge_grasp(synth.scene, EvalItem("g", "cyl-0", "", 1.0, q, pre, sq), metrics=())
        assert verdict["success"], verdict["reason"]
        res = synth.prox.query(q[None])
        assert res.max_penetration[0] <= 0.002
        assert (res.distance[0] <= 0.002).sum() >= 3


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
