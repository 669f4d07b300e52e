"""``dexter results``: regenerate the results tables (docs/results.md, the README's headline)."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from dexter_lm.cli.checks import model_option
from dexter_lm.cli.headline import check_headline_markers
from dexter_lm.cli.sampling_args import add_temperature_arguments, temperature_options
from dexter_lm.parallel import add_backend_arguments, backend_from_args, use_backend

DESCRIPTION = """Regenerate the results on a dataset built by the data engine: the model against
its w/o-ER ablation, a nearest-neighbour retrieval baseline and the dataset's own grasps on the
held-out splits (unseen_obj, unseen_grasp, unseen_both, and unseen_family where the dataset
holds whole families out), steering Steer-0 … Steer-5, robustness to partial + noisy clouds,
and the real DexGraspNet objects.

Each model row also comes refined ("+ refine": fitted to its contacts on the cloud, settled and
closed on the object's convex pieces, polished; docs/refinement.md) unless --no-refine, and
ranked ("+ refine + rank": --candidates refined samples per row, the best kept by the Q1 of its
settled contacts, no simulation) unless --candidates 1. Each method's row also gives its type
fidelity (the share of its grasps of a known grasp type whose contacting links match the type's,
by the type_fidelity metric of dexter eval), and the main refined method gets it per grasp type.

Writes OUT/results.md (the tables) and OUT/results.json; --docs FILE writes the docs page
(docs/results.md in this repository) and --readme FILE [FILE ...] updates the headline table
between the headline markers of each file (the README, the default model's card), so
no figure is ever copied by hand. Judged grasps are kept per method under OUT, so a rerun
resumes; verdicts are reused only for unchanged grasps. --backend ray judges on Ray actors
(--workers of them), on this machine or on a cluster (--address); generation and refinement
stay in this process.

Example:
  dexter results --data runs/data/dataset --model runs/model --woer runs/model_woer \
      --out runs/results --docs docs/results.md \
      --readme README.md dexter_lm/default_model/README.md
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, type=Path, help="dataset folder")
    parser.add_argument(
        "--model", type=model_option, default=None, help="model (default: the shipped one)"
    )
    parser.add_argument("--woer", type=Path, default=None, help="w/o-ER model for the ablation")
    parser.add_argument("--out", required=True, type=Path)
    parser.add_argument("--per-split", type=int, default=30, help="held-out rows per split")
    parser.add_argument(
        "--splits", default=None,
        help="comma-separated held-out splits to judge (default: every one the dataset has "
        "rows in, of unseen_obj, unseen_grasp, unseen_both, unseen_family); steering and "
        "robustness draw unseen_obj's rows, so they run only when it is judged",
    )  # fmt: skip
    parser.add_argument("--gravity-per-split", type=int, default=15)
    parser.add_argument("--steer-rows", type=int, default=15)
    parser.add_argument("--robust-rows", type=int, default=20)
    parser.add_argument("--dexgraspnet", type=Path, default=None, help="DexGraspNet sample dir")
    parser.add_argument(
        "--workers",
        type=int,
        default=2,
        help="evaluation workers, and the local processes the rows are generated and refined "
        "in (2; every row has its own seed, so the grasps are the same with any number)",
    )
    add_backend_arguments(parser)
    parser.add_argument("--seed", type=int, default=0)
    add_temperature_arguments(parser)
    parser.add_argument(
        "--no-refine", action="store_true", help="skip the refined rows (faster; raw model only)"
    )
    parser.add_argument(
        "--candidates",
        type=int,
        default=4,
        help="refined samples per row for the '+ rank' rows, the best kept (1: no such rows)",
    )
    parser.add_argument("--docs", type=Path, default=None, help="also write this docs page")
    parser.add_argument(
        "--readme",
        type=Path,
        nargs="+",
        default=None,
        help="update the headline table between the headline markers of these files",
    )


def run(args: argparse.Namespace) -> int:
    for name in ("per_split", "gravity_per_split", "steer_rows", "robust_rows", "workers",
                 "candidates"):  # fmt: skip
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')}: must be >= 1, got {getattr(args, name)}")
    temperature_options(args)  # checked before minutes of work
    if not (args.data / "grasps").is_dir():
        raise ValueError(f"--data: {str(args.data)!r} is not a dataset folder (no grasps/ in it)")
    args.held_out = _held_out(args.splits)
    for option, path in (("--model", args.model), ("--woer", args.woer)):
        if path is not None and not path.exists():
            raise ValueError(f"{option}: {str(path)!r} does not exist")
    if args.dexgraspnet is not None and not (args.dexgraspnet / "dataset").is_dir():
        raise ValueError(f"--dexgraspnet: {str(args.dexgraspnet)!r} has no dataset/ folder")
    if args.out.exists() and not args.out.is_dir():
        raise ValueError(f"--out: {str(args.out)!r} is a file; the results need a folder")
    for path in args.readme or []:
        check_headline_markers(path)
    backend = backend_from_args(args)
    # the driver's heavy imports (torch, the model, MuJoCo, datasets) only after the checks
    from dexter_lm.cli.experiments import run_results

    with use_backend(backend):  # every evaluation of the run goes to the chosen backend
        results = _run(args, run_results)
    print((args.out / "results.md").read_text())
    print(f"wrote {args.out / 'results.md'} and results.json ({results['seconds']:.0f} s)")
    return 0


def _held_out(names: str | None) -> tuple[str, ...]:
    """The held-out splits --splits names (all of them when None), each checked to be a known
    held-out split (that the dataset has rows in them, the driver checks as it loads it)."""
    from dexter_lm.dataset.schema import HELD_OUT_SPLITS

    if names is None:
        return HELD_OUT_SPLITS
    chosen = tuple(s.strip() for s in names.split(",") if s.strip())
    if not chosen:
        raise ValueError("--splits: name at least one held-out split")
    for s in chosen:
        if s not in HELD_OUT_SPLITS:
            raise ValueError(
                f"--splits: {s!r} is not a held-out split (known: {', '.join(HELD_OUT_SPLITS)})"
            )
    return chosen


def _run(args: argparse.Namespace, run_results) -> dict:
    return run_results(
        args.data,
        args.model,
        args.out,
        woer_path=args.woer,
        per_split=args.per_split,
        gravity_per_split=args.gravity_per_split,
        steer_rows=args.steer_rows,
        robust_rows=args.robust_rows,
        dexgraspnet=args.dexgraspnet,
        workers=args.workers,
        seed=args.seed,
        **temperature_options(args),
        refine=not args.no_refine,
        candidates=args.candidates,
        docs=args.docs,
        readme=args.readme,
        command="dexter " + shlex.join(sys.argv[1:]),
        held_out=args.held_out,
    )
