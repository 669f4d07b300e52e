"""Benchmark: grasps judged per second, and the overhead against a bare ``mj_step`` loop.

    python -m eval.bench GRASPS.parquet [--n 40] [--workers 2] [--protocol force]
    python -m eval.bench GRASPS.parquet --timers [--n 16]        # where a step's time goes
    python -m eval.bench GRASPS.parquet --compare fast [--n 699] [--workers 2]  # vs exact
    python -m eval.bench GRASPS.parquet --compare early-stops [--n 699] [--workers 2]

1. judges a fixed random subset of ``n`` grasps with the full evaluator (success test only:
   derive, pre-check, approach, pushes; no metrics) on ``workers`` processes → grasps/s;
2. replays, on the same number of processes and the same compiled scenes, a bare loop of
   ``mj_step`` over exactly the steps each grasp took, with the same commands and pushes
   (``replay``), and times only the stepping: ``overhead_ratio = replay / evaluator`` (1.0
   means the evaluator costs nothing beyond the physics it must simulate);
3. also times the same number of steps from the grasp at rest with no commands
   (``overhead_ratio_vs_rest_loop``): cheaper physics (fewer, lighter contacts), so this ratio
   mixes the evaluator's overhead with the cost of the protocol's loaded contacts.

``--timers`` runs the force protocol on the subset with MuJoCo's timers on and prints the
microseconds per step of each stage (collision broad and narrow phase, constraint making and
projection, the solver with noslip) and the mean contacts and constraint rows per step.
``--compare NAME`` judges the same grasps with the exact geometry and the full protocol, and
with one of :data:`COMPARISONS` (the ``fast`` collision preset, ``SimOptions.preset``; or
``early-stops``, the protocol's early ends of dropped and settled directions), one grasp after
the other in the same process so that both see the same load (``--workers`` processes share
the grasps out), and prints the verdict agreement, both success rates, the speed ratio and
which grasps disagree.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import time

import mujoco
import numpy as np
from tqdm import tqdm

from dexter_lm.geometry.convex_obj import load_convex_pieces
from dexter_lm.parallel import Backend, TaskFailed, run_tasks
from eval.derive import derive_stages
from eval.judge import judge_grasp
from eval.protocols import DIRECTION_VECTORS, DIRECTIONS, ProtocolConfig
from eval.runner import chunks, evaluate_items, read_items
from eval.scene import GraspScene, SimOptions

_SCENES: dict = {}


def _scene(key, preset: str = "exact") -> GraspScene:
    """A worker's scene of one object under a collision preset, built once; the scenes of one
    object are kept at a time (they hold its meshes, and the tasks come an object at a time)."""
    if (key, preset) not in _SCENES:
        if any(k != key for k, _ in _SCENES):
            _SCENES.clear()
        options = SimOptions.preset(preset, visual_meshes=False)
        _SCENES[key, preset] = GraspScene(load_convex_pieces(*key), options)
    return _SCENES[key, preset]


def _bare_rest(task) -> float:
    """mj_step from the grasp at rest, as many steps as the evaluator took (no control)."""
    key, jobs = task
    scene = _scene(key)
    total = 0.0
    for job in jobs:
        scene.reset(job["grasp"])
        t0 = time.perf_counter()
        for _ in range(job["steps"]):
            mujoco.mj_step(scene.model, scene.data)
        total += time.perf_counter() - t0
    return total


def _bare_replay(task) -> float:
    """The same physics as the evaluator (same commands, same pushes), as a bare loop: the
    command sequence is precomputed, only ``mj_step`` and the writes of ctrl/mocap/force are
    timed. The difference to the evaluator's time is the evaluator's own overhead."""
    key, jobs = task
    scene = _scene(key)
    m, d = scene.model, scene.data
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    state = np.empty(mujoco.mj_stateSize(m, spec))
    total = 0.0
    for job in jobs:
        pre, grasp, squeeze = job["pre"], job["grasp"], job["squeeze"]
        n = 100
        t = np.arange(1, n + 1)[:, None] / n
        targets = np.concatenate([(1 - t) * pre + t * grasp, (1 - t) * grasp + t * squeeze])
        targets[:, 3:7] /= np.linalg.norm(targets[:, 3:7], axis=1, keepdims=True)
        force = 10.0 * scene.object_mass
        scene.reset(pre)
        t0 = time.perf_counter()
        for target in targets:
            d.mocap_pos[0], d.mocap_quat[0], d.ctrl[:] = target[:3], target[3:7], target[7:]
            mujoco.mj_step(m, d)
        mujoco.mj_getState(m, d, state, spec)
        for name in DIRECTIONS[: job["directions"]]:
            mujoco.mj_setState(m, d, state, spec)
            d.xfrc_applied[scene.object_body, :3] = force * np.asarray(DIRECTION_VECTORS[name])
            for _ in range(500):
                mujoco.mj_step(m, d)
        d.xfrc_applied[:] = 0
        total += time.perf_counter() - t0
    return total


def run_benchmark(path: str, n: int = 40, workers: int = 2, protocol: str = "force") -> dict:
    items = read_items(path)
    pick = np.random.default_rng(0).permutation(len(items))[: min(n, len(items))]
    items = [items[i] for i in sorted(pick)]
    config = ProtocolConfig(protocol)
    t0 = time.perf_counter()
    records = evaluate_items(items, config, metrics=(), workers=workers, progress=False)
    eval_time = time.perf_counter() - t0
    by_id = {r["grasp_id"]: r for r in records}
    jobs: dict[str, dict] = {}
    for chunk in chunks(items, 4):  # stages derived outside any timing
        scene = GraspScene(load_convex_pieces(*chunk[0].scene_key), SimOptions(visual_meshes=False))
        prox = scene.proximity
        lo, hi = prox.model.jnt_range[1:, 0], prox.model.jnt_range[1:, 1]
        for it in chunk:
            q = np.asarray(it.qpos, float)
            pre, sq = derive_stages(q, prox, lo, hi)
            rec = by_id[it.grasp_id]
            jobs[it.grasp_id] = {"grasp": q, "pre": pre, "squeeze": sq,
                                 "steps": int(rec.get("n_steps") or 0),
                                 "directions": len(rec.get("directions", []))}  # fmt: skip
    tasks = [(c[0].scene_key, [jobs[it.grasp_id] for it in c]) for c in chunks(items, 4)]
    replay_tasks = [(k, [j for j in js if j["steps"] > 0]) for k, js in tasks]
    with mp.get_context().Pool(workers) as pool:
        rest = sum(pool.map(_bare_rest, tasks)) / workers
        replay = sum(pool.map(_bare_replay, replay_tasks)) / workers
    total_steps = sum(j["steps"] for j in jobs.values())
    return {
        "protocol": protocol,
        "workers": workers,
        "n_grasps": len(items),
        "success_rate": float(np.mean([r["success"] for r in records])),
        "evaluator_seconds": eval_time,
        "grasps_per_second": len(items) / eval_time,
        "total_mj_steps": total_steps,
        "replay_step_seconds": replay,
        "overhead_ratio": replay / eval_time,
        "rest_step_seconds": rest,
        "overhead_ratio_vs_rest_loop": rest / eval_time,
        "us_per_step_replay": 1e6 * replay * workers / max(total_steps, 1),
        "us_per_step_rest": 1e6 * rest * workers / max(total_steps, 1),
        "target": {"grasps_per_second": 10.0, "overhead_ratio": 0.7},
    }


TIMERS = ("STEP", "POS_KINEMATICS", "POS_COLLISION", "COL_BROAD", "COL_NARROW", "POS_MAKE",
          "POS_PROJECT", "CONSTRAINT", "VELOCITY", "ACTUATION", "ADVANCE")  # fmt: skip


def _subset(path: str, n: int | None) -> list:
    items = read_items(path)
    if n is None or n >= len(items):
        return items
    pick = np.random.default_rng(0).permutation(len(items))[:n]
    return [items[i] for i in sorted(pick)]


def run_timers(path: str, n: int = 16) -> dict:
    """Microseconds per force-protocol step in each of MuJoCo's timed stages (exact geometry);
    grasps the pre-check rejects are not simulated and not counted."""
    mujoco.set_mjcb_time(time.perf_counter)  # timers count only with a clock installed
    totals = dict.fromkeys(TIMERS, 0.0)
    grasps = steps = contacts = rows = 0
    try:
        for it in _subset(path, n):
            scene = _scene(it.scene_key)
            # the scene's data is reset when its protocol starts, so after the verdict its
            # timers hold that grasp's simulation alone
            verdict = judge_grasp(scene, it, ProtocolConfig("force"), metrics=())
            if not verdict.get("n_steps"):
                continue
            d = scene.data
            grasps += 1
            steps += verdict["n_steps"]
            contacts += d.ncon
            rows += d.nefc
            for name in TIMERS:
                totals[name] += d.timer[getattr(mujoco.mjtTimer, f"mjTIMER_{name}")].duration
    finally:
        mujoco.set_mjcb_time(None)
    return {
        "grasps_simulated": grasps,
        "steps": steps,
        "us_per_step": {k.lower(): round(1e6 * v / max(steps, 1), 1) for k, v in totals.items()},
        "contacts_at_the_end_per_grasp": contacts / max(grasps, 1),
        "constraint_rows_at_the_end_per_grasp": rows / max(grasps, 1),
    }


# what ``--compare NAME`` judges against the exact, full protocol: a collision preset, or the
# exact geometry with the protocol's early stops (a dropped or a settled direction ends early)
COMPARISONS = {
    "fast": ("fast", ProtocolConfig("force")),
    "early-stops": ("exact", ProtocolConfig("force", stop_when_dropped=True,
                                            stop_when_settled=True)),
}  # fmt: skip


def _compare_chunk(task) -> list[tuple[str, bool, bool, float, float]]:
    """One scene's grasps judged with the exact geometry and with the preset, one after the
    other per grasp: ``(grasp_id, exact success, preset success, exact s, preset s)``."""
    preset, items = task
    geometry, other_config = COMPARISONS[preset]
    exact, other = _scene(items[0].scene_key), _scene(items[0].scene_key, geometry)
    other._proximity = exact.proximity  # pre-check and stages from the exact geometry
    config = ProtocolConfig("force")
    out = []
    for it in items:
        t0 = time.perf_counter()
        a = judge_grasp(exact, it, config, metrics=())
        t1 = time.perf_counter()
        b = judge_grasp(other, it, other_config, metrics=())
        t2 = time.perf_counter()
        out.append((it.grasp_id, bool(a["success"]), bool(b["success"]), t1 - t0, t2 - t1))
    return out


def run_compare(path: str, preset: str, n: int | None = None, workers: int = 1,
                progress: bool = True) -> dict:  # fmt: skip
    """Verdicts and time of ``preset`` against the exact geometry on the same grasps (stages
    derived by the exact proximity model in both), judged one after the other per grasp, so
    both see the same load; ``workers`` processes share the grasps out (chunks of one scene).
    The verdicts do not depend on ``workers``; the seconds are summed over the workers."""
    items = _subset(path, n)
    tasks = [(preset, c) for c in chunks(items, 8)]
    rows: list = []
    bar = tqdm(total=len(items), desc=f"exact vs {preset}", unit="grasp", disable=not progress)
    try:
        for _, res in run_tasks(_compare_chunk, tasks, workers=max(1, min(workers, len(tasks))),
                                backend=Backend("local")):  # fmt: skip
            if isinstance(res, TaskFailed):
                raise RuntimeError(f"a comparison worker was lost: {res}")
            rows.extend(res)
            bar.update(len(res))
    finally:
        bar.close()
    rows.sort(key=lambda r: r[0])
    exact_t = sum(r[3] for r in rows)
    fast_t = sum(r[4] for r in rows)
    differ = [r for r in rows if r[1] != r[2]]
    return {
        "grasps": len(rows),
        "preset": preset,
        "workers": workers,
        "agreement": (len(rows) - len(differ)) / max(len(rows), 1),
        "disagreeing": len(differ),
        "success_exact": float(np.mean([r[1] for r in rows])),
        f"success_{preset}": float(np.mean([r[2] for r in rows])),
        "exact_seconds": exact_t,
        f"{preset}_seconds": fast_t,
        "speed_ratio": exact_t / max(fast_t, 1e-9),
        # which grasps: (id, exact verdict, preset verdict), to look at one by one
        "disagreements": [{"grasp_id": r[0], "exact": r[1], preset: r[2]} for r in differ],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m eval.bench",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("grasps", help="grasp table (.parquet)")
    parser.add_argument("--n", type=int, default=40)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--protocol", choices=("force", "gravity"), default="force")
    parser.add_argument("--timers", action="store_true", help="MuJoCo's timers per step")
    parser.add_argument("--compare", choices=tuple(COMPARISONS), default=None, metavar="NAME",
                        help="verdicts and speed against the exact, full protocol: 'fast' (the "
                        "collision preset) or 'early-stops' (dropped and settled directions "
                        "ended early)")  # fmt: skip
    args = parser.parse_args(argv)
    if args.timers:
        out = run_timers(args.grasps, args.n)
    elif args.compare:
        out = run_compare(args.grasps, args.compare, args.n, args.workers)
    else:
        out = run_benchmark(args.grasps, args.n, args.workers, args.protocol)
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
