"""``dexter prep gallery``: a picture of a grid of procedural objects, coloured by part."""

from __future__ import annotations

import argparse
from pathlib import Path

DESCRIPTION = """Draw a grid of procedural objects (one row of panels per family, each object
shaded and coloured by its part labels) into a PNG. The objects are the ones `dexter prep
objects` makes at the same family and seed, so the picture shows what the data engine grasps.

Example (the picture in docs/data.md):
  dexter prep gallery --out docs/object_families.png --per-family 2
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, type=Path, help="PNG file to write")
    parser.add_argument(
        "--families", default="all", help="comma-separated families, or 'all' (default)"
    )
    parser.add_argument("--per-family", type=int, default=2, help="objects per family (2)")
    parser.add_argument("--seed", type=int, default=0, help="first object seed (0)")
    parser.add_argument("--columns", type=int, default=8, help="panels per row (8)")


def run(args: argparse.Namespace) -> int:
    if args.per_family < 1:
        raise ValueError(f"--per-family: must be >= 1, got {args.per_family}")
    if args.seed < 0:
        raise ValueError(f"--seed: must be >= 0, got {args.seed}")
    if args.columns < 1:
        raise ValueError(f"--columns: must be >= 1, got {args.columns}")
    if args.out.suffix.lower() != ".png":
        raise ValueError(f"--out: a .png file, got {str(args.out)!r}")
    if args.out.is_dir():
        raise ValueError(f"--out: {str(args.out)!r} is a folder; name a .png file")
    # the mesh and plotting libraries only after the checks
    from data_prep.objects.gallery import render_gallery
    from data_prep.objects.procedural import FAMILIES

    if args.families == "all":
        families = list(FAMILIES)
    else:
        families = [f.strip() for f in args.families.split(",") if f.strip()]
        unknown = [f for f in families if f not in FAMILIES]
        if unknown:
            raise ValueError(
                f"--families: unknown {', '.join(unknown)}; known: {', '.join(FAMILIES)}"
            )
    seeds = list(range(args.seed, args.seed + args.per_family))
    n = render_gallery(families, seeds, args.out, columns=args.columns)
    print(f"wrote {n} objects of {len(families)} families to {args.out}")
    return 0
