"""``dexter prep compare``: synthesis runs side by side, yield per grasp type."""

from __future__ import annotations

import argparse
import json
import shlex
from pathlib import Path

from data_prep.cli_synth import OPTIONS_FILE, read_recorded
from dexter_lm.io.marked_block import check_markers, replace_marked_block

DEFAULT_BLOCK = "synthesis runs"


def markers(block: str = DEFAULT_BLOCK) -> tuple[str, str]:
    """The two marker comments of a named block (a page may hold several comparisons)."""
    return (
        f"<!-- dexter prep compare: {block} (written by `dexter prep compare --docs`) -->",
        f"<!-- end of {block} -->",
    )


DESCRIPTION = """Tabulate synthesis runs (`dexter prep synth --out RUN`) side by side: each grasp
type's yield (validated grasps per attempt) in every run, then the runs' totals, their rate
(`validated_per_s_2_cores`: twice the validated grasps per CPU second, so a busy machine gives
the same figure as an idle one) and the engine options in which they differ. Runs made with
other engine options on the same objects, types, attempts and seed say what those options
change.

Examples:
  dexter prep compare runs/synth_plain runs/synth_fast
  dexter prep compare runs/a runs/b --names before,after --docs docs/data.md
  dexter prep compare runs/c runs/d --docs docs/data.md --block "large recipe slice"
"""

REPORT = "synth_report.json"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("runs", nargs="+", type=Path, help="synthesis output folders")
    parser.add_argument(
        "--names", default=None, help="comma-separated column names (default: folder names)"
    )
    parser.add_argument(
        "--docs",
        type=Path,
        default=None,
        help="also write the table, with this command, between the page's "
        "`dexter prep compare` markers of --block",
    )
    parser.add_argument(
        "--block",
        default=DEFAULT_BLOCK,
        help=f"which marked block of --docs to write (default: {DEFAULT_BLOCK!r}); its markers "
        "are `<!-- dexter prep compare: BLOCK (written by ...) -->` and `<!-- end of BLOCK -->`",
    )


def load_run(path: Path) -> dict:
    """A run's report and options; a clear error when the folder is not a finished run."""
    report = path / REPORT
    if not report.is_file():
        raise FileNotFoundError(
            f"{str(path)!r}: no {REPORT} (a finished `dexter prep synth --out {path}` writes it)"
        )
    try:
        out = {"report": json.loads(report.read_text())}
        opts = path / OPTIONS_FILE
        out["options"] = read_recorded(opts) if opts.is_file() else {}
    except json.JSONDecodeError as err:
        raise ValueError(f"{str(path)!r}: unreadable report ({err})") from None
    if "per_type" not in out["report"]:
        raise ValueError(f"{str(report)!r}: not a synthesis report (no per_type)")
    return out


def _pct(x: float | None) -> str:
    return "–" if x is None else f"{100 * x:.1f} %"


def _option(value) -> str:
    if isinstance(value, dict):  # the screen rule: on, with its thresholds
        return "on"
    return "off" if value in (None, False) else str(value).lower()


def compare_table(runs: list[dict], names: list[str]) -> str:
    """The markdown table: yield per grasp type, then totals, rate and differing options."""
    types = sorted({t for r in runs for t in r["report"]["per_type"]})
    lines = [
        "| grasp type | " + " | ".join(names) + " |",
        "| --- |" + " --- |" * len(names),
    ]
    for t in types:
        cells = [_pct(r["report"]["per_type"].get(t, {}).get("yield")) for r in runs]
        lines.append(f"| {t} | " + " | ".join(cells) + " |")
    lowest = []
    for r in runs:
        per = r["report"]["per_type"]
        name = min(per, key=lambda t: per[t]["yield"]) if per else None
        lowest.append("–" if name is None else f"{_pct(per[name]['yield'])} ({name})")
    rows = {
        "**lowest**": lowest,
        "**all types**": [_pct(r["report"].get("yield")) for r in runs],
        "validated / attempts": [
            f"{r['report'].get('validated', 0):,} / {r['report'].get('attempts', 0):,}"
            for r in runs
        ],
        "`validated_per_s_2_cores`": [
            "–"
            if r["report"].get("validated_per_s_2_cores") is None
            else f"{r['report']['validated_per_s_2_cores']:.2f}"
            for r in runs
        ],  # fmt: skip
    }
    keys = sorted({k for r in runs for k in r["options"]})
    for k in keys:
        values = [_option(r["options"].get(k)) for r in runs]
        if len(set(values)) > 1:
            rows[f"option `{k}`"] = values
    for label, cells in rows.items():
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def run(args: argparse.Namespace) -> int:
    names = [p.name for p in args.runs] if args.names is None else args.names.split(",")
    if len(names) != len(args.runs):
        raise ValueError(f"--names: {len(names)} names for {len(args.runs)} runs")
    begin, end = markers(args.block)
    if args.docs is not None:
        check_markers(args.docs, begin, end, "--docs", f"prep compare {args.block!r}")
    runs = [load_run(p) for p in args.runs]
    table = compare_table(runs, names)
    print(table, end="")
    if args.docs is not None:
        argv = ["dexter", "prep", "compare", *map(str, args.runs)]
        if args.names is not None:
            argv += ["--names", args.names]
        if args.block != DEFAULT_BLOCK:
            argv += ["--block", args.block]
        command = " ".join(shlex.quote(a) for a in argv)
        replace_marked_block(args.docs, begin, end, f"    {command}\n\n{table}")
        print(f"wrote the table into {args.docs}")
    return 0
