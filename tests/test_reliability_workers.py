"""Reliability: a dead, hung or interrupted worker never hangs a run and loses nothing.

The pool itself (:mod:`dexter_lm.parallel`) with workers that kill themselves, hang or raise;
then the real thing: ``kill -9`` of a worker of ``dexter eval --workers 2`` and of ``dexter prep
synth --workers 2`` mid-run, and Ctrl-C of a run.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import psutil
import pytest
import trimesh
from eval_fixtures import WRAP_QPOS, away_qpos, cylinder_pieces

from data_prep.objects.store import ObjectRecord, ObjectStore
from dexter_lm.cli.errors import user_message
from dexter_lm.geometry.convex_obj import save_convex_pieces
from dexter_lm.grasp.grasp import Grasp
from dexter_lm.grasp.table import GraspTable, read_grasp_table, write_grasp_table
from dexter_lm.parallel import (
    TaskError,
    TaskFailed,
    WorkerLost,
    describe_exit,
    raise_lost,
    run_tasks,
)

REPO = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONUNBUFFERED": "1", "MUJOCO_GL": "egl"}


# -- the pool ------------------------------------------------------------------------------------


def _task(arg: tuple[str, str]) -> str:
    """``("ok", x)`` → x; ``("die", _)`` → SIGKILL itself; ``("die_once", marker)`` → die the
    first time (the marker file remembers); ``("hang", _)``; ``("raise", msg)``."""
    kind, value = arg
    if kind == "die" or (kind == "die_once" and not Path(value).exists()):
        if kind == "die_once":
            Path(value).write_text("died")
        os.kill(os.getpid(), signal.SIGKILL)
    if kind == "hang":
        time.sleep(600)
    if kind == "raise":
        raise ValueError(value)
    return f"done {value}"


def test_pool_retries_a_task_whose_worker_died(tmp_path):
    tasks = [("ok", "a"), ("die_once", str(tmp_path / "m")), ("ok", "b"), ("ok", "c")]
    t0 = time.monotonic()
    out = dict(run_tasks(_task, tasks, workers=2, start_method="fork"))
    assert time.monotonic() - t0 < 20
    assert out == {0: "done a", 1: f"done {tmp_path / 'm'}", 2: "done b", 3: "done c"}
    assert (tmp_path / "m").read_text() == "died"  # it really died once


def test_pool_fails_a_task_whose_worker_dies_every_time():
    out = dict(run_tasks(_task, [("die", ""), ("ok", "x")], workers=2, start_method="fork",
                         retries=1))  # fmt: skip
    assert out[1] == "done x"
    failed = out[0]
    assert isinstance(failed, TaskFailed) and failed.reason == "worker_lost"
    assert failed.attempts == 2 and "killed by SIGKILL" in failed.message


def test_pool_kills_a_hung_worker_after_the_task_timeout():
    t0 = time.monotonic()
    out = dict(run_tasks(_task, [("hang", ""), ("ok", "y")], workers=2, start_method="fork",
                         task_timeout=1.5, retries=0))  # fmt: skip
    assert time.monotonic() - t0 < 15
    assert out[1] == "done y"
    assert isinstance(out[0], TaskFailed) and out[0].reason == "timeout"
    assert "1.5 s" in out[0].message


def test_pool_raises_what_the_task_raised_and_leaves_no_worker():
    me = psutil.Process()
    before = {c.pid for c in me.children()}  # e.g. a resource tracker an earlier test started
    with pytest.raises(TaskError, match="ValueError: broken input"):
        list(run_tasks(_task, [("raise", "broken input"), ("hang", "")], workers=2,
                       start_method="fork"))  # fmt: skip

    def workers_left() -> list:
        return [c for c in me.children() if c.pid not in before and c.is_running()
                and c.status() != psutil.STATUS_ZOMBIE]  # fmt: skip

    deadline = time.monotonic() + 10  # a killed worker may take a moment on a loaded machine
    while workers_left() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert workers_left() == []
    assert describe_exit(-9) == "killed by SIGKILL" and describe_exit(3) == "exit code 3"
    with pytest.raises(ValueError, match="workers"):
        list(run_tasks(_task, [], workers=0))


def test_a_task_lost_for_good_is_a_message_not_a_bug():
    failed = TaskFailed("worker_lost", "worker process 7 died (killed by SIGKILL)", 2)
    assert raise_lost("result", "chunk 1") == "result"
    with pytest.raises(WorkerLost) as err:
        raise_lost(failed, "contacts of 4 grasps of mug.obj")
    message = user_message(err.value)
    assert message.startswith("contacts of 4 grasps of mug.obj: worker process 7 died")
    assert "(2 attempts); rerun the command" in message


# -- real runs -----------------------------------------------------------------------------------


def _cylinder_table(tmp_path: Path, n: int) -> Path:
    """``n`` grasps on the two-piece cylinder: the wrap (held; simulated in all six
    directions, so a chunk takes seconds) and, every fourth, an opened one (dropped), each
    nudged by a different small offset so that no two are the same."""
    obj = tmp_path / "cylinder.obj"
    save_convex_pieces(obj, cylinder_pieces())
    rng = np.random.default_rng(0)
    q = np.stack([(WRAP_QPOS if i % 4 else away_qpos()).copy() for i in range(n)])
    q[:, :3] += rng.normal(0, 0.0005, (n, 3))
    table = GraspTable(Grasp(q), ["cylinder"] * n, [str(obj)] * n, np.ones(n),
                       grasp_id=[f"g{i:02d}" for i in range(n)])  # fmt: skip
    path = tmp_path / "grasps.parquet"
    write_grasp_table(path, table)
    return path


def _busy_worker(proc: subprocess.Popen, deadline: float, want: int = 2) -> psutil.Process:
    """A worker of ``proc`` that is running a task (its CPU time grows)."""
    parent = psutil.Process(proc.pid)
    while time.time() < deadline:
        kids = [c for c in parent.children() if c.is_running()]
        if len(kids) >= want:
            try:
                busy = [c for c in kids if c.cpu_times().user > 0.5]
            except psutil.NoSuchProcess:
                continue
            if busy:
                return busy[0]
        assert proc.poll() is None, "the run ended before a worker could be killed"
        time.sleep(0.1)
    raise AssertionError("no busy worker appeared")


def test_killed_eval_worker_is_replaced_and_the_run_completes(tmp_path):
    table = _cylinder_table(tmp_path, 12)
    out = tmp_path / "eval"
    cmd = [sys.executable, "-m", "dexter_lm.cli", "eval", str(table), "--workers", "2", "--out",
           str(out), "--quiet", "--metrics", "penetration", "--timeout", "20"]  # fmt: skip
    proc = subprocess.Popen(cmd, env=ENV, cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)  # fmt: skip
    victim = _busy_worker(proc, time.time() + 60)
    victim.kill()
    stdout, stderr = proc.communicate(timeout=90)  # before: it waited here forever
    assert proc.returncode == 0, stderr
    assert f"worker process {victim.pid} died (killed by SIGKILL)" in stderr
    assert "running it again on a fresh worker" in stderr
    info = json.loads((out / "eval_info.json").read_text())
    by_id = {g["grasp_id"]: g for g in info["grasps"]}
    assert sorted(by_id) == [f"g{i:02d}" for i in range(12)]
    # the killed chunk was judged again: every grasp has its real verdict, none is "lost"
    assert {g["reason"] for g in by_id.values()} <= {None, "dropped"}
    assert [by_id[f"g{i:02d}"]["success"] for i in range(12)] == [False, True, True, True] * 3
    stored = (out / "results_force.jsonl").read_text().splitlines()
    assert len(stored) == 12 and not list(out.glob(".*tmp*"))


def test_killed_synth_worker_is_replaced_and_the_run_completes(tmp_path):
    mesh = trimesh.creation.cylinder(radius=0.03, height=0.14, sections=24)
    pts, faces = trimesh.sample.sample_surface(mesh, 2000, seed=0)
    store = ObjectStore(tmp_path / "objs")
    store.write(ObjectRecord(
        object_id="cyl-0", category="cylinder", mesh=mesh, convex=[mesh],
        points=np.asarray(pts, np.float32), normals=mesh.face_normals[faces].astype(np.float32),
        parts=np.zeros(len(pts), np.int16), part_names=["body"],
    ))  # fmt: skip

    def cmd(out: Path, workers: int) -> list[str]:
        return [sys.executable, "-m", "dexter_lm.cli", "prep", "synth", "--objects",
                str(store.root), "--out", str(out), "--types", "Large Diameter",
                "--attempts", "3", "--chunks", "2", "--workers", str(workers)]  # fmt: skip

    proc = subprocess.Popen(cmd(tmp_path / "killed", 2), env=ENV, cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    victim = _busy_worker(proc, time.time() + 90)
    victim.kill()
    _, stderr = proc.communicate(timeout=180)
    assert proc.returncode == 0, stderr
    assert f"worker process {victim.pid} died (killed by SIGKILL)" in stderr
    subprocess.run(cmd(tmp_path / "straight", 1), env=ENV, cwd=REPO, check=True,
                   capture_output=True)  # fmt: skip
    a = read_grasp_table(tmp_path / "straight" / "grasps.parquet")
    b = read_grasp_table(tmp_path / "killed" / "grasps.parquet")
    assert sorted(a.grasp_id) == sorted(b.grasp_id)  # nothing lost, nothing twice
    ia, ib = np.argsort(a.grasp_id), np.argsort(b.grasp_id)
    np.testing.assert_array_equal(a.grasps.qpos[ia], b.grasps.qpos[ib])
    report = json.loads((tmp_path / "killed" / "synth_report.json").read_text())
    assert report["attempts"] == 2 * 3 and "failed_units" not in report


def test_ctrl_c_stops_the_run_and_its_workers(tmp_path):
    table = _cylinder_table(tmp_path, 8)
    cmd = [sys.executable, "-m", "dexter_lm.cli", "eval", str(table), "--workers", "2", "--out",
           str(tmp_path / "eval"), "--quiet", "--metrics", "penetration"]  # fmt: skip
    # a session of its own, so that the Ctrl-C below reaches its process group only
    proc = subprocess.Popen(cmd, env=ENV, cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)  # fmt: skip
    victim = _busy_worker(proc, time.time() + 60)
    workers = psutil.Process(proc.pid).children()
    os.killpg(proc.pid, signal.SIGINT)  # one Ctrl-C: a terminal sends it to the whole group
    _, stderr = proc.communicate(timeout=30)
    assert proc.returncode == 130 and "interrupted" in stderr and "Traceback" not in stderr
    gone, alive = psutil.wait_procs(workers + [victim], timeout=10)
    assert alive == []


def test_fork_map_workers_run_torch_after_a_parent_used_its_threads():
    """A parent that ran torch on two OpenMP threads, then forks: the workers' own matrix
    products must not wait forever for the parent's threads (a forked child has none). In a
    child process with a time limit, so that a hang fails the test instead of the suite."""
    script = textwrap.dedent("""
        import torch
        from dexter_lm.parallel import fork_map
        torch.set_num_threads(2)
        x = torch.randn(1500, 1500)
        assert float((x @ x).abs().sum()) > 0
        def product(n):
            a = torch.ones(n, n)
            return float((a @ a)[0, 0])
        print(fork_map(product, [1200, 1300], 2, "test"))
        print(fork_map(product, [3, 4], 1, "test"))  # one worker: in this process
        from dexter_lm.grasp import quality
        print(fork_map(lambda _: quality.Q1_THREADS, [0, 1], 2, "test"))  # workers: serial Q1
    """)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=180)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stdout.split("\n")[:3] == ["[1200.0, 1300.0]", "[3.0, 4.0]", "[1, 1]"]
