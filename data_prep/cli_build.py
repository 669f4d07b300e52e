"""``dexter prep build``: grasp tables + objects → an HF dataset with splits and a card."""

from __future__ import annotations

import argparse
from pathlib import Path

from dexter_lm.grasp.constants import CONTACT_THRESHOLD
from dexter_lm.io.paths import check_not_nested, check_output_dir

DESCRIPTION = """Build a training dataset (HF datasets on disk) from grasp tables.

Rows without contacts are annotated (MuJoCo, --threshold), rows without an instruction get
templated ones. Point clouds come from --objects (an object store written by
`dexter prep objects`) or, for objects not in it, from the table's convex-pieces mesh.
Splits follow DextER's Dexonomy structure: train, seen_val, unseen_obj (a --unseen-objects
fraction of the source objects, or the objects --hold-out names), unseen_grasp
(--unseen-grasp-types), unseen_both; and unseen_family: every grasp of the whole object
families --unseen-families names (shapes of a kind the model never saw).

Example:
  dexter prep build --tables dgn.parquet --objects none --out data/dgn --unseen-objects 0.15
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--tables", required=True, nargs="+", type=Path, help="grasp tables")
    parser.add_argument(
        "--objects", default="none", help="object store folder, or 'none' (clouds from meshes)"
    )
    parser.add_argument("--out", required=True, type=Path, help="dataset folder to write")
    parser.add_argument("--unseen-objects", type=float, default=0.15, help="held-out fraction")
    parser.add_argument(
        "--hold-out",
        default="",
        help="comma-separated source object ids to hold out instead of a seeded fraction "
        "(e.g. the held_out_objects of an earlier build's info.json, to keep its test rows)",
    )
    parser.add_argument(
        "--unseen-grasp-types", default="", help='comma-separated, e.g. "Tip Pinch,Tripod"'
    )
    parser.add_argument(
        "--unseen-families",
        default="",
        help="comma-separated object families (an object id without its number: mug-00003 is "
        'a mug) whose every grasp goes to the unseen_family split, e.g. "wrench,toy_car"',
    )
    parser.add_argument("--val-fraction", type=float, default=0.05, help="seen_val fraction")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--layout", default="dexter29", help="grasp layout of the rows")
    parser.add_argument("--num-points", type=int, default=10_000, help="points per cloud")
    parser.add_argument("--instructions", type=int, default=4, help="instructions per grasp")
    parser.add_argument(
        "--threshold", type=float, default=CONTACT_THRESHOLD, help="contact distance (m)"
    )
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--no-progress", action="store_true")


def run(args: argparse.Namespace) -> int:
    objects = None if str(args.objects).lower() in ("", "none") else Path(args.objects)
    check_output_dir(args.out, "--out", {"--tables": args.tables, "--objects": objects})
    # an existing dataset at --out is replaced as a whole: an input inside it would be deleted
    for table in args.tables:
        if args.out.exists() and Path(table).resolve().is_relative_to(args.out.resolve()):
            raise ValueError(
                f"--tables: {str(table)!r} lies inside --out {str(args.out)!r}, which the "
                "build replaces; move it or choose another --out"
            )
    if objects is not None:
        check_not_nested(args.out, "--out", objects, "--objects")
    if args.workers < 1:
        raise ValueError(f"--workers: must be >= 1, got {args.workers}")
    for table in args.tables:
        if not Path(table).is_file():
            raise FileNotFoundError(f"--tables: grasp table not found: {table}")
    if objects is not None and not objects.is_dir():
        raise FileNotFoundError(f"--objects: object store not found: {objects}")
    # the build (datasets, MuJoCo for the contacts) only once the arguments are checked
    from data_prep.dataset.build import BuildConfig, build_dataset

    types = tuple(t.strip() for t in args.unseen_grasp_types.split(",") if t.strip())
    held = tuple(o.strip() for o in args.hold_out.split(",") if o.strip())
    families = tuple(f.strip() for f in args.unseen_families.split(",") if f.strip())
    cfg = BuildConfig(
        unseen_objects=args.unseen_objects,
        held_out_objects=held,
        held_out_families=families,
        unseen_grasp_types=types,
        val_fraction=args.val_fraction,
        seed=args.seed,
        layout=args.layout,
        num_points=args.num_points,
        threshold=args.threshold,
        workers=args.workers,
        instructions_per_grasp=args.instructions,
        progress=not args.no_progress,
    )
    info = build_dataset(args.tables, args.out, objects, cfg)
    splits = ", ".join(f"{k} {v}" for k, v in info["splits"].items())
    print(
        f"wrote {info['num_grasps']} grasps of {info['num_objects']} objects to {args.out} "
        f"({splits})"
    )
    return 0
