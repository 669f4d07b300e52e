"""``dexter taxonomy``: generation from parallel-gripper poses (and by grasp type), measured on a
dataset's held-out rows."""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

import numpy as np

from dexter_lm.cli.checks import model_option
from dexter_lm.cli.sampling_args import add_temperature_arguments, temperature_options
from dexter_lm.grasp.opposition import WITHIN_ANGLE_DEG, WITHIN_CENTRE_CM
from dexter_lm.io.paths import check_output_dir

DESCRIPTION = """Measure generation from parallel-gripper poses on a dataset's held-out rows.

  dexter taxonomy --data runs/data/dataset --split unseen_obj --rows 80 --out runs/taxonomy

For each row, its own grasp is converted to a gripper pose (`dexter convert`'s method), and the
model generates one refined grasp per arm:

  unprompted  the row's instruction, nothing else (the baseline, as `dexter results`' model row)
  gripper     the row's instruction, the row's grasp type, and the gripper pose: the type's
              opposing links steered to where the jaws meet the object (`dexter generate
              --gripper`); the type's sentence is appended only when the model was trained with
              grasp types in its prompts (--type-phrase auto), or as --type-phrase says
  typed       (with --typed) the instruction and the type's sentence, no gripper: type
              conditioning on its own
  dataset     the rows' own grasps, judged the same way (the reference: how often the data
              itself holds and matches its type)

Each generated grasp is converted back with the row's type: it is *within* when its two-point
opposition (the gripper pose it converts to) has its closing axis within --max-angle degrees
of the prompting gripper's and its centre within --max-centre cm of the gripper's position; a
grasp without the contacts of that opposition is not. *VF line* does the same for the grasp's
virtual-finger line (reference contact to the opposing fingers' centroid, centred between
them), which also counts how far the grasp itself is from a two-point opposition (the
conversion's own deviation, `dexter convert`). Every arm is judged with
the force protocol (`eval.api.evaluate_grasps`, --workers) with the type fidelity and
naturalness metrics, the row's type as each grasp's. Writes --out/taxonomy.json,
--out/summary.md (printed) and per arm a folder with its grasps (grasps.parquet) and their
evaluation; --docs also writes the command and its tables into a docs page's marked block.
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", type=Path, required=True, help="dataset folder")
    parser.add_argument("--split", default="unseen_obj", help="held-out split (unseen_obj)")
    parser.add_argument("--rows", type=int, default=80, help="rows drawn (seeded; default 80)")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument(
        "--model", type=model_option, default=None, help="model (default: the shipped one)"
    )
    parser.add_argument("--workers", type=int, default=2, help="evaluation workers (2)")
    parser.add_argument("--seed", type=int, default=0)
    add_temperature_arguments(parser)
    parser.add_argument(
        "--type-phrase",
        choices=("auto", "on", "off"),
        default="auto",
        help="append the grasp type's sentence in the gripper arm (auto: when the model was "
        "trained with data.grasp_type_prompt > 0)",
    )
    parser.add_argument("--typed", action="store_true", help="add the typed arm (type only)")
    parser.add_argument(
        "--docs", type=Path, default=None,
        help="also write the command and its tables between this file's taxonomy markers "
        "(docs/taxonomy.md), so the page's figures are the command's",
    )  # fmt: skip
    parser.add_argument("--max-angle", type=float, default=WITHIN_ANGLE_DEG,
                        help=f"degrees ({WITHIN_ANGLE_DEG:g})")  # fmt: skip
    parser.add_argument("--max-centre", type=float, default=WITHIN_CENTRE_CM,
                        help=f"cm ({WITHIN_CENTRE_CM:g})")  # fmt: skip


DOCS_BEGIN = "<!-- dexter taxonomy: shipped model (written by `dexter taxonomy ... --docs`) -->"
DOCS_END = "<!-- end of dexter taxonomy -->"


def docs_block(report: dict, command: str) -> str:
    """The command and its tables, for the marked block of a docs page (the shipped model
    named as such, not by this machine's path to it)."""
    from dexter_lm.generation.loading import default_model_dir

    body = summary_markdown(report).split("\n", 2)[2]  # the summary without its title
    if Path(report["model"]).resolve() == default_model_dir().resolve():
        body = body.replace(f"model {report['model']};", "model: the shipped default;", 1)
    return f"    {command}\n\n{body}"


def check_arguments(args: argparse.Namespace) -> None:
    if not args.data.is_dir():
        raise FileNotFoundError(f"--data: dataset folder {str(args.data)!r} not found")
    if args.rows < 1:
        raise ValueError(f"--rows: must be >= 1, got {args.rows}")
    if args.workers < 1:
        raise ValueError(f"--workers: must be >= 1, got {args.workers}")
    for name in ("max_angle", "max_centre"):
        if not getattr(args, name) > 0:
            raise ValueError(f"--{name.replace('_', '-')}: must be > 0")
    if args.model is not None and not args.model.exists():
        raise ValueError(f"--model: {str(args.model)!r} does not exist")
    check_output_dir(
        args.out, "--out", {"--data": args.data}, writes=("taxonomy.json", "summary.md")
    )
    if args.docs is not None:
        from dexter_lm.io.marked_block import check_markers

        check_markers(args.docs, DOCS_BEGIN, DOCS_END, "--docs", "taxonomy")


def _rate(values) -> float | None:
    values = list(values)
    return float(np.mean(values)) if values else None


def run(args: argparse.Namespace) -> int:
    check_arguments(args)
    temps = temperature_options(args)
    # the model, the simulator and the dataset only once the arguments are checked
    from tqdm.auto import tqdm

    from dexter_lm.cli.convert_cmd import dataset_table
    from dexter_lm.cli.experiments import ObjectCache
    from dexter_lm.dataset import load_grasp_dataset
    from dexter_lm.dataset.rows import rows_table
    from dexter_lm.generation import GenerationOptions, generate_grasps, load_model
    from dexter_lm.generation.loading import trained_with_grasp_types
    from dexter_lm.grasp.opposition import convert_table, gripper_agreement, gripper_steering
    from dexter_lm.grasp.table import write_grasp_table
    from dexter_lm.io.atomic import atomic_write_json, atomic_write_text
    from dexter_lm.refinement import GraspRefiner
    from eval.api import evaluate_grasps

    ds, objects = load_grasp_dataset(args.data)
    if args.split not in ds:
        raise ValueError(f"--split: {args.split!r} is not a split of {args.data} ({list(ds)})")
    split = ds[args.split]
    table = dataset_table(args.data, [args.split])
    conversions = convert_table(table)
    ok = [i for i, c in enumerate(conversions) if c.ok and table.grasp_type[i]]
    if not ok:
        raise ValueError(f"--split: no grasp of {args.split!r} converts to a gripper pose")
    pick = sorted(np.random.default_rng(args.seed).permutation(ok)[: args.rows].tolist())
    rows = [split[i] for i in pick]
    grippers = [conversions[i].gripper for i in pick]
    types = [table.grasp_type[i] for i in pick]

    model, processor, model_dir = load_model(args.model)
    phrase = {"on": True, "off": False}.get(args.type_phrase, trained_with_grasp_types(model_dir))
    cache, refiner = ObjectCache(objects), GraspRefiner()
    arms = ["unprompted", "gripper"] + (["typed"] if args.typed else [])
    qpos: dict[str, list] = {a: [] for a in arms}
    qpos["dataset"] = [np.asarray(r["grasp"], dtype=np.float64) for r in rows]
    bar = tqdm(total=len(rows), desc="generate", unit="row")
    for k, (r, g, t) in enumerate(zip(rows, grippers, types)):
        bar.set_postfix_str(t)
        obj = cache(r["object_id"])
        options = GenerationOptions(num_samples=1, refine=True, seed=args.seed + k, **temps)
        for arm in arms:
            if arm == "unprompted":
                res = generate_grasps(
                    model, processor, obj, r["instruction"], None, options, refiner
                )
            elif arm == "gripper":
                steer = gripper_steering(g, obj.points, t)
                res = generate_grasps(
                    model,
                    processor,
                    obj,
                    r["instruction"],
                    steer,
                    options,
                    refiner,
                    grasp_type=t if phrase else None,
                )
            else:
                res = generate_grasps(
                    model, processor, obj, r["instruction"], None, options, refiner, grasp_type=t
                )
            qpos[arm].append(res.grasps.grasps.qpos[0])
        bar.update(1)
    bar.close()

    report: dict = {
        "data": str(args.data),
        "split": args.split,
        "rows": len(rows),
        "model": str(model_dir),
        "type_phrase": phrase,
        "arms": {},
        "thresholds": {"angle_deg": args.max_angle, "centre_cm": args.max_centre},
    }
    per_row = []
    arms.append("dataset")
    for arm in arms:
        gen = rows_table(rows, qpos[arm], objects, f"dexter-lm/{arm}", grasp_types=types)
        write_grasp_table(args.out / arm / "grasps.parquet", gen)
        back = convert_table(gen)
        agree = [gripper_agreement(g, c, args.max_angle, args.max_centre)
                 for g, c in zip(grippers, back)]  # fmt: skip
        info = evaluate_grasps(
            gen,
            "force",
            workers=args.workers,
            out_dir=args.out / arm,
            metrics=["penetration", "contact", "type_fidelity", "naturalness"],
        )
        verdicts = {v["grasp_id"]: v for v in info["grasps"]}
        a = info["aggregate"]
        converted = [x for x in agree if x["converted"]]
        report["arms"][arm] = {
            "success_force": a["success_rate"],
            "within": _rate(x["within"] for x in agree),
            "vf_within": _rate(x["vf_within"] for x in agree),
            "converted": _rate(x["converted"] for x in agree),
            "angle_deg_median": _median(x["angle_deg"] for x in converted),
            "centre_cm_median": _median(x["centre_cm"] for x in converted),
            "type_fidelity": a.get("type_fidelity"),
            "naturalness": a.get("naturalness"),
            "natural": a.get("natural"),
        }
        for k, (r, x) in enumerate(zip(rows, agree)):
            if len(per_row) <= k:
                per_row.append({"grasp_id": r["grasp_id"], "grasp_type": types[k]})
            v = verdicts.get(r["grasp_id"], {})
            per_row[k][arm] = {
                **x,
                "success": bool(v.get("success")),
                "type_fidelity": (v.get("metrics") or {}).get("type_fidelity"),
            }
    report["by_mode"] = _by_mode(per_row, arms)
    report["per_type"] = _per_type(per_row, arms)
    report["per_row"] = per_row
    atomic_write_json(args.out / "taxonomy.json", report)
    text = summary_markdown(report)
    atomic_write_text(args.out / "summary.md", text)
    print(text)
    if args.docs is not None:
        from dexter_lm.io.marked_block import replace_marked_block

        command = "dexter " + shlex.join(sys.argv[1:])
        replace_marked_block(args.docs, DOCS_BEGIN, DOCS_END, docs_block(report, command))
        print(f"wrote the tables into {args.docs}")
    print(json.dumps({"out": str(args.out), "rows": len(rows)}))
    return 0


def _median(values) -> float | None:
    values = [v for v in values if v is not None]
    return float(np.median(values)) if values else None


def _by_mode(per_row: list[dict], arms: list[str]) -> dict:
    """Per arm and opposition of the row's own grasp (pad or palm, as it converted to the
    prompting gripper): within, and the medians of where the converted grasps' opposition
    points and contact vectors land."""
    out: dict = {}
    for arm in arms:
        for mode in ("pad", "palm"):
            rs = [r[arm] for r in per_row if r["dataset"].get("mode") == mode]
            if not rs:
                continue
            conv = [x for x in rs if x.get("converted")]
            out.setdefault(arm, {})[mode] = {
                "n": len(rs),
                "converted": len(conv),
                "within": _rate(x["within"] for x in rs),
                **{f"{k}_median": _median(x.get(k) for x in conv)
                   for k in ("op1_cm", "op2_cm", "normal_deg")},
            }  # fmt: skip
    return out


def _per_type(per_row: list[dict], arms: list[str]) -> dict:
    out: dict = {}
    for row in per_row:
        out.setdefault(row["grasp_type"], []).append(row)
    return {
        t: {
            "n": len(rs),
            **{
                f"{arm}_{key}": _rate(r[arm][key] for r in rs if r[arm].get(key) is not None)
                for arm in arms
                for key in ("within", "success", "type_fidelity")
            },
        }
        for t, rs in sorted(out.items())
    }


def summary_markdown(report: dict) -> str:
    def f(v, pct=False):
        if v is None:
            return "–"
        return f"{100 * v:.1f} %" if pct else f"{v:.2f}"

    t = report["thresholds"]
    lines = [
        f"# Generation from gripper poses ({report['split']}, {report['rows']} rows)",
        "",
        f"model {report['model']}; type sentence in the gripper arm: "
        f"{'yes' if report['type_phrase'] else 'no'}; within = the grasp's two-point "
        f"opposition (the gripper pose it converts to) ≤ {t['angle_deg']:g}° from the "
        f"prompting gripper's closing axis and its centre ≤ {t['centre_cm']:g} cm from the "
        "gripper's; VF line = the same for its virtual-finger line (reference contact to the "
        "opposing fingers' centroid)",
        "",
        "| arm | within | VF line within | converted | angle ° (median) | centre cm "
        "(median) | success (force) | type fidelity | naturalness |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for arm, a in report["arms"].items():
        lines.append(
            f"| {arm} | {f(a['within'], True)} | {f(a['vf_within'], True)} | "
            f"{f(a['converted'], True)} | {f(a['angle_deg_median'])} | "
            f"{f(a['centre_cm_median'])} | {f(a['success_force'], True)} | "
            f"{f(a['type_fidelity'], True)} | {f(a['naturalness'])} |"
        )
    if report.get("by_mode"):
        lines += [
            "",
            "Where the opposition lands, by the type's opposition (medians over the grasps that "
            "convert): OP1 / OP2 = each opposition point's distance to the gripper's jaw on its "
            "side; contact vector = the surface normal at its reference contact (the thumb's or "
            "the palm's), against the gripper's closing axis (a palm grasp's axis is that "
            "normal, a pad grasp's that normal turned into the plane of the opposing fingers' "
            "web)",
            "",
            "| arm | opposition | rows | converted | within | OP1 cm | OP2 cm | contact vector ° |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for arm, modes in report["by_mode"].items():
            for mode, m in modes.items():
                lines.append(
                    f"| {arm} | {mode} | {m['n']} | {m['converted']} | {f(m['within'], True)} | "
                    f"{f(m['op1_cm_median'])} | {f(m['op2_cm_median'])} | "
                    f"{f(m['normal_deg_median'])} |"
                )
    arms = list(report["arms"])
    lines += [
        "",
        "| grasp type | n | " + " | ".join(f"{a} within / success" for a in arms) + " |",
        "|---|---|" + "---|" * len(arms),
    ]
    for name, s in report["per_type"].items():
        cells = [f"{f(s[f'{a}_within'], True)} / {f(s[f'{a}_success'], True)}" for a in arms]
        lines.append(f"| {name} | {s['n']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
