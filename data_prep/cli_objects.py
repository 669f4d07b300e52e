"""``dexter prep objects``: build an object store from procedural families and/or a mesh folder."""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

from tqdm import tqdm

from dexter_lm.io.paths import check_not_nested, check_output_dir
from dexter_lm.parallel import TaskFailed, run_tasks

DESCRIPTION = """\
Build an object store: for every object a mesh in metres with its parts, convex pieces (CoACD,
cached on disk), 10,000 surface points with normals and part ids, and meta.json; plus an
objects.jsonl index. Objects already complete in --out are skipped, so an interrupted run
resumes where it stopped.

Without --mesh-dir every procedural family is built (--per-family each); with --mesh-dir only
the meshes are imported unless --families is given too.

examples:
  dexter prep objects --out data/objects
  dexter prep objects --out data/objects --families mug,knife --per-family 10 --workers 2
  dexter prep objects --out data/objects --mesh-dir my_meshes --mesh-scale 0.001
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, required=True, help="object store folder")
    parser.add_argument(
        "--families",
        default=None,
        help="comma-separated families or 'all' (default: all without --mesh-dir)",
    )
    parser.add_argument("--per-family", type=int, default=3, help="objects per family (default 3)")
    parser.add_argument("--seed", type=int, default=0, help="first object seed (default 0)")
    parser.add_argument(
        "--mesh-dir", type=Path, default=None, help="import every OBJ/STL/GLB/PLY below this folder"
    )
    parser.add_argument(
        "--mesh-scale",
        type=float,
        default=None,
        help="scale for imported meshes (default: detect mm vs m)",
    )
    parser.add_argument("--points", type=int, default=10_000, help="surface points per object")
    parser.add_argument(
        "--coacd-threshold",
        type=float,
        default=0.05,
        help="CoACD concavity threshold (default 0.05)",
    )
    parser.add_argument(
        "--max-convex-hull",
        type=int,
        default=None,
        help="cap on CoACD pieces per part (default: no cap, CoACD's own default)",
    )
    parser.add_argument(
        "--fast-coacd",
        action="store_true",
        help="cheap CoACD settings (coarser pieces; for tests and tiny recipes)",
    )
    parser.add_argument(
        "--cache-dir",
        type=Path,
        default=None,
        help="CoACD cache (default: the dexter_lm cache dir / coacd)",
    )
    parser.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")


def _check_arguments(args: argparse.Namespace) -> None:
    """The checks that need no mesh library, so that a mistake is reported at once."""
    if args.per_family < 0:
        raise ValueError(f"--per-family: must be >= 0, got {args.per_family}")
    if args.seed < 0:
        raise ValueError(f"--seed: must be >= 0, got {args.seed}")
    if args.workers < 1:
        raise ValueError(f"--workers: must be >= 1, got {args.workers}")
    if args.points < 1:
        raise ValueError(f"--points: must be >= 1, got {args.points}")
    if args.mesh_scale is not None and not args.mesh_scale > 0:
        raise ValueError(f"--mesh-scale: must be a positive number, got {args.mesh_scale}")
    if args.mesh_dir is not None and not args.mesh_dir.is_dir():
        raise FileNotFoundError(f"--mesh-dir: mesh folder not found: {args.mesh_dir}")
    check_output_dir(args.out, "--out", {})
    if args.mesh_dir is not None:
        # the store's own mesh.obj files would be imported as new objects on the next run
        check_not_nested(args.out, "--out", args.mesh_dir, "--mesh-dir")


def _tasks(args: argparse.Namespace) -> list[tuple[str, str, object]]:
    """(object_id, kind, payload) for every object the command should produce."""
    # the mesh libraries (trimesh) are imported by the run, not by `dexter prep objects --help`
    from data_prep.objects.mesh_import import MESH_SUFFIXES, find_meshes, mesh_object_id
    from data_prep.objects.procedural import FAMILIES

    spec = args.families if args.families is not None else (None if args.mesh_dir else "all")
    families: list[str] = []
    if spec:
        families = (
            list(FAMILIES) if spec == "all" else [f.strip() for f in spec.split(",") if f.strip()]
        )
        unknown = [f for f in families if f not in FAMILIES]
        if unknown:
            raise ValueError(
                f"--families: unknown {', '.join(unknown)}; known: {', '.join(FAMILIES)}"
            )
    tasks: list[tuple[str, str, object]] = []
    for family in families:
        for seed in range(args.seed, args.seed + args.per_family):
            tasks.append((f"{family}-{seed:05d}", "family", (family, seed)))
    if args.mesh_dir is not None:
        meshes = find_meshes(args.mesh_dir)
        if not meshes:
            raise ValueError(f"--mesh-dir: no mesh files ({', '.join(MESH_SUFFIXES)}) below "
                             f"{str(args.mesh_dir)!r}")  # fmt: skip
        for path in meshes:
            tasks.append((mesh_object_id(path, args.mesh_dir), "mesh", str(path)))
    if not tasks:
        raise ValueError("nothing to build: --per-family 0 and no --mesh-dir")
    return tasks


def _work(task, out, mesh_dir, mesh_scale, n_points, seed, coacd, cache_dir):
    """Build and store one object; returns (object_id, convex seconds, pieces, error or None)."""
    # in the worker: the mesh libraries are imported by the run, not by the parser
    from data_prep.objects.mesh_import import import_mesh
    from data_prep.objects.pipeline import make_record
    from data_prep.objects.procedural import generate_object
    from data_prep.objects.store import ObjectStore

    object_id, kind, payload = task
    try:
        if kind == "family":
            asset = generate_object(*payload)
        else:
            asset = import_mesh(payload, scale=mesh_scale, root=mesh_dir)
        record, convex_s = make_record(
            asset, n_points=n_points, seed=seed, coacd=coacd, cache_dir=cache_dir
        )
    except (ValueError, MemoryError) as err:  # a bad or too large mesh costs its object only
        return object_id, 0.0, 0, str(err) or type(err).__name__
    ObjectStore(out).write(record)
    return object_id, convex_s, len(record.convex), None


def _work_star(task_and_common: tuple) -> tuple:
    task, *common = task_and_common
    return _work(task, *common)


def run(args: argparse.Namespace) -> int:
    _check_arguments(args)
    # the object pipeline (trimesh, CoACD) only once the arguments are checked
    from data_prep.objects.convex import FAST_COACD, CoacdParams
    from data_prep.objects.store import ObjectStore

    base = FAST_COACD if args.fast_coacd else CoacdParams()
    coacd = replace(base, threshold=args.coacd_threshold)
    if args.max_convex_hull is not None:
        coacd = replace(coacd, max_convex_hull=args.max_convex_hull)
    store = ObjectStore(args.out)
    tasks = _tasks(args)
    todo = [t for t in tasks if not store.is_complete(t[0])]
    skipped = len(tasks) - len(todo)
    common = (
        args.out,
        args.mesh_dir,
        args.mesh_scale,
        args.points,
        args.seed,
        coacd,
        args.cache_dir,
    )
    start = time.perf_counter()
    results = []
    bar = tqdm(total=len(todo), desc="objects", unit="obj", disable=not todo)
    if args.workers == 1 or len(todo) <= 1:
        for task in todo:
            results.append(_work(task, *common))
            bar.update()
    else:
        # a worker that dies (out of memory on a huge mesh) costs its object, not the run
        for index, result in run_tasks(
            _work_star, [(t, *common) for t in todo], workers=args.workers
        ):
            if isinstance(result, TaskFailed):
                result = (todo[index][0], 0.0, 0, f"{result.reason}: {result.message}")
            results.append(result)
            bar.update()
    bar.close()
    store.write_index()
    refused = [(oid, err) for oid, _, _, err in results if err]
    for oid, err in refused:
        print(f"refused {oid}: {err}", file=sys.stderr)
    done = [r for r in results if not r[3]]
    mean_convex = sum(r[1] for r in done) / len(done) if done else 0.0
    print(
        f"{len(done)} objects written, {skipped} already complete, {len(refused)} refused, "
        f"in {time.perf_counter() - start:.1f} s (convex pieces {mean_convex:.2f} s/object); "
        f"store: {args.out} ({len(store.ids())} objects)"
    )
    if not store.ids():
        print(f"dexter prep objects: error: the store {str(args.out)!r} holds no object: every "
              "one was refused (reasons above)", file=sys.stderr)  # fmt: skip
        return 2
    return 0
