"""``dexter prep synth``: grasps that pass the force-protocol success test."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from dexter_lm.hand.templates import TEMPLATES, get_template
from dexter_lm.io.paths import check_output_dir

DESCRIPTION = """Synthesize grasps for every object of an object store (from `dexter prep
objects`) and every grasp type: sample placements, close the fingers kinematically, keep only
grasps that pass the force-protocol simulation test (eval's success test).

Work is split into units (object × grasp type × chunk) with deterministic seeds, written as
shards under OUT/shards/; rerunning the same command after a kill continues where it stopped.
A worker that dies has its unit run again on a fresh worker; a unit that loses its worker twice
is reported (exit code 1) and left for the next run.
The merged table is OUT/grasps.parquet, the yield per type OUT/synth_report.json.

Example:
  dexter prep synth --objects objs --out synth --attempts 24 --workers 2
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--objects", required=True, type=Path, help="object store folder")
    parser.add_argument("--out", required=True, type=Path, help="output folder")
    parser.add_argument(
        "--types", default="all",
        help="comma-separated grasp types, or 'all' (" + ", ".join(TEMPLATES) + ")",
    )  # fmt: skip
    parser.add_argument("--attempts", type=int, default=24, help="attempts per unit (24)")
    parser.add_argument("--chunks", type=int, default=1, help="units per object and type (1)")
    parser.add_argument("--max-objects", type=int, help="use only the first N objects")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument(
        "--timeout",
        type=float,
        default=None,
        help="seconds a worker may spend on one unit before it is taken for hung, killed and "
        "the unit retried (default: no limit; a worker that dies is always noticed at once)",
    )


def run(args: argparse.Namespace) -> int:
    for name in ("attempts", "chunks", "workers"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name}: must be >= 1, got {getattr(args, name)}")
    if args.max_objects is not None and args.max_objects < 1:
        raise ValueError(f"--max-objects: must be >= 1, got {args.max_objects}")
    if args.timeout is not None and not args.timeout > 0:
        raise ValueError(f"--timeout: must be > 0 seconds, got {args.timeout}")
    check_output_dir(args.out, "--out", {"--objects": args.objects})
    types = list(TEMPLATES) if args.types == "all" else [t.strip() for t in args.types.split(",")]
    for name in types:
        get_template(name)  # an unknown grasp type is named here
    if not args.objects.is_dir():
        raise FileNotFoundError(f"--objects: object store not found: {args.objects}")
    # the object store (trimesh) and the synthesizer (MuJoCo) only after the checks
    from data_prep.objects.store import ObjectStore
    from data_prep.synth.runner import plan_units, run_synthesis

    store = ObjectStore(args.objects)
    ids = store.ids()
    if not ids:
        raise FileNotFoundError(f"no complete objects in {args.objects} (run dexter prep objects)")
    if args.max_objects:
        ids = ids[: args.max_objects]
    units = plan_units([store.path(i) for i in ids], types, args.chunks, args.attempts, args.seed)
    report = run_synthesis(units, args.out, workers=args.workers, timeout=args.timeout)
    print(json.dumps({k: v for k, v in report.items() if k != "per_type"}, indent=1))
    print(f"{'grasp type':22s} {'attempts':>8s} {'kept':>6s} {'yield':>7s}")
    for name, st in report["per_type"].items():
        print(f"{name:22s} {st['attempts']:8d} {st['success']:6d} {st['yield']:7.1%}")
    print(f"merged table: {args.out / 'grasps.parquet'}")
    failed = report.get("failed_units", [])
    if failed:
        for f in failed:
            print(f"unit {f['unit']} failed ({f['reason']}): {f['message']}", file=sys.stderr)
        print(f"dexter prep synth: error: {len(failed)} unit(s) failed and are missing from the "
              "merged table; rerun the same command to retry them", file=sys.stderr)  # fmt: skip
        return 1
    return 0
