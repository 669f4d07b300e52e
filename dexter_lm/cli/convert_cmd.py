"""``dexter convert``: dexterous grasps → parallel-gripper poses (Contact Web, two-point
opposition), with the conversion measured per grasp type."""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import numpy as np

from dexter_lm.io.paths import check_output_dir, check_output_file

DESCRIPTION = """Convert dexterous grasps into parallel-gripper grasps and measure the conversion.

  dexter convert grasps.parquet --out runs/convert
  dexter convert runs/data/dataset --split unseen_obj --out runs/convert_unseen
  dexter convert runs/data/dataset --out runs/convert_default --figure docs/taxonomy_conversion.png

Input: a grasp table (.parquet; every command's format) or a dataset folder built by `dexter
prep build` (--split picks splits; default all). Each grasp becomes one gripper pose (method:
docs/taxonomy.md): its Contact Web (one representative contact per finger and the palm, from
MuJoCo distances within --threshold), the opposition points OP1 (thumb, or palm for a palm
type) and OP2 (where the contact vector along the surface normal at OP1 meets the web; the
fingers' centroid for a palm type), and from them the pose: centre, closing axis OP1 -> OP2,
approach axis, width. The grasp's type (its grasp_type column) says which virtual fingers
oppose; a grasp without a known type is given the opposition its contacts show (palm if the
palm touches, else thumb against the touching fingers).

Writes into --out:
  grippers.parquet (or .json, --format)  the gripper table (columns: docs/taxonomy.md)
  conversion.json                        per grasp type: how many converted (and why not),
                                         the median and quartiles of the angle between the
                                         closing axis and the grasp's own opposition direction
                                         (reference contact -> opposing fingers' centroid) and of
                                         the distance between the two centres
  conversion_boxplot.png                 those two as box plots per grasp type
--figure PATH copies the box plot there too (the docs' figure). The summary is printed.
"""

OUTPUTS = ("grippers.parquet", "grippers.json", "conversion.json", "conversion_boxplot.png")
# the conversion targets of the issue this implements (precision and pinch types), drawn on
# the box plots as dashed lines
TARGET_ANGLE_DEG = 6.0
TARGET_CENTRE_CM = 1.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("grasps", type=Path, help="grasp table (.parquet) or dataset folder")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument(
        "--split",
        action="append",
        default=None,
        help="dataset split(s) to convert (repeat; default all); dataset folders only",
    )
    parser.add_argument(
        "--format", choices=("parquet", "json"), default="parquet", help="gripper table format"
    )
    parser.add_argument(
        "--threshold",
        type=float,
        default=None,
        help="contact distance (m) for the Contact Web (default 0.005, the project's contact "
        "threshold)",
    )
    parser.add_argument(
        "--grasp-type",
        default=None,
        help="treat every grasp as this Feix type (default: each grasp's own grasp_type)",
    )
    parser.add_argument(
        "--limit", type=int, default=None, help="convert a fixed random subset (seed 0)"
    )
    parser.add_argument("--figure", type=Path, default=None, help="also copy the box plot here")


def check_arguments(args: argparse.Namespace) -> None:
    if not args.grasps.exists():
        raise FileNotFoundError(f"grasps: {str(args.grasps)!r} not found")
    if args.grasps.is_file() and args.grasps.suffix.lower() != ".parquet":
        raise ValueError(f"grasps: {str(args.grasps)!r} is neither a .parquet grasp table nor a "
                         "dataset folder")  # fmt: skip
    if args.split and not args.grasps.is_dir():
        raise ValueError("--split: only a dataset folder has splits")
    if args.threshold is not None and not (np.isfinite(args.threshold)
                                           and 0 < args.threshold <= 0.02):  # fmt: skip
        raise ValueError(f"--threshold: must be a distance in (0, 0.02] m, got {args.threshold}")
    if args.limit is not None and args.limit < 1:
        raise ValueError(f"--limit: must be >= 1, got {args.limit}")
    if args.grasp_type is not None:
        from dexter_lm.hand.templates import get_template

        try:
            get_template(args.grasp_type)
        except ValueError as err:
            raise ValueError(f"--grasp-type: {err}") from None
    check_output_dir(args.out, "--out", {"grasps": args.grasps}, writes=OUTPUTS)
    if args.figure is not None:
        check_output_file(args.figure, "--figure", {"grasps": args.grasps})
        if args.figure.suffix.lower() != ".png":
            raise ValueError(f"--figure: {str(args.figure)!r} should be a .png file")


