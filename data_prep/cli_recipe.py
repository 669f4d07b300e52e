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

Examples:
  dexter prep recipe configs/data_tiny.yaml --out runs/data_tiny      # a smoke test
  dexter prep recipe configs/data_default.yaml --out runs/data        # sized for an hour on 2 cores
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recipe", type=Path, help="recipe YAML (configs/data_*.yaml)")
    parser.add_argument("--out", required=True, type=Path, help="output folder")
    parser.add_argument("--workers", type=int, help="override the recipe's worker count")


def run(args: argparse.Namespace) -> int:
    recipe = Recipe.load(args.recipe)
    if args.workers is not None:
        if args.workers < 1:
            raise ValueError(f"--workers: must be >= 1, got {args.workers}")
        recipe.workers = args.workers
    check_output_dir(args.out, "--out", {"recipe": args.recipe})
    summary = run_recipe(recipe, args.out)
    print(json.dumps(summary, indent=1))
    return 0
