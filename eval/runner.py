"""Judge many grasps: worker processes, one compiled scene per (object, scale), resumable.

- grasps are grouped by scene and sent to workers in small chunks; each worker compiles a
  scene once and keeps the few most recent ones;
- every verdict is appended to ``DIR/results_<protocol>.jsonl`` as it arrives, so a killed run
  resumes where it stopped: grasps whose ``grasp_id`` is already there are skipped, unless
  what was judged has changed (pose, stages, object, scale, protocol, derive rule or the metric
  list, kept as each record's ``input_key``): a changed grasp under an old id is judged again;
- verdicts do not depend on the number of workers: every grasp starts from a full reset of its
  scene, and nothing is shared between grasps;
- a worker that dies (killed, out of memory, a crash in native code) or hangs past the
  per-task limit loses nothing: its chunk is judged again on a fresh worker, and if that one
  dies too, the chunk's grasps get failed verdicts with reason ``worker_lost`` (or
  ``timeout``) and the run goes on. Those verdicts are reported but not stored as judged,
  so rerunning the same command tries them again (see :mod:`dexter_lm.parallel`).
"""

from __future__ import annotations

import json
import math
import os
from collections import OrderedDict
from collections.abc import Iterable
from pathlib import Path

import numpy as np
from tqdm import tqdm

from dexter_lm.geometry.convex_obj import load_convex_pieces
from dexter_lm.grasp.table import GraspTable, check_rows, read_table_checked
from dexter_lm.parallel import Backend, TaskFailed, default_backend, run_tasks
from eval.derive import DeriveRule
from eval.judge import EvalItem, judge_grasp
from eval.protocols import EARLY_ENDS, ProtocolConfig
from eval.scene import GraspScene, SimOptions

CHUNK = 4  # grasps per task: small enough to balance two workers, large enough to amortise IPC
MAX_SCENES = 4  # compiled scenes kept per worker
# Bump when what a verdict measures changes (not only its inputs): stored verdicts of an older
# version are judged again on resume instead of being mixed with new ones.
VERDICT_VERSION = 2  # 2: object motion measured at its centre of mass; joint-limit check
# Seconds a worker may spend on a chunk beyond its grasps' own simulation limits (compiling
# the scene, deriving stages, metrics) before it is taken for hung and killed.
CHUNK_SLACK_S = 120.0


def items_from_table(table: GraspTable) -> list[EvalItem]:
    g = table.grasps
    return [
        EvalItem(
            grasp_id=table.grasp_id[i],
            object_id=table.object_id[i],
            object_path=table.object_path[i],
            scale=float(table.object_scale[i]),
            qpos=g.qpos[i],
            pregrasp=None if g.pregrasp_qpos is None else g.pregrasp_qpos[i],
            squeeze=None if g.squeeze_qpos is None else g.squeeze_qpos[i],
            grasp_type=table.grasp_type[i],
        )
        for i in range(len(table))
    ]


def read_items(path: str | Path) -> list[EvalItem]:
    """Read a grasp table leniently: rows with NaN poses become items (and failed verdicts)
    instead of refusing the whole table, as :func:`read_grasp_table` rightly does for data."""
    path = Path(path)
    arrow = read_table_checked(path)
    if arrow.num_rows == 0:
        raise ValueError(f"{path}: the grasp table is empty (no rows): nothing to evaluate")
    cols = arrow.to_pydict()
    for name in ("grasp_id", "object_id", "object_path", "object_scale", "grasp"):
        if name not in cols:
            raise ValueError(f"{path}: missing column {name!r}")
    check_rows(cols, path)
    layouts = set(cols.get("layout", ["dexter29"]))
    if layouts != {"dexter29"}:
        raise ValueError(f"{path}: unsupported layout(s) {sorted(layouts)}; expected dexter29")
    n = len(cols["grasp_id"])

    def arr(v):
        return None if v is None else np.asarray(v, dtype=np.float64)

    items = []
    for i in range(n):
        p = cols["object_path"][i]
        p = p if os.path.isabs(p) else str((path.parent / p).resolve())
        items.append(
            EvalItem(
                grasp_id=cols["grasp_id"][i],
                object_id=cols["object_id"][i],
                object_path=p,
                scale=float(cols["object_scale"][i]),
                qpos=arr(cols["grasp"][i]),
                pregrasp=arr(cols.get("pregrasp", [None] * n)[i]),
                squeeze=arr(cols.get("squeeze", [None] * n)[i]),
                grasp_type=cols.get("grasp_type", [None] * n)[i],
            )
        )
    if len({it.grasp_id for it in items}) != n:
        raise ValueError(f"{path}: grasp_id values are not unique")
    return items