def dataset_table(path: Path, splits: list[str] | None):
    """The grasps of a dataset folder's splits as one grasp table (objects by mesh path)."""
    from dexter_lm.dataset import load_grasp_dataset
    from dexter_lm.dataset.rows import check_row_objects, rows_table

    ds, objects = load_grasp_dataset(path)
    names = list(ds.keys()) if hasattr(ds, "keys") else ["train"]
    for s in splits or []:
        if s not in names:
            raise ValueError(f"--split: {s!r} is not a split of {path} ({', '.join(names)})")
    rows = []
    for s in splits or names:
        part = ds[s] if hasattr(ds, "keys") else ds
        rows += [r for r in part]
    if not rows:
        raise ValueError(f"grasps: {path} has no grasps in split(s) {splits or names}")
    layouts = {r.get("layout") or "dexter29" for r in rows}
    if layouts != {"dexter29"}:
        raise ValueError(f"grasps: {path} is in layout {sorted(layouts)}; convert needs dexter29")
    check_row_objects(rows, objects, f"grasps: {path}: ")
    qpos = np.asarray([r["grasp"] for r in rows], dtype=np.float64)
    return rows_table(rows, qpos, objects, "dataset")


def group_name(label: str | None, conv) -> str:
    """A row's group in the summary: its type, or the opposition inferred for it."""
    from dexter_lm.grasp.opposition import OPPOSITION

    if label in OPPOSITION:
        return label
    mode = conv.spec.mode if conv.spec is not None else "none"
    return f"untyped ({mode})"


def summarize(table, conversions) -> dict:
    """Per group and over the pad (precision and pinch) types: counts, reasons, medians."""
    from dexter_lm.grasp.opposition import OPPOSITION

    groups: dict[str, dict] = {}
    for label, c in zip(table.grasp_type, conversions):
        g = groups.setdefault(group_name(label, c), {"n": 0, "angles": [], "centres": [],
                                                     "reasons": {}})  # fmt: skip
        g["n"] += 1
        if c.ok:
            g["angles"].append(c.opposition.angle_deg)
            g["centres"].append(c.opposition.centre_offset * 100)
        else:
            g["reasons"][c.reason] = g["reasons"].get(c.reason, 0) + 1

    def stats(angles, centres) -> dict:
        if not angles:
            return {}
        a, d = np.asarray(angles), np.asarray(centres)
        return {
            "angle_deg_median": float(np.median(a)),
            "angle_deg_quartiles": [float(v) for v in np.percentile(a, [25, 75])],
            "centre_cm_median": float(np.median(d)),
            "centre_cm_quartiles": [float(v) for v in np.percentile(d, [25, 75])],
            "within_target": float(np.mean((a <= TARGET_ANGLE_DEG) & (d <= TARGET_CENTRE_CM))),
        }

    out: dict = {"per_type": {}, "targets": {"angle_deg": TARGET_ANGLE_DEG,
                                            "centre_cm": TARGET_CENTRE_CM}}  # fmt: skip
    pad_a, pad_c = [], []
    for name in sorted(groups, key=_type_order):
        g = groups[name]
        mode = OPPOSITION[name].mode if name in OPPOSITION else name[len("untyped (") : -1]
        out["per_type"][name] = {
            "n": g["n"],
            "converted": len(g["angles"]),
            "opposition": mode,
            "reasons": g["reasons"],
            **stats(g["angles"], g["centres"]),
        }
        if name in OPPOSITION and OPPOSITION[name].mode == "pad":
            pad_a += g["angles"]
            pad_c += g["centres"]
    n = sum(g["n"] for g in groups.values())
    conv = sum(len(g["angles"]) for g in groups.values())
    out["all"] = {"n": n, "converted": conv}
    out["precision_pinch"] = {"n": len(pad_a), **stats(pad_a, pad_c)}
    return out


def _type_order(name: str) -> tuple:
    from dexter_lm.hand.templates import TEMPLATES

    t = TEMPLATES.get(name)
    return (0 if t is not None and t.approach == "pinch" else 1, t.feix_id if t else 99, name)


