"""Synthesis over many objects and grasp types: worker processes, shards, resume.

Work is cut into units ``(object, grasp type, chunk)``, each with its own seed derived from
the run seed and the unit's name, so a unit gives the same grasps whichever worker runs it and
whenever. A finished unit leaves ``shards/<object>/<type>-<chunk>.json`` (its statistics,
written last and atomically) and, if it kept any grasp, the ``.parquet`` beside it. A restarted
run skips units whose ``.json`` exists: a killed run continues without duplicates, and a unit
killed half-way is simply redone (its partial output was never renamed into place).

A worker that dies (``kill -9``, out of memory) does not hang the run: its unit runs again on a
fresh worker, and a unit whose worker dies twice is left undone and listed in the report's
``failed_units`` with the reason, so a rerun of the same command tries it again
(:mod:`dexter_lm.parallel`). Ctrl-C stops the parent and its workers at once. The same units
run on a Ray cluster with the ``ray`` backend: each unit is one actor task and writes its
shards itself, so the output folder must be on storage every node sees.
"""

from __future__ import annotations

import json
import time
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from data_prep.objects.procedural import family_of
from data_prep.objects.store import read_meta
from data_prep.synth.engine import AttemptStats, Synthesizer, SynthObject, SynthOptions
from data_prep.synth.report import step_report
from dexter_lm.grasp.grasp import Grasp
from dexter_lm.grasp.table import GraspTable, read_grasp_table, write_grasp_table
from dexter_lm.hand.templates import TEMPLATES, get_template
from dexter_lm.io.atomic import atomic_write_text
from dexter_lm.parallel import Backend, TaskFailed, default_backend, run_tasks


@dataclass(frozen=True)
class Unit:
    object_dir: str
    object_id: str
    template: str
    chunk: int
    attempts: int
    seed: int
    options: SynthOptions = SynthOptions()  # not in the seed: the same placements either way

    @property
    def stem(self) -> str:
        slug = self.template.lower().replace(" ", "_")
        return f"{self.object_id}/{slug}-{self.chunk:03d}"


def unit_seed(run_seed: int, object_id: str, template: str, chunk: int) -> int:
    return zlib.crc32(f"{run_seed}/{object_id}/{template}/{chunk}".encode())


def plan_units(
    object_dirs: list[Path],
    templates: list[str],
    chunks: int,
    attempts: int,
    seed: int,
    options: SynthOptions = SynthOptions(),
) -> list[Unit]:
    for name in templates:
        get_template(name)
    ids = [read_meta(d)["object_id"] for d in object_dirs]
    # chunk-major, and a seeded shuffle within a chunk: a run stopped early still covers
    # every object and type about evenly (each worker keeps the scenes it has built)
    units = []
    for k in range(chunks):
        chunk = [
            Unit(str(d), oid, name, k, attempts, unit_seed(seed, oid, name, k), options)
            for name in templates
            for d, oid in zip(object_dirs, ids)
        ]
        order = np.random.default_rng(seed + k).permutation(len(chunk))
        units += [chunk[i] for i in order]
    return units


_worker_cache: dict[tuple[str, SynthOptions], Synthesizer] = {}


def _synthesizer(object_dir: str, options: SynthOptions = SynthOptions()) -> Synthesizer:
    key = (object_dir, options)
    if key not in _worker_cache:
        if len(_worker_cache) >= 64:  # a few MB per scene; bound it for huge object sets
            _worker_cache.pop(next(iter(_worker_cache)))
        _worker_cache[key] = Synthesizer(SynthObject.from_store_dir(object_dir), options=options)
    return _worker_cache[key]


def _atomic_json(path: Path, payload: dict) -> None:
    atomic_write_text(path, json.dumps(payload, indent=1))


def run_unit(unit: Unit, out_dir: str) -> dict:
    """Run one unit in this process; returns its statistics (also written to disk)."""
    synth = _synthesizer(unit.object_dir, unit.options)
    result = synth.run(get_template(unit.template), unit.attempts, unit.seed)
    base = Path(out_dir) / "shards" / unit.stem
    base.parent.mkdir(parents=True, exist_ok=True)
    n = len(result.qpos)
    if n:
        obj = synth.obj
        table = GraspTable(
            grasps=Grasp(
                np.asarray(result.qpos), np.asarray(result.pregrasp), np.asarray(result.squeeze)
            ),  # fmt: skip
            object_id=[obj.object_id] * n,
            object_path=[obj.mesh_path] * n,
            object_scale=obj.scale,
            grasp_id=[f"{unit.stem}/{i:03d}" for i in range(n)],
            category=[obj.category] * n,
            grasp_type=[unit.template] * n,
            source="synth",
        )
        write_grasp_table(base.with_suffix(".parquet"), table)
    stats = {"unit": unit.stem, "object_id": unit.object_id, "grasp_type": unit.template,
             "kept": n, **result.stats.to_dict()}  # fmt: skip
    if result.audit:
        stats["audit"] = result.audit
    _atomic_json(base.with_suffix(".json"), stats)
    return stats


