"""``dexter prep contacts``: fill a grasp table's ``contacts`` column from MuJoCo collisions."""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

from dexter_lm.grasp.constants import CONTACT_THRESHOLD
from dexter_lm.io.atomic import atomic_path
from dexter_lm.io.paths import check_output_file

DESCRIPTION = """Annotate per-link contact points (object frame) of every grasp in a grasp table.

A hand link is in contact when the signed distance between its collision geom and the
object's convex pieces is at most --threshold (default 0.005 m = 5 mm; negative distances are
penetration). The table's `contacts` column gets one point per contacting link (the closest
object-surface point); --points-out also writes every witness point per link, one JSON line
per grasp: {"grasp_id": ..., "contacts": {link: [[x, y, z], ...]}} (DextER's Figure 5 format).

Example:
  dexter prep contacts --table dgn.parquet --out dgn_contacts.parquet --workers 2
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--table", required=True, type=Path, help="grasp table to annotate")
    parser.add_argument("--out", required=True, type=Path, help="grasp table to write")
    parser.add_argument(
        "--threshold", type=float, default=CONTACT_THRESHOLD, help="contact distance (m)"
    )
    parser.add_argument("--workers", type=int, default=2, help="worker processes")
    parser.add_argument("--points-out", type=Path, help="also write all points per link (.jsonl)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    if not args.threshold > 0:
        raise ValueError(
            f"--threshold: must be a positive distance in metres, got {args.threshold}"
        )
    check_output_file(args.out, "--out", {"--table": args.table})
    if args.points_out is not None:
        check_output_file(
            args.points_out, "--points-out", {"--table": args.table, "--out": args.out}
        )
    if args.workers < 1:
        raise ValueError(f"--workers: must be >= 1, got {args.workers}")
    if not args.table.is_file():
        raise FileNotFoundError(f"--table: grasp table not found: {args.table}")
    # MuJoCo and the table reader only once the arguments are checked
    from data_prep.contacts import annotate_table, contact_stats
    from dexter_lm.grasp.table import read_grasp_table, write_grasp_table

    table = read_grasp_table(args.table)
    start = time.perf_counter()
    out, results = annotate_table(
        table, args.threshold, args.workers, progress=not args.no_progress
    )
    seconds = time.perf_counter() - start
    # object paths were resolved against the input's folder; keep them valid for the output's
    out.object_path = [_relative(p, args.out.parent) for p in out.object_path]
    write_grasp_table(args.out, out)
    if args.points_out is not None:
        write_points_jsonl(args.points_out, out.grasp_id, results)
    s = contact_stats(results)
    print(
        f"annotated {len(out)} grasps in {seconds:.2f} s ({len(out) / seconds:.0f} grasps/s): "
        f"{100 * s['frac_ge2_links']:.1f} % with >= 2 links, {s['mean_links']:.1f} links per "
        f"grasp; wrote {args.out}"
    )
    return 0


def _relative(path: str, folder: Path) -> str:
    try:
        return os.path.relpath(Path(path).resolve(), folder.resolve())
    except ValueError:  # another drive (Windows)
        return str(Path(path).resolve())


def write_points_jsonl(path: Path, grasp_ids: list[str], results: list) -> Path:
    """One line per grasp: its id and ``{link: [[x, y, z], …]}`` (atomically written)."""
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8") as f:
        for gid, r in zip(grasp_ids, results):
            f.write(json.dumps({"grasp_id": gid, "contacts": r.to_figure5()}) + "\n")
    return path
