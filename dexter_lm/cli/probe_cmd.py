"""``dexter probe``: what a model has learned, in minutes, on fixed rows of a dataset."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from dexter_lm.cli.checks import model_option
from dexter_lm.cli.sampling_args import add_temperature_arguments, temperature_options

DESCRIPTION = """Measure a model quickly on fixed rows of a dataset's splits (default seen_val and
unseen_obj), so that every change to the model is measured the same way before a long run:

  teacher-forced  the reference answer in context, the most likely token at each position:
                  palm translation (mm), rotation (deg), joints (rad), contact positions (mm),
                  for a model with contact patches the share of patches named right, and the
                  force-protocol success of those answers (reference contacts, model's actions)
  sampled         one sample per row (--samples N: N raw samples per row): error to the
                  nearest reference grasp of the object, and the raw force-protocol success,
                  the share of all the samples (--refine: also one refined sample per row;
                  --candidates K: and the best of K refined samples, ranked);
                  for an anchored layout also the success of each row's reference contacts,
                  patches and joints decoded with no correction (the layout's ceiling)

Writes OUT/probe.json and the judged grasps under OUT/<split>/. The same --rows, --tf-rows and
--seed pick the same rows for every model.

--compare A/probe.json B/probe.json ... prints the probes side by side with the design each
model was trained with (from its run config); with --docs FILE it also rewrites the ablation
table between FILE's markers (docs/model.md), so the table's figures come from the probes.

Examples:
  dexter probe --model runs/model --data runs/data/dataset --out runs/probe_model
  dexter probe --compare runs/probe_*/probe.json --docs docs/model.md
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--model", type=model_option, default=None, help="model (default: the shipped one)"
    )
    parser.add_argument("--data", type=Path, default=None, help="dataset folder (required)")
    parser.add_argument("--out", type=Path, default=None, help="output folder (required)")
    parser.add_argument("--splits", default="seen_val,unseen_obj", help="comma-separated")
    parser.add_argument("--rows", type=int, default=24, help="sampled rows per split")
    parser.add_argument("--tf-rows", type=int, default=64, help="teacher-forced rows per split")
    parser.add_argument(
        "--samples", type=int, default=1,
        help="raw samples per sampled row (1); the raw success is the share of them all, "
        "steadier than one sample a row when designs are compared",
    )  # fmt: skip
    parser.add_argument(
        "--workers",
        type=int,
        default=2,
        help="evaluation workers, and the forked processes the rows are sampled (and with "
        "--refine refined) in (2; every row has its own seed, so the grasps are the same with "
        "any number)",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--refine", action="store_true", help="also judge the refined samples")
    parser.add_argument(
        "--candidates", type=int, default=1,
        help="with --refine: also judge the best of this many refined samples per row, ranked "
        "by the Q1 of their settled contacts as `dexter generate --candidates` ranks them "
        "(1: no ranking); the refined column is then the first of them, so both figures come "
        "from one run",
    )  # fmt: skip
    add_temperature_arguments(parser)
    parser.add_argument(
        "--compare", type=Path, nargs="+", default=None, metavar="PROBE_JSON",
        help="tabulate earlier probes side by side instead of probing",
    )  # fmt: skip
    parser.add_argument(
        "--docs", type=Path, default=None,
        help="with --compare: rewrite the ablation table between this file's markers",
    )  # fmt: skip
    parser.add_argument(
        "--keep", action="store_true",
        help="with --docs: keep the table's rows of other probes (those whose probe.json is "
        "not at hand) and add or replace the rows of these",
    )  # fmt: skip


def _compare(args: argparse.Namespace) -> int:
    from dexter_lm.cli.probe_table import ablation_table, write_table

    if args.keep and args.docs is None:
        raise ValueError("--keep: keeps rows of a docs page's table; give --docs")
    table = ablation_table(args.compare)
    print(table, end="")
    if args.docs is not None:
        write_table(args.docs, table, keep=args.keep)
        print(f"wrote the ablation table into {args.docs}")
    return 0


def run(args: argparse.Namespace) -> int:
    if args.compare:
        for p in args.compare:
            if not p.is_file():
                raise ValueError(f"--compare: {str(p)!r} not found")
        return _compare(args)
    if args.docs is not None:
        raise ValueError("--docs: only with --compare")
    if args.data is None or args.out is None:
        raise ValueError("--data and --out are required (or --compare PROBE_JSON ...)")
    for name in ("rows", "tf_rows", "workers", "samples", "candidates"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')}: must be >= 1, got {getattr(args, name)}")
    if args.candidates > 1 and not args.refine:
        raise ValueError("--candidates: ranking scores refined grasps; give --refine as well")
    if not args.data.is_dir():
        raise ValueError(f"--data: {str(args.data)!r} is not a dataset folder")
    if args.model is not None and not args.model.exists():
        raise ValueError(f"--model: {str(args.model)!r} does not exist")
    splits = tuple(s for s in args.splits.split(",") if s)
    from dexter_lm.cli.probe import run_probe
    from dexter_lm.io.atomic import atomic_write_json

    result = run_probe(
        args.model, args.data, args.out, splits=splits, rows=args.rows, tf_rows=args.tf_rows,
        workers=args.workers, refine=args.refine, seed=args.seed, samples=args.samples,
        candidates=args.candidates,
        **temperature_options(args),
    )  # fmt: skip
    atomic_write_json(args.out / "probe.json", result)
    print(json.dumps(result, indent=1))
    return 0