def _run_unit_star(args: tuple[Unit, str]) -> dict:
    return run_unit(*args)


def run_synthesis(
    units: list[Unit],
    out_dir: str | Path,
    workers: int = 2,
    progress: bool = True,
    timeout: float | None = None,
    backend: Backend | None = None,
) -> dict:
    """Run every unit not yet done; merge all shards into ``grasps.parquet``; return a report.

    With several workers (or on Ray, ``backend``), a unit whose worker dies twice (or runs
    past ``timeout`` seconds) is left undone and listed in ``report["failed_units"]``; the rest
    of the run completes.
    """
    backend = backend or default_backend()
    out_dir = Path(out_dir)
    (out_dir / "shards").mkdir(parents=True, exist_ok=True)
    todo = [u for u in units if not (out_dir / "shards" / f"{u.stem}.json").is_file()]
    t0 = time.perf_counter()
    bar = tqdm(total=len(units), initial=len(units) - len(todo), desc="synth", unit="unit",
               disable=not progress)  # fmt: skip
    kept = 0
    failed: list[dict] = []
    if workers <= 1 and backend.name == "local":
        for u in todo:
            kept += run_unit(u, str(out_dir))["kept"]
            bar.update()
            bar.set_postfix(kept=kept)
    else:
        tasks = [(u, str(out_dir)) for u in todo]
        for index, stats in run_tasks(
            _run_unit_star, tasks, workers=max(workers, 1), start_method="spawn",
            task_timeout=timeout, backend=backend,
        ):  # fmt: skip
            if isinstance(stats, TaskFailed):
                failed.append({"unit": todo[index].stem, "reason": stats.reason,
                               "message": stats.message})  # fmt: skip
            else:
                kept += stats["kept"]
            bar.update()
            bar.set_postfix(kept=kept)
    bar.close()
    wall = time.perf_counter() - t0
    return merge_shards(units, out_dir, wall_s=wall, ran_units=len(todo) - len(failed),
                        failed_units=failed)  # fmt: skip


def merge_shards(
    units: list[Unit],
    out_dir: Path,
    wall_s: float = 0.0,
    ran_units: int = 0,
    failed_units: list[dict] | None = None,
) -> dict:
    tables, per_type, per_family, total = [], {}, {}, AttemptStats()
    objects_with_grasps = set()
    for u in units:
        stats_path = out_dir / "shards" / f"{u.stem}.json"
        if not stats_path.is_file():
            continue
        stats = json.loads(stats_path.read_text())
        # .get: shards written before a statistic existed count it as 0
        st = AttemptStats(**{k: stats.get(k, 0) for k in AttemptStats.__dataclass_fields__})
        total.add(st)
        per_type.setdefault(u.template, AttemptStats()).add(st)
        per_family.setdefault(family_of(u.object_id), AttemptStats()).add(st)
        if stats["kept"]:
            tables.append(read_grasp_table(out_dir / "shards" / f"{u.stem}.parquet"))
            objects_with_grasps.add(u.object_id)
    report = {
        "units": len(units),
        "units_ran_now": ran_units,
        "wall_s_now": wall_s,
        "validated": total.success,
        "attempts": total.attempts,
        "yield": total.success / max(total.attempts, 1),
        "objects_with_grasps": len(objects_with_grasps),
        "cpu_s": total.time_s,
        "validated_per_cpu_s": total.success / max(total.time_s, 1e-9),
        "validated_per_wall_s_now": (total.success / wall_s)
        if ran_units == len(units) and wall_s
        else None,
        "per_type": {
            name: {**st.to_dict(), "yield": st.success / max(st.attempts, 1)}
            for name, st in sorted(per_type.items())
        },
        **step_report(total, per_family),
    }
    if failed_units:
        report["failed_units"] = failed_units
    if tables:
        merged = _concat_tables(tables)
        write_grasp_table(out_dir / "grasps.parquet", merged)
    _atomic_json(out_dir / "synth_report.json", report)
    return report


def _concat_tables(tables: list[GraspTable]) -> GraspTable:
    def cat(name):
        return [v for t in tables for v in getattr(t, name)]

    return GraspTable(
        grasps=Grasp.concatenate([t.grasps for t in tables]),
        object_id=cat("object_id"),
        object_path=cat("object_path"),
        object_scale=np.concatenate([t.object_scale for t in tables]),
        object_pose=np.concatenate([t.object_pose for t in tables]),
        grasp_id=cat("grasp_id"),
        category=cat("category"),
        contacts=cat("contacts"),
        instruction=cat("instruction"),
        grasp_type=cat("grasp_type"),
        source=cat("source"),
    )


ALL_TEMPLATES = list(TEMPLATES)