class _Worker:
    """Per-process state: compiled scenes (LRU) and the evaluation settings."""

    def __init__(self, config, rule, metrics, sim_options) -> None:
        self.config, self.rule, self.metrics, self.sim_options = config, rule, metrics, sim_options
        self.scenes: OrderedDict[tuple[str, float], GraspScene | Exception] = OrderedDict()

    def scene(self, key: tuple[str, float]) -> GraspScene | Exception:
        if key in self.scenes:
            self.scenes.move_to_end(key)
            return self.scenes[key]
        try:
            scene: GraspScene | Exception = GraspScene(load_convex_pieces(*key), self.sim_options)
        except Exception as err:  # a broken mesh fails its grasps, not the run
            scene = err
        self.scenes[key] = scene
        while len(self.scenes) > MAX_SCENES:
            self.scenes.popitem(last=False)
        return scene

    def run(self, chunk: list[EvalItem]) -> list[dict]:
        out = []
        for item in chunk:
            scene = self.scene(item.scene_key)
            if isinstance(scene, Exception):
                out.append(
                    {
                        "grasp_id": item.grasp_id,
                        "object_id": item.object_id,
                        "scale": item.scale,
                        "grasp_type": item.grasp_type,
                        "protocol": self.config.name,
                        "success": False,
                        "reason": "scene_error",
                        "message": f"{type(scene).__name__}: {scene}",
                    }  # fmt: skip
                )
                continue
            out.append(judge_grasp(scene, item, self.config, self.rule, self.metrics))
        return out


_WORKER: _Worker | None = None


def _init_worker(config, rule, metrics, sim_options) -> None:
    global _WORKER
    _WORKER = _Worker(config, rule, metrics, sim_options)


def _run_chunk(chunk: list[EvalItem]) -> list[dict]:
    assert _WORKER is not None
    return _WORKER.run(chunk)


def _lost_verdict(item: EvalItem, config: ProtocolConfig, failed: TaskFailed) -> dict:
    return {
        "grasp_id": item.grasp_id,
        "object_id": item.object_id,
        "scale": float(item.scale),
        "grasp_type": item.grasp_type,
        "protocol": config.name,
        "success": False,
        "reason": failed.reason if failed.reason == "timeout" else "worker_lost",
        "message": f"{failed.message} (tried {failed.attempts} times; not stored, so a rerun "
        "judges it again)",
    }


def results_path(out_dir: str | Path, protocol: str) -> Path:
    return Path(out_dir) / f"results_{protocol}.jsonl"


def load_results(out_dir: str | Path, protocol: str) -> dict[str, dict]:
    """Verdicts already written in ``out_dir`` for ``protocol``, by grasp id (last one wins)."""
    path = results_path(out_dir, protocol)
    done: dict[str, dict] = {}
    if not path.is_file():
        return done
    for line in path.read_text().splitlines():
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue  # a line cut short by a kill: that grasp is judged again
        if not isinstance(rec, dict) or not isinstance(rec.get("grasp_id"), str):
            continue  # a damaged line is not a verdict: that grasp is judged again
        done[rec["grasp_id"]] = rec
    return done


def input_key(
    item,
    config: ProtocolConfig,
    rule: DeriveRule,
    sim: SimOptions | None = None,
    metrics: tuple[str, ...] | None = None,
) -> str:
    """A digest of everything a verdict depends on, so a resumed run can tell a grasp it has
    judged from a changed one under the same id, or one judged with other metrics. The
    collision settings count only where they differ from the exact geometry, and the metrics
    only where a list is given (None: every metric), so the digests of exact verdicts with
    every metric stay as they were."""
    import hashlib

    h = hashlib.sha1()
    for arr in (item.qpos, item.pregrasp, item.squeeze):
        h.update(b"-" if arr is None else np.asarray(arr, dtype=np.float64).tobytes())
    h.update(
        f"v{VERDICT_VERSION}|{item.object_path}|{float(item.scale)!r}|{config!r}|{rule!r}".encode()
    )
    for name in EARLY_ENDS:  # out of the repr, so that the digests of full runs stay as they were
        if getattr(config, name):
            h.update(f"|{name}".encode())
    collision = collision_settings(sim)
    if collision:
        h.update(repr(sorted(collision.items())).encode())
    if metrics is not None:
        h.update(("|metrics:" + ",".join(sorted(metrics))).encode())
    return h.hexdigest()[:16]


