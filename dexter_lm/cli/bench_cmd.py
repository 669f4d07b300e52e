"""``dexter bench``: every benchmark of the project at small sizes, one JSON object out."""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import tempfile
import time
from pathlib import Path

DESCRIPTION = """Run the project's benchmarks at sizes that finish in a few minutes and print one
JSON object: for each figure its value and the same-run ratio its issue names.

  generation  grasps/s at batch 32 (default model size), ratio to a matmul FLOP roofline
  training    tokens/s and peak memory of a default-size train step
  refinement  grasps/s of contact-guided refinement (fit, settle, polish) of 16 shipped-model grasps
              of a cylinder, and its cost relative to sampling them, same run; its speedup over
              exact nearest-point queries and serial Q1 scores; the rate with --workers processes
  evaluation  force-protocol grasps judged per second with --workers, ratio to a bare mj_step
              loop over the same steps on the same scenes
  contacts    contact annotation grasps/s with --workers
  synthesis   validated grasps/s on a cylinder with --workers, ratio to the 2/s target

Evaluation and contacts run on the real DexGraspNet sample when ../shared/data is there
(--dexgraspnet DIR to point elsewhere); otherwise they are skipped with the reason.
The machine's load average is printed too: shared machines make absolute rates noisy.

With --docs FILE the figures also go into FILE's table (between its two marker comments,
docs/benchmarks.md), one row per benchmark that ran, each with its load average and date; the
rows of benchmarks left out by --only are kept from their own runs.

  dexter bench --docs docs/benchmarks.md
  dexter bench --only refinement --docs docs/benchmarks.md
"""

# the evaluation benchmark carries its own targets (eval.bench, the figures' "target")
TARGETS = {
    "generation": 30.0,
    "refinement": 4.0,
    "contacts": 1000.0,
    "synthesis": 2.0,
}
BENCHMARKS = ("generation", "training", "refinement", "evaluation", "contacts", "synthesis")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--threads", type=int, default=2, help="torch threads for the model")
    parser.add_argument("--dexgraspnet", type=Path, default=None, help="DexGraspNet sample dir")
    parser.add_argument(
        "--only", nargs="*", metavar="NAME", help=f"run only these ({', '.join(BENCHMARKS)})"
    )
    parser.add_argument("--eval-grasps", type=int, default=24)
    parser.add_argument(
        "--docs", type=Path, default=None, metavar="FILE",
        help="also write the figures into FILE's marked table (docs/benchmarks.md)",
    )  # fmt: skip


def _dexgraspnet_dir(arg: Path | None) -> Path | None:
    here = Path(__file__).resolve().parents[3]  # the folder holding a checkout and shared/
    for cand in [arg, Path.cwd().parent / "shared" / "data" / "dexgraspnet",
                 here / "shared" / "data" / "dexgraspnet"]:  # fmt: skip
        if cand is not None and (cand / "dataset").is_dir():
            return cand
    return None


def _synthesis(workers: int, tmp: Path) -> dict:
    # the synthesis benchmark's libraries (trimesh, MuJoCo) only when it runs
    import numpy as np
    import trimesh

    from data_prep.objects.store import ObjectRecord, ObjectStore
    from data_prep.synth.runner import plan_units, run_synthesis

    store = ObjectStore(tmp / "objs")
    for i, radius in enumerate((0.025, 0.032)):
        mesh = trimesh.creation.cylinder(radius=radius, height=0.14, sections=24)
        pts, faces = trimesh.sample.sample_surface(mesh, 3000, seed=i)
        store.write(ObjectRecord(
            object_id=f"cyl-{i}", category="cylinder", mesh=mesh, convex=[mesh],
            points=np.asarray(pts, np.float32),
            normals=mesh.face_normals[faces].astype(np.float32),
            parts=np.zeros(len(pts), np.int16), part_names=["body"],
        ))  # fmt: skip
    types = ["Large Diameter", "Small Diameter", "Medium Wrap", "Power Sphere"]
    units = plan_units([store.path(i) for i in store.ids()], types, 1, 6, seed=0)
    t0 = time.perf_counter()
    report = run_synthesis(units, tmp / "synth", workers=workers, progress=False)
    wall = time.perf_counter() - t0
    rate = report["validated"] / wall
    return {"validated": report["validated"], "attempts": report["attempts"],
            "yield": report["yield"], "wall_s": wall, "validated_per_s": rate,
            "ratio_to_target": rate / TARGETS["synthesis"], "workers": workers}  # fmt: skip


def run(args: argparse.Namespace) -> int:
    unknown = sorted(set(args.only or ()) - set(BENCHMARKS))
    if unknown:
        raise ValueError(f"--only: unknown {', '.join(unknown)}; known: {', '.join(BENCHMARKS)}")
    for name in ("workers", "threads", "eval_grasps"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')}: must be >= 1, got {getattr(args, name)}")
    if args.dexgraspnet is not None and not (args.dexgraspnet / "dataset").is_dir():
        raise ValueError(f"--dexgraspnet: {str(args.dexgraspnet)!r} has no dataset/ folder")
    if args.docs is not None:
        from dexter_lm.cli.bench_docs import check_docs

        check_docs(args.docs)  # before minutes of benchmarks, not after
    # each benchmark's heavy imports (torch, transformers, MuJoCo) only when it runs
    from transformers.utils import logging as hf_logging

    hf_logging.set_verbosity_error()
    hf_logging.disable_progress_bar()
    only = set(args.only or BENCHMARKS)
    out: dict = {"load_average_1min": round(os.getloadavg()[0], 2), "workers": args.workers}
    dgn = _dexgraspnet_dir(args.dexgraspnet)
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        table = None
        if dgn is not None and only & {"evaluation", "contacts"}:
            from dexter_lm.grasp.table import write_grasp_table
            from dexter_lm.io.dexgraspnet import import_dexgraspnet

            table = tmp / "dgn.parquet"
            write_grasp_table(table, import_dexgraspnet(dgn, out_dir=tmp))
        if "generation" in only:
            from dexter_lm.benchmarks.model import bench_generation

            out["generation"] = bench_generation(threads=args.threads)
        if "training" in only:
            from dexter_lm.benchmarks.model import bench_training

            out["training"] = bench_training(threads=args.threads)
        if "refinement" in only:
            from dexter_lm.benchmarks.refine import bench_refinement

            out["refinement"] = bench_refinement(threads=1, workers=args.workers)
        for name in ("evaluation", "contacts"):
            if name not in only:
                continue
            if table is None:
                out[name] = {"skipped": "no DexGraspNet sample (../shared/data/dexgraspnet)"}
            elif name == "evaluation":
                from eval.bench import run_benchmark

                out[name] = run_benchmark(str(table), n=args.eval_grasps, workers=args.workers)
            else:
                from data_prep.contacts import benchmark

                with contextlib.redirect_stdout(sys.stderr):  # keep stdout one JSON object
                    out[name] = benchmark(table, workers=args.workers, repeat=2)
        if "synthesis" in only:
            out["synthesis"] = _synthesis(args.workers, tmp)
    json.dump(out, sys.stdout, indent=1, default=float)
    print()
    if args.docs is not None:
        from dexter_lm.cli.bench_docs import write_docs

        write_docs(args.docs, out, TARGETS, BENCHMARKS)
        print(f"wrote the figures into {args.docs}", file=sys.stderr)
    return 0
