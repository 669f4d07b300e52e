"""``dexter eval``: judge a grasp table in MuJoCo and write the report."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from dexter_lm.io.paths import check_output_dir
from dexter_lm.parallel import add_backend_arguments, backend_from_args
from eval.metrics import REGISTRY, names, resolve  # the parser's --no-NAME switches; no torch

DESCRIPTION = """Judge every grasp of a grasp table in MuJoCo simulation.

Protocols: `force` (DexGraspBench/Dexonomy: approach pregrasp -> grasp -> squeeze, then push
the object with 10*m N along +-x, +-y, +-z for 2 s each; success = it stays within 5 cm / 15
deg in all six; penetration > 1 cm fails before simulating) and `gravity` (DexGraspNet-style:
gravity on the object along the six directions; reports all six and at least one of six,
penetration as a separate flag). Grasps without pregrasp/squeeze get them from one documented
rule (eval/derive.py). Writes DIR/eval_info.json, DIR/summary.md, PNG plots and, with
--render K, renders of K grasps. Re-running with the same DIR skips grasps already judged.

--collision fast judges on cheaper contacts (one contact point per convex pair): faster, but a
few verdicts differ from the exact geometry (docs/scale.md has the agreement); the default,
exact, is what every published figure uses. --backend ray runs the workers as Ray actors, here
or on a cluster (--address).

Examples:
  dexter eval grasps.parquet --protocol force --workers 2 --out runs/eval_force
  dexter eval grasps.parquet --protocol gravity --out runs/eval_grav --no-pfid --render 4
  dexter eval gen.parquet --reference data.parquet --metrics chamfer coverage diversity --out d
"""


# files written into --out besides results_<protocol>.jsonl (never over an input)
OUTPUTS = ("eval_info.json", "summary.md", "success_by_object.png", "success_by_grasp_type.png",
           "penetration_hist.png")  # fmt: skip


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("grasps", type=Path, help="grasp table (.parquet)")
    parser.add_argument("--protocol", choices=("force", "gravity"), default="force")
    parser.add_argument("--workers", type=int, default=1, help="worker processes (1)")
    parser.add_argument("--out", type=Path, required=True, help="output folder (resumable)")
    parser.add_argument("--render", type=int, default=0, metavar="K", help="render K grasps")
    parser.add_argument(
        "--metrics",
        nargs="+",
        default=None,
        metavar="NAME",
        help=f"only these metrics (default all): {', '.join(names())}",
    )
    parser.add_argument(
        "--reference",
        type=Path,
        default=None,
        help="reference grasp table for Chamfer/contact map/coverage/P-FID",
    )
    parser.add_argument(
        "--delta", type=float, default=0.1, help="squeeze step of the derive rule (0.1, calibrated)"
    )
    parser.add_argument(
        "--timeout",
        type=float,
        default=60.0,
        help="seconds of simulation per grasp before it fails as 'timeout' (60); a worker "
        "that dies or gives no result for its chunk in time is replaced and its grasps retried",
    )
    parser.add_argument(
        "--limit",
        type=int,
        default=None,
        help="judge a fixed random subset of this many grasps (seed 0)",
    )
    parser.add_argument(
        "--start-method",
        choices=("fork", "spawn", "forkserver"),
        default=None,
        help="how worker processes start (default: the platform's)",
    )
    parser.add_argument(
        "--collision",
        choices=("exact", "fast"),
        default="exact",
        help="collision geometry: exact (default, the published figures) or fast (one contact "
        "per convex pair; some verdicts differ, docs/scale.md)",
    )
    parser.add_argument(
        "--stop-when-dropped",
        action="store_true",
        help="end a load direction as soon as the object is certain to fail it (past the "
        "5 cm threshold along the push, moving away, touching nothing): the same verdicts in "
        "fewer steps; the dropped direction's motion is then the one at the stop (its "
        "'stopped_at_s' says when). Off by default: the published records are the full ones",
    )
    parser.add_argument(
        "--stop-when-settled",
        action="store_true",
        help="end a load direction once the object has come to rest well inside the "
        "thresholds (its motion plus its recent speed kept up to the end within half of each): "
        "fewer steps, but an extrapolation, so a late slip can be missed; its agreement with "
        "full runs is measured in docs/scale.md ('settled_at_s' marks such directions)",
    )
    add_backend_arguments(parser)
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    for name in names():
        parser.add_argument(
            f"--no-{name.replace('_', '-')}",
            dest=f"no_{name}",
            action="store_true",
            help=f"switch off: {REGISTRY[name].help}",
        )


def run(args: argparse.Namespace) -> int:
    if args.workers < 1:
        raise ValueError(f"--workers: must be >= 1, got {args.workers}")
    if args.render < 0:
        raise ValueError(f"--render: must be >= 0, got {args.render}")
    for name in ("timeout", "delta"):
        value = getattr(args, name)
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"--{name}: must be a positive number, got {value}")
    if args.limit is not None and args.limit < 1:
        raise ValueError(f"--limit: must be >= 1, got {args.limit}")
    backend = backend_from_args(args)
    disabled = [n for n in names() if getattr(args, f"no_{n}")]
    resolve(args.metrics, disabled)  # an unknown --metrics name, before the evaluator loads
    for option, path in (("grasps table", args.grasps), ("--reference", args.reference)):
        if path is not None and not path.is_file():
            raise FileNotFoundError(f"{option}: {str(path)!r} not found")
    check_output_dir(
        args.out, "--out", {"grasps table": args.grasps, "--reference": args.reference},
        writes=OUTPUTS + (f"results_{args.protocol}.jsonl",),
    )  # fmt: skip
    # the evaluator (MuJoCo scenes, the table reader) only once the arguments are checked
    from eval.api import evaluate_grasps
    from eval.derive import DeriveRule
    from eval.protocols import ProtocolConfig
    from eval.runner import read_items
    from eval.scene import SimOptions

    items = read_items(args.grasps)
    if args.limit is not None:
        pick = np.random.default_rng(0).permutation(len(items))[: args.limit]
        items = [items[i] for i in sorted(pick)]
    config = ProtocolConfig(args.protocol, timeout_s=args.timeout,
                            stop_when_dropped=args.stop_when_dropped,
                            stop_when_settled=args.stop_when_settled)  # fmt: skip
    evaluate_grasps(
        items,
        args.protocol,
        workers=args.workers,
        out_dir=args.out,
        metrics=args.metrics,
        disable=disabled,
        reference=args.reference,
        rule=DeriveRule(delta=args.delta),
        config=config,
        progress=not args.quiet,
        render=args.render,
        start_method=args.start_method,
        sim_options=SimOptions.preset(args.collision, visual_meshes=False),
        backend=backend,
    )
    print((args.out / "summary.md").read_text())
    print(f"wrote {args.out / 'eval_info.json'}")
    return 0
