"""``dexter prep synth``: grasps that pass the force-protocol success test."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path

from dexter_lm.hand.placement import PINCH_FACINGS
from dexter_lm.hand.templates import TEMPLATES, get_template
from dexter_lm.io.atomic import atomic_write_text
from dexter_lm.io.paths import check_output_dir
from dexter_lm.parallel import add_backend_arguments, backend_from_args

FAST_PINCH_COM_RADIUS = 0.01  # m, what --fast uses
FAST_PINCH_CLEARANCE = 0.003  # m, what --fast uses
FAST_PINCH_FACING = "side"

DESCRIPTION = """Synthesize grasps for every object of an object store (from `dexter prep
objects`) and every grasp type: sample placements, close the fingers kinematically, keep only
grasps that pass the force-protocol simulation test (eval's success test).

Work is split into units (object × grasp type × chunk) with deterministic seeds, written as
shards under OUT/shards/; rerunning the same command after a kill continues where it stopped.
A worker that dies has its unit run again on a fresh worker; a unit that loses its worker twice
is reported (exit code 1) and left for the next run.
The merged table is OUT/grasps.parquet, the yield per type OUT/synth_report.json.
--backend ray runs the units as Ray actor tasks, on this machine or on a cluster (--address);
each unit writes its own shards, so on a cluster OUT must be on storage every node mounts at
the same path (docs/scale.md).

Faster synthesis, keeping only grasps that pass the same test (off by default, so a run
repeats the grasps of earlier runs): --screen skips the simulation of candidates a geometric
check rejects (too few links touching, no opposition, no force closure at the squeeze pose),
--fallback then tries the attempt's next-best placement, --pinch-com-radius puts pinch axes
near the object's centre of mass, --pad-alignment aims a pinch's pads where closing brings
them as far apart as the pinched points, --tuck folds the fingers a type holds out of the way
close along the palm (curled at the knuckle they stand in the object's way), --pinch-facing
side turns a pinching palm side-on to the object (fingertips, not middle phalanges, on the
pinched points), --pinch-clearance starts a pinch with every link clear of the object (a
finger brushing it on the way in sets the free object drifting); --fast is all of them.
--audit simulates what the screen rejects as well and reports how many of those would have
held (the screen's false rejects), without keeping them. Options are recorded in
OUT/synth_options.json; resuming with other options is refused.

Examples:
  dexter prep synth --objects objs --out synth --attempts 24 --workers 2
  dexter prep synth --objects objs --out synth_fast --fast --workers 2
  dexter prep synth --objects objs --out audit --fast --audit --max-objects 6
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
    add_backend_arguments(parser)
    fast = parser.add_argument_group("faster synthesis (every kept grasp still passes the test)")
    fast.add_argument(
        "--fast",
        action="store_true",
        help=f"--screen --fallback --pad-alignment --pinch-com-radius {FAST_PINCH_COM_RADIUS:g} "
        f"--tuck --pinch-facing {FAST_PINCH_FACING} --pinch-clearance {FAST_PINCH_CLEARANCE:g}",
    )
    fast.add_argument(
        "--screen",
        action="store_true",
        help="skip simulating candidates the geometric screen rejects",
    )
    fast.add_argument(
        "--fallback",
        action="store_true",
        help="with --screen: simulate the next-best placement of an attempt "
        "whose best one the screen rejects",
    )
    fast.add_argument(
        "--audit",
        action="store_true",
        help="with --screen: simulate rejected candidates too (never kept) and "
        "report the share of holding candidates the screen rejected",
    )
    fast.add_argument(
        "--placements",
        type=int,
        default=4,
        help="placements closed per attempt, the best simulated (4)",
    )
    fast.add_argument(
        "--pad-alignment",
        action="store_true",
        help="align a pinch's pads as closing brings them to the pinched width, not as they "
        "stand open",
    )
    fast.add_argument(
        "--pinch-com-radius",
        type=float,
        default=None,
        metavar="M",
        help="pinch axes pass within M metres of the centre of mass (off)",
    )
    fast.add_argument(
        "--tuck",
        action="store_true",
        help="fingers a grasp type holds out of the way are tucked along the palm (knuckle "
        "straight, the two distal joints folded) instead of curled at the knuckle",
    )
    fast.add_argument(
        "--pinch-facing",
        choices=PINCH_FACINGS,
        default=None,
        help="how a pinch placement turns the palm about the pinch line: towards the "
        "object's centre (centre, the default) or side-on to it (side)",
    )
    fast.add_argument(
        "--pinch-clearance",
        type=float,
        default=None,
        metavar="M",
        help="a pinch starts with every link at least M metres off the object (off: it may "
        "touch, as a palm approach does)",
    )


def run(args: argparse.Namespace) -> int:
    for name in ("attempts", "chunks", "workers"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name}: must be >= 1, got {getattr(args, name)}")
    if args.max_objects is not None and args.max_objects < 1:
        raise ValueError(f"--max-objects: must be >= 1, got {args.max_objects}")
    if args.timeout is not None and not args.timeout > 0:
        raise ValueError(f"--timeout: must be > 0 seconds, got {args.timeout}")
    backend = backend_from_args(args)
    options = synth_options(args)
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
    record_options(args.out, options)
    units = plan_units(
        [store.path(i) for i in ids], types, args.chunks, args.attempts, args.seed, options
    )
    report = run_synthesis(
        units, args.out, workers=args.workers, timeout=args.timeout, backend=backend
    )
    tables = ("per_type", "per_family")
    print(json.dumps({k: v for k, v in report.items() if k not in tables}, indent=1))
    for title, key in (("grasp type", "per_type"), ("family", "per_family")):
        print(f"{title:22s} {'attempts':>8s} {'kept':>6s} {'yield':>7s}")
        for name, st in report[key].items():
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


def synth_options(args: argparse.Namespace):
    """The :class:`~data_prep.synth.engine.SynthOptions` of the command line."""
    screen = args.screen or args.fast
    if (args.fallback or args.audit) and not screen:
        raise ValueError("--fallback and --audit: need --screen (or --fast)")
    if args.placements < 1:
        raise ValueError(f"--placements: must be >= 1, got {args.placements}")
    radius = args.pinch_com_radius
    if radius is None and args.fast:
        radius = FAST_PINCH_COM_RADIUS
    if radius is not None and not radius > 0:
        raise ValueError(f"--pinch-com-radius: must be > 0 m, got {radius}")
    clearance = args.pinch_clearance
    if clearance is None and args.fast:
        clearance = FAST_PINCH_CLEARANCE
    if clearance is not None and not clearance > 0:
        raise ValueError(f"--pinch-clearance: must be > 0 m, got {clearance}")
    facing = args.pinch_facing or (FAST_PINCH_FACING if args.fast else "centre")
    # the engine (MuJoCo) only once the arguments are checked, as in run()
    from data_prep.synth.engine import SynthOptions
    from data_prep.synth.screen import ScreenRule

    return SynthOptions(
        screen=ScreenRule() if screen else None,
        fallback=args.fallback or args.fast,
        audit=args.audit,
        placements_per_attempt=args.placements,
        pinch_com_radius=radius,
        pad_alignment=args.pad_alignment or args.fast,
        tuck_idle_fingers=args.tuck or args.fast,
        pinch_facing=facing,
        pinch_clearance=clearance,
    )


OPTIONS_FILE = "synth_options.json"


def recorded(options) -> dict:
    """``options`` as OUT/synth_options.json records them (tuples as lists, as read back)."""
    return json.loads(json.dumps(asdict(options)))


def read_recorded(path: Path) -> dict:
    """A run's recorded options; an option added since the run was made is absent from its
    record, and the run made it as its default."""
    from data_prep.synth.engine import SynthOptions

    return {**recorded(SynthOptions()), **json.loads(Path(path).read_text())}


def record_options(out: Path, options) -> None:
    """Write the run's options to OUT/synth_options.json, or refuse to resume a run made with
    others (its shards would mix two engines)."""
    path = out / OPTIONS_FILE
    wanted = recorded(options)
    if path.is_file():
        had = read_recorded(path)
        if had != wanted:
            diff = sorted(k for k in set(had) | set(wanted) if had.get(k) != wanted.get(k))
            raise ValueError(
                f"--out: {str(out)!r} was synthesized with other options ({', '.join(diff)} "
                f"differ: {path}); use another --out or the same options"
            )
        return
    if (out / "shards").is_dir() and any((out / "shards").iterdir()):
        if options != type(options)():
            raise ValueError(
                f"--out: {str(out)!r} holds shards of a run with the default options; use "
                "another --out for these options"
            )
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(wanted, indent=1) + "\n")