def collision_settings(sim: SimOptions | None) -> dict:
    """The collision fields of ``sim`` that differ from the exact geometry (empty: exact)."""
    if sim is None:
        return {}
    exact = SimOptions()
    return {
        name: getattr(sim, name)
        for name in ("multiccd", "max_hull_vertices")
        if getattr(sim, name) != getattr(exact, name)
    }


def _json_default(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"not JSON serialisable: {type(obj)}")


def _clean(rec: dict) -> dict:
    rec = dict(rec)
    rec.pop("approach_pose", None)
    return json.loads(json.dumps(rec, default=_json_default, allow_nan=True))


def chunks(items: list[EvalItem], size: int = CHUNK) -> list[list[EvalItem]]:
    by_scene: dict[tuple[str, float], list[EvalItem]] = {}
    for it in items:
        by_scene.setdefault(it.scene_key, []).append(it)
    out = []
    for group in by_scene.values():
        out.extend(group[i : i + size] for i in range(0, len(group), size))
    return out


def evaluate_items(
    items: Iterable[EvalItem],
    config: ProtocolConfig = ProtocolConfig(),
    *,
    rule: DeriveRule = DeriveRule(),
    metrics: tuple[str, ...] | None = None,
    sim_options: SimOptions = SimOptions(visual_meshes=False),
    workers: int = 1,
    out_dir: str | Path | None = None,
    start_method: str | None = None,
    progress: bool = True,
    chunk_size: int = CHUNK,
    backend: Backend | None = None,
) -> list[dict]:
    """Verdicts for ``items`` in their order; with ``out_dir``, resumes and appends.

    ``backend`` (default: :func:`dexter_lm.parallel.default_backend`, local processes) says
    where the ``workers`` run; on ``ray`` every chunk goes to a Ray actor, even with one
    worker, and the verdicts are the same as on the local pool."""
    items = list(items)
    if workers < 1:
        raise ValueError(f"workers: must be >= 1, got {workers}")
    backend = backend or default_backend()
    done = load_results(out_dir, config.name) if out_dir is not None else {}
    wanted = {it.grasp_id for it in items}
    if len(wanted) != len(items):
        raise ValueError("grasp_id: values must be unique within one evaluation")
    keys = {it.grasp_id: input_key(it, config, rule, sim_options, metrics) for it in items}
    done = {k: v for k, v in done.items() if k in keys and v.get("input_key") == keys[k]}
    pending = [it for it in items if it.grasp_id not in done]
    sink = None
    if out_dir is not None:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        sink = results_path(out_dir, config.name).open("a")
    results = dict(done)
    bar = tqdm(total=len(items), initial=len(items) - len(pending), disable=not progress,
               desc=f"eval {config.name}", unit="grasp")  # fmt: skip
    work = chunks(pending, chunk_size)

    def take(batch: list[dict], store: bool = True) -> None:
        for rec in batch:
            rec = _clean(rec)
            rec["input_key"] = keys[rec["grasp_id"]]
            results[rec["grasp_id"]] = rec
            if sink is not None and store:
                sink.write(json.dumps(rec) + "\n")
        if sink is not None:
            sink.flush()
        bar.update(len(batch))

    try:
        if backend.name == "local" and (workers == 1 or len(work) <= 1):
            worker = _Worker(config, rule, metrics, sim_options)
            for chunk in work:
                take(worker.run(chunk))
        elif work:
            limit = chunk_size * config.timeout_s + CHUNK_SLACK_S
            for index, batch in run_tasks(
                _run_chunk, work, workers=min(workers, len(work)), initializer=_init_worker,
                initargs=(config, rule, metrics, sim_options), start_method=start_method,
                task_timeout=limit, backend=backend,
            ):  # fmt: skip
                if isinstance(batch, TaskFailed):
                    # reported, not stored: a rerun of the same command judges them again
                    take([_lost_verdict(it, config, batch) for it in work[index]], store=False)
                else:
                    take(batch)
    finally:
        bar.close()
        if sink is not None:
            sink.close()
    return [results[it.grasp_id] for it in items]


def nan_safe_mean(values: Iterable) -> float | None:
    vals = [float(v) for v in values if isinstance(v, (int, float)) and not isinstance(v, bool)]
    vals = [v for v in vals if math.isfinite(v)]
    return float(np.mean(vals)) if vals else None
