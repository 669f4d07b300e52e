"""``dexter inspect``: what is in a grasp table, and is it physically plausible."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from dexter_lm.grasp.constants import CONTACT_THRESHOLD

DESCRIPTION = """Summarise a grasp table: counts per object, source and grasp type, and per
object the fraction of grasps with at least two hand links within 5 mm of the surface and the
max hand-into-object penetration (MuJoCo collision distances on the object's convex pieces).

Example:
  dexter inspect dgn.parquet --json
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("table", type=Path, help="grasp table (.parquet)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.add_argument(
        "--contact-threshold",
        type=float,
        default=CONTACT_THRESHOLD,
        help=f"contact distance in m ({CONTACT_THRESHOLD})",
    )


def run(args: argparse.Namespace) -> int:
    if not args.table.is_file():
        raise FileNotFoundError(f"grasp table not found: {args.table}")
    if not args.contact_threshold > 0:
        raise ValueError(f"--contact-threshold: must be > 0, got {args.contact_threshold}")
    # the table reader (pyarrow) and MuJoCo's distances only once the arguments are checked
    from dexter_lm.grasp.summary import summarize_table
    from dexter_lm.grasp.table import read_grasp_table

    summary = summarize_table(
        read_grasp_table(args.table), args.contact_threshold, progress=not args.json
    )
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    print(
        f"{summary['n']} grasps, {summary['objects_count']} objects, sources {summary['sources']}"
    )
    print(
        f"{'object':48s} {'n':>5s} {'>=2 links<5mm':>14s} {'pen med mm':>11s} {'pen p90 mm':>11s}"
    )
    for object_id, o in summary["objects"].items():
        pen = o["max_penetration_m"]
        print(
            f"{object_id[:48]:48s} {o['n']:5d} {o['frac_two_links_within_5mm']:14.1%} "
            f"{pen['median'] * 1e3:11.2f} {pen['p90'] * 1e3:11.2f}"
        )
    return 0
