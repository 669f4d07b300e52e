"""``dexter prep recipe``: run a whole data recipe (objects → synth → build)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from data_prep.recipe import Recipe, run_recipe  # light: each step imports its own work
from dexter_lm.io.paths import check_output_dir

DESCRIPTION = """Run a data recipe from configs/: objects, grasp synthesis, then the dataset
build (contacts and instructions included). Every step resumes, so rerunning after a kill
continues. The dataset lands in OUT/dataset.

--per-family and --chunks run a slice of a recipe (fewer objects of each family, fewer
synthesis chunks per object and type), to check it and measure its rate before the whole run;
the summary's CPU seconds per step are what scales to the whole recipe.

Examples:
  dexter prep recipe configs/data_tiny.yaml --out runs/data_tiny      # a smoke test
  dexter prep recipe configs/data_default.yaml --out runs/data        # sized for an hour on 2 cores
  dexter prep recipe configs/data_large.yaml --out runs/data_large    # sized for 3 hours on 2 cores
  dexter prep recipe configs/data_large.yaml --out runs/slice --per-family 1 --chunks 1
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recipe", type=Path, help="recipe YAML (configs/data_*.yaml)")
    parser.add_argument("--out", required=True, type=Path, help="output folder")
    parser.add_argument("--workers", type=int, help="override the recipe's worker count")
    parser.add_argument(
        "--per-family", type=int, help="override objects.per_family (a slice of the recipe)"
    )
    parser.add_argument("--chunks", type=int, help="override synth.chunks (a slice of the recipe)")


def run(args: argparse.Namespace) -> int:
    recipe = Recipe.load(args.recipe)
    if args.workers is not None:
        if args.workers < 1:
            raise ValueError(f"--workers: must be >= 1, got {args.workers}")
        recipe.workers = args.workers
    for name, step, key in (("per_family", recipe.objects, "per_family"),
                            ("chunks", recipe.synth, "chunks")):  # fmt: skip
        value = getattr(args, name)
        if value is not None:
            if value < 1:
                raise ValueError(f"--{name.replace('_', '-')}: must be >= 1, got {value}")
            setattr(step, key, value)
    if args.per_family is not None:
        recipe.build.hold_out = slice_hold_out(recipe)
    check_output_dir(args.out, "--out", {"recipe": args.recipe})
    summary = run_recipe(recipe, args.out)
    print(json.dumps(summary, indent=1))
    return 0


def slice_hold_out(recipe: Recipe) -> str:
    """The recipe's named held-out objects that its (sliced) object step makes: a slice with
    fewer objects per family keeps those of its held-out objects it still has."""
    first = recipe.objects.seed
    kept = []
    for oid in (o.strip() for o in recipe.build.hold_out.split(",")):
        number = oid.rsplit("-", 1)[-1]
        if oid and (not number.isdigit() or int(number) < first + recipe.objects.per_family):
            kept.append(oid)
    return ",".join(kept)