def box_plot(path: Path, table, conversions, title: str) -> Path:
    """Angle and centre distance per grasp type, as box plots with the target lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dexter_lm.io.atomic import atomic_path

    data: dict[str, tuple[list, list]] = {}
    for label, c in zip(table.grasp_type, conversions):
        if c.ok:
            a, d = data.setdefault(group_name(label, c), ([], []))
            a.append(c.opposition.angle_deg)
            d.append(c.opposition.centre_offset * 100)
    names = sorted(data, key=_type_order)
    if not names:
        raise ValueError("grasps: no grasp could be converted, so there is nothing to plot")
    fig, axes = plt.subplots(2, 1, figsize=(max(6.0, 0.55 * len(names) + 2), 7.0), sharex=True)
    panels = (
        (axes[0], 0, TARGET_ANGLE_DEG, "closing axis vs opposition (°)"),
        (axes[1], 1, TARGET_CENTRE_CM, "centre distance (cm)"),
    )
    for ax, k, target, label in panels:
        ax.boxplot([data[n][k] for n in names], showfliers=False)
        ax.axhline(target, color="tab:red", linestyle="--", linewidth=1)
        ax.set_ylabel(label)
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_title(title)
    axes[1].set_xticks(range(1, len(names) + 1),
                       [f"{n} ({len(data[n][0])})" for n in names], rotation=35, ha="right",
                       fontsize=8)  # fmt: skip
    fig.tight_layout()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)
    return path


def run(args: argparse.Namespace) -> int:
    check_arguments(args)
    from dexter_lm.grasp.constants import CONTACT_THRESHOLD
    from dexter_lm.grasp.gripper_table import conversion_rows, write_gripper_table
    from dexter_lm.grasp.opposition import convert_table
    from dexter_lm.grasp.table import read_grasp_table
    from dexter_lm.io.atomic import atomic_write_json

    if args.grasps.is_dir():
        table = dataset_table(args.grasps, args.split)
    else:
        table = read_grasp_table(args.grasps)
    if args.limit is not None and args.limit < len(table):
        keep = np.sort(np.random.default_rng(0).permutation(len(table))[: args.limit])
        table = table.select(keep)
    threshold = CONTACT_THRESHOLD if args.threshold is None else args.threshold
    conversions = convert_table(table, threshold, args.grasp_type)
    if args.grasp_type is not None:
        table.grasp_type = [args.grasp_type] * len(table)
    args.out.mkdir(parents=True, exist_ok=True)
    gripper_path = args.out / f"grippers.{args.format}"
    rows = conversion_rows(table, conversions)
    write_gripper_table(gripper_path, rows)
    summary = {"input": str(args.grasps), "splits": args.split, "threshold_m": threshold,
               **summarize(table, conversions)}  # fmt: skip
    atomic_write_json(args.out / "conversion.json", summary)
    title = f"dexter convert: {args.grasps.name} ({len(rows)} of {len(table)} grasps)"
    plot = box_plot(args.out / "conversion_boxplot.png", table, conversions, title)
    if args.figure is not None:
        args.figure.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(plot, args.figure)
    print(format_summary(summary))
    print(json.dumps({"out": str(args.out), "grippers": str(gripper_path), "converted": len(rows),
                      "grasps": len(table)}))  # fmt: skip
    return 0


def format_summary(summary: dict) -> str:
    """The per-type table as markdown (what the docs quote beside the command)."""
    lines = ["| grasp type | opposition | converted | angle ° median [IQR] | centre cm median "
             "[IQR] |", "|---|---|---|---|---|"]  # fmt: skip

    def cell(s: dict, key: str) -> str:
        if f"{key}_median" not in s:
            return "–"
        lo, hi = s[f"{key}_quartiles"]
        return f"{s[f'{key}_median']:.1f} [{lo:.1f}–{hi:.1f}]"

    for name, s in summary["per_type"].items():
        lines.append(f"| {name} | {s['opposition']} | {s['converted']}/{s['n']} | "
                     f"{cell(s, 'angle_deg')} | {cell(s, 'centre_cm')} |")  # fmt: skip
    p = summary["precision_pinch"]
    lines.append(f"| **precision/pinch, pooled** | pad | {p['n']} | {cell(p, 'angle_deg')} | "
                 f"{cell(p, 'centre_cm')} |")  # fmt: skip
    return "\n".join(lines)
