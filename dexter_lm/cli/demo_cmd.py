"""``dexter demo``: the whole system on unseen objects, from embedded defaults, offline."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from dexter_lm.cli.checks import model_option
from dexter_lm.cli.sampling_args import add_temperature_arguments, temperature_options
from dexter_lm.grasp.constants import POSE_DIM, STEER_WITHIN

DESCRIPTION = """Run dexter-lm end to end on objects the default model never saw:

  1. make unseen procedural objects (new seeds of the training families),
  2. generate grasps for several instructions with the shipped default model,
  3. steer some with contact prompts (a link, or a link and a point on the object),
  4. refine each grasp: fit it to its contacts on the object's cloud, settle it on the object,
     polish it where its contacts have little force closure (docs/refinement.md; --no-refine
     skips this),
  5. judge every grasp in MuJoCo, the model's own (an unrefined draw of its own, the most
     likely numeric bins unless --action/--position-temperature say otherwise) and the
     refined ones side by side (force protocol: six 1 N pushes, hold < 5 cm / 15 deg); with
     --candidates C, also the best of C refined samples per grasp, kept by the Q1 of its
     settled contacts (no simulation),
  6. write a report folder: report.md, eval/eval_info.json (refined; ranked with
     --candidates, the one-sample refined ones then in eval_refine/), eval_raw/ (the model's
     own), plots, renders of the best and worst of them.

No network, no data set needed: minutes on a 2-core CPU, with a progress bar and an estimate
over the prompts, then over the judging. --candidates C multiplies the refinement time by
about C. The run is seeded: a rerun on the same machine writes the same report.

Example:
  dexter demo --out demo_report
"""

# (family, seed): new seeds of the training families; training used seeds 0-2
DEMO_OBJECTS = [("mug", 901), ("bottle", 902), ("can", 903), ("hammer", 904), ("ball", 905),
                ("flashlight", 906)]  # fmt: skip
INSTRUCTIONS = {
    "mug": ["Pick up the mug by wrapping the hand around its body.",
            "Hand over the mug by its handle."],
    "bottle": ["Grab the bottle around its body to pour from it.",
               "Hold the bottle firmly with the whole hand."],
    "can": ["Take the can with a wrap grasp.", "Pick up the can with the fingertips."],
    "hammer": ["Hold the hammer by the handle to drive a nail.",
               "Pick up the hammer by its handle."],
    "ball": ["Grasp the ball with the whole hand.", "Hold the ball with a spherical grip."],
    "flashlight": ["Hold the flashlight to shine it forward.",
                   "Grab the flashlight around its body."],
}  # fmt: skip


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=Path("dexter_demo"), help="report folder")
    parser.add_argument(
        "--model", type=model_option, default=None, help="model dir (default: the shipped one)"
    )
    parser.add_argument("--samples", type=int, default=8, help="grasps per instruction (8)")
    parser.add_argument("--objects", type=int, default=len(DEMO_OBJECTS), help="how many (6)")
    parser.add_argument(
        "--workers",
        type=int,
        default=2,
        help="processes for the simulator's verdicts and for refinement (2)",
    )
    parser.add_argument("--seed", type=int, default=0)
    add_temperature_arguments(parser)
    parser.add_argument("--render", type=int, default=3, help="best and worst renders (3 each)")
    parser.add_argument(
        "--candidates",
        type=int,
        default=1,
        help="refined samples per grasp to rank by Q1, keeping the best: adds a 'model + refine "
        "+ rank' row (default 1: no ranking)",
    )
    parser.add_argument(
        "--refine",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="also judge the grasps after contact-guided refinement (default: on)",
    )


def _make_objects(out: Path, n: int) -> list:
    # the object pipeline (trimesh, CoACD) is imported by the run, not by `dexter demo --help`
    from data_prep.objects.convex import FAST_COACD
    from data_prep.objects.pipeline import make_record
    from data_prep.objects.procedural import generate_object
    from data_prep.objects.store import ObjectStore

    store = ObjectStore(out / "objects")
    records = []
    for family, seed in DEMO_OBJECTS[:n]:
        obj = generate_object(family, seed)
        if not store.is_complete(obj.object_id):
            record, _ = make_record(obj, n_points=10000, seed=seed, coacd=FAST_COACD)
            store.write(record)
        records.append((family, store.path(obj.object_id)))
    return records


def _steer_contacts(points: np.ndarray, rng, n: int = 12) -> list[tuple[str, np.ndarray]]:
    """Thumb-tip requests on the object's surface, on its sides (most extreme along random
    horizontal directions) first; the caller takes the first the model's range accepts."""
    out = []
    for _ in range(n):
        direction = rng.normal(size=3)
        direction[2] = 0.0
        direction /= np.linalg.norm(direction)
        # not the very extreme point: the 90th percentile along the direction
        proj = points @ direction
        i = int(np.argmin(np.abs(proj - np.percentile(proj, 90))))
        out.append(("rh_thdistal", points[i]))
    return out


def run(args: argparse.Namespace) -> int:
    if args.candidates < 1:
        raise ValueError(f"--candidates: must be >= 1, got {args.candidates}")
    if args.candidates > 1 and not args.refine:
        raise ValueError("--candidates: ranking scores refined grasps; drop --no-refine")
    if args.samples < 1 or args.objects < 1 or args.workers < 1:
        raise ValueError("--samples, --objects and --workers: must be >= 1")
    if args.model is not None and not args.model.exists():
        raise ValueError(f"--model: {str(args.model)!r} does not exist")
    temperature_options(args)  # checked before minutes of work
    if args.render < 0:
        raise ValueError(f"--render: must be >= 0, got {args.render}")
    if args.out.exists() and not args.out.is_dir():
        raise ValueError(f"--out: {str(args.out)!r} is a file; the report needs a folder")
    # heavy imports (torch, the model, MuJoCo) only after the arguments are checked, so that a
    # mistake is reported at once, and `dexter demo --help` stays fast
    import torch

    from data_prep.objects.store import read_meta
    from dexter_lm.cli.experiments import steered_distances
    from dexter_lm.generation import GenerationOptions, GraspObject, generate_grasps, load_model
    from dexter_lm.geometry.convex_obj import load_convex_pieces
    from dexter_lm.grasp.grasp import Grasp
    from dexter_lm.grasp.table import GraspTable, write_grasp_table
    from dexter_lm.refinement import GraspRefiner
    from eval.api import evaluate_grasps

    t_start = time.perf_counter()
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(args.seed)
    model, processor, model_dir = load_model(args.model)
    print(f"model: {model_dir}")
    objects = _make_objects(out, args.objects)
    rng = np.random.default_rng(args.seed)
    refiner = GraspRefiner(workers=args.workers) if args.refine else None
    C = args.candidates
    methods = ["model + refine", "model"] if args.refine else ["model"]
    if C > 1:
        methods.insert(0, "model + refine + rank")
    rows: dict[str, dict[str, list]] = {
        m: {k: [] for k in ("qpos", "oid", "path", "cat", "instr", "gid", "contacts")}
        for m in methods
    }
    steering: list[dict] = []
    parse = {"sequences": 0, "parsed": 0}
    t_refine = 0.0
    bar = tqdm(total=4 * len(objects), desc="generate + refine", unit="prompt")
    for family, obj_dir in objects:
        meta = read_meta(obj_dir)
        with np.load(obj_dir / "points.npz") as data:
            points = data["points"].astype(np.float64)
            normals = data["normals"].astype(np.float64) if "normals" in data else None
        pieces = load_convex_pieces(obj_dir / "convex.obj") if refiner else None
        obj = GraspObject(points, normals=normals, pieces=pieces)
        prompts = [(text, None) for text in INSTRUCTIONS[family]]
        prompts.append((INSTRUCTIONS[family][0], "point"))  # Steer-1 with a position
        prompts.append((INSTRUCTIONS[family][1], ["rh_ffdistal", "rh_thdistal"]))  # links only
        for pi, (text, contacts) in enumerate(prompts):
            options = GenerationOptions(
                num_samples=args.samples, candidates=C, refine=refiner is not None,
                **temperature_options(args), seed=args.seed + pi, keep_first=True,
            )  # fmt: skip
            res = None
            candidates = [[c] for c in _steer_contacts(points, rng)] if contacts == "point" else [
                contacts]  # fmt: skip
            for cand in candidates:
                try:
                    res = generate_grasps(model, processor, obj, text, cand, options, refiner)
                except ValueError:  # a requested point outside the model's contact range
                    continue
                contacts = cand
                break
            bar.update(1)
            if res is None:
                print(f"  {meta['object_id']}: no steering point inside the model's range")
                continue
            if pi == 2:
                link, point = contacts[0]
            drawn = [res.raw]
            if refiner is not None:
                # the `model` rows are the unrefined path (its own temperatures, the most
                # likely bins unless set), as in `dexter results` and `dexter probe`; the
                # refined rows refine samples drawn as a refined run draws them
                unrefined = options.unrefined()
                drawn.append(generate_grasps(model, processor, obj, text, contacts, unrefined).raw)
            for d, want in zip(drawn, [args.samples * C, args.samples]):
                parse["sequences"] += d.stats["sampled"]
                parse["parsed"] += d.stats["parsed"]
                if len(d.grasps) != want:
                    raise RuntimeError(f"{meta['object_id']}: {len(d.grasps)} of {want} "
                                       "samples parsed")  # fmt: skip
            tag = "free" if contacts is None else ("steer_point" if pi == 2 else "steer_links")
            raw = drawn[-1]  # without refinement C is 1 and the run's samples are unrefined
            by_method = {"model": (raw.grasps.qpos, raw.contacts)}
            if refiner is not None:
                t_refine += res.seconds["refine"]
                one = res.first if C > 1 else res.grasps
                by_method["model + refine"] = (one.grasps.qpos, one.contacts)
                if C > 1:
                    by_method["model + refine + rank"] = (res.grasps.grasps.qpos,
                                                          res.grasps.contacts)  # fmt: skip
            for method, (qpos, wrote) in by_method.items():
                r = rows[method]
                for k in range(len(qpos)):
                    r["qpos"].append(qpos[k])
                    r["oid"].append(meta["object_id"])
                    r["path"].append(str((obj_dir / "convex.obj").resolve()))
                    r["cat"].append(meta["category"])
                    r["instr"].append(text)
                    r["gid"].append(f"{meta['object_id']}/{tag}/{pi}/{k}")
                    r["contacts"].append(wrote[k])
                if tag == "steer_point":
                    # where did the steered link land? nearest point of its surface to the request
                    asked = [{"contacts": [{"link": link, "point": point}]}] * len(qpos)
                    dists = np.asarray(steered_distances(asked, qpos, 1))
                    within = float(np.mean(dists < STEER_WITHIN))
                    steering.append({"object_id": meta["object_id"], "method": method,
                                     "link": link, "point": point.tolist(),
                                     "median_dist_m": float(np.median(dists)),
                                     "within_1cm": within})  # fmt: skip
    bar.close()
    tables = {}
    for method, r in rows.items():
        tables[method] = GraspTable(
            grasps=Grasp(np.asarray(r["qpos"]).reshape(-1, POSE_DIM)),
            object_id=r["oid"],
            object_path=r["path"], object_scale=1.0, grasp_id=r["gid"], category=r["cat"],
            contacts=r["contacts"], instruction=r["instr"], source="dexter-lm",
            extra={"method": method},
        )  # fmt: skip
    main = methods[0]
    write_grasp_table(out / "grasps.parquet", tables[main])
    if refiner is not None:
        write_grasp_table(out / "grasps_raw.parquet", tables["model"])
    if C > 1:
        write_grasp_table(out / "grasps_refine.parquet", tables["model + refine"])
    t_gen = time.perf_counter() - t_start
    n = len(tables[main])
    refined = f" (refinement {t_refine:.0f} s)" if refiner is not None else ""
    print(f"generated {n} grasps in {t_gen:.0f} s{refined}; judging in MuJoCo …")
    infos = {}
    for method in methods:
        sub = "eval" if method == main else {"model": "eval_raw"}.get(method, "eval_refine")
        folder = out / sub
        infos[method] = evaluate_grasps(tables[method], "force", workers=args.workers,
                                        out_dir=folder, progress=True)  # fmt: skip
    info = infos[main]
    table = tables[main]
    records = {r["grasp_id"]: r for r in info["grasps"]} if "grasps" in info else {}
    renders = _render_best_worst(table, records, out, args.render)
    summary = {m: infos[m]["aggregate"] for m in methods}
    raw_temperatures = GenerationOptions(**temperature_options(args)).unrefined()
    _write_report(out, table, info, records, steering, parse, renders,
                  time.perf_counter() - t_start, summary, t_refine,
                  {"link_temperature": raw_temperatures.link_temperature(),
                   **raw_temperatures.numeric_temperatures()})  # fmt: skip
    for method in methods:
        agg = infos[method]["aggregate"]
        print(f"{method}: success {agg['success_rate']:.1%} of {agg['n']}")
    print(f"report: {(out / 'report.md').resolve()}")
    return 0


def _render_best_worst(table, records: dict, out: Path, k: int) -> list[dict]:
    if k <= 0 or not records:
        return []
    try:
        from dexter_lm.geometry.convex_obj import load_convex_pieces
        from eval.render import render_grasp
        from eval.scene import GraspScene, SimOptions
    except Exception:  # noqa: BLE001 - rendering is optional
        return []
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def score(i: int) -> float:
        r = records.get(table.grasp_id[i], {})
        return float(r.get("success", False)) * 10 - float(r.get("max_penetration") or 0) * 100

    order = sorted(range(len(table)), key=score)
    chosen = [("best", i) for i in order[::-1][:k]] + [("worst", i) for i in order[:k]]
    (out / "renders").mkdir(exist_ok=True)
    scenes, outs = {}, []
    for label, i in chosen:
        path = table.object_path[i]
        try:
            if path not in scenes:
                scenes[path] = GraspScene(load_convex_pieces(path), SimOptions(visual_meshes=True))
            img = render_grasp(scenes[path], table.grasps.qpos[i])
        except Exception as err:  # noqa: BLE001 - no GL here: the report says so
            return [{"error": f"{type(err).__name__}: {err}"}]
        rec = records.get(table.grasp_id[i], {})
        verdict = "held" if rec.get("success") else f"failed ({rec.get('reason')})"
        h, w = img.shape[:2]
        fig, ax = plt.subplots(figsize=(w / 100, h / 100 + 0.45), dpi=100)
        ax.imshow(img)
        ax.axis("off")
        ax.set_title(f"{table.instruction[i]}\n{table.object_id[i]}: {verdict}", fontsize=8)
        fig.tight_layout(pad=0.3)
        name = f"renders/{label}_{len(outs)}.png"
        fig.savefig(out / name)
        plt.close(fig)
        outs.append({"file": name, "label": label, "grasp_id": table.grasp_id[i],
                     "instruction": table.instruction[i], "verdict": verdict})  # fmt: skip
    return outs


def _write_report(out, table, info, records, steering, parse, renders, seconds, summary,
                  refine_seconds, raw_temperatures: dict) -> None:  # fmt: skip
    agg = info["aggregate"]
    main = next(iter(summary))
    lines = ["# dexter-lm demo", "",
             f"{agg['n']} grasps generated by the model for {len(set(table.object_id))} objects "
             "it never saw, judged in MuJoCo with the force protocol (six 1 N pushes for 2 s; "
             "held = moved < 5 cm and turned < 15° in all six).", "",
             "| method | grasps | success | penetration ok | mean max penetration | failures |",
             "|---|---|---|---|---|---|"]  # fmt: skip
    for method, a in summary.items():
        pen = a.get("max_penetration_mm")
        pen_s = "–" if pen is None or not np.isfinite(pen) else f"{pen:.1f} mm"
        ok = a.get("penetration_ok_rate")
        ok_s = "–" if ok is None else f"{ok:.0%}"
        fails = ", ".join(f"{k} {v}" for k, v in a.get("reasons", {}).items() if k != "success")
        lines.append(f"| {method} | {a['n']} | {a['success_rate']:.1%} | {ok_s} | {pen_s} | "
                     f"{fails or '–'} |")  # fmt: skip
    temps = ", ".join(f"{k.split('_')[0]} {v}" for k, v in raw_temperatures.items())
    lines += ["", f"- parse rate: {parse['parsed']}/{parse['sequences']}",
              f"- temperatures of the `model` rows: {temps}",
              f"- run time: {seconds:.0f} s"
              + (f" (of which refinement {refine_seconds:.0f} s)" if len(summary) > 1 else ""),
              "", "`model` is what the network wrote, drawn as an unrefined run draws it (its "
              "numbers the most likely bins unless a temperature was set); `model + refine` "
              "refines samples of its own draw: it fits each grasp to the "
              "contacts it wrote on the object cloud, then settles it on the object in MuJoCo "
              "(docs/refinement.md in the dexter-lm repository); `+ rank` keeps the best of "
              "several refined samples by the Q1 of its settled contacts (no simulation). The "
              "tables below are for "
              f"**{main}**.", "", "## Per object", "",
              "| object | grasps | success |", "|---|---|---|"]  # fmt: skip
    by_obj: dict[str, list[bool]] = {}
    by_prompt: dict[tuple[str, str], list[bool]] = {}
    for i, gid in enumerate(table.grasp_id):
        ok = bool(records.get(gid, {}).get("success", False))
        by_obj.setdefault(table.object_id[i], []).append(ok)
        kind = gid.split("/")[1]
        by_prompt.setdefault((table.instruction[i], kind), []).append(ok)
    for oid, oks in by_obj.items():
        lines.append(f"| {oid} | {len(oks)} | {np.mean(oks):.0%} |")
    lines += ["", "## Per instruction", "", "| instruction | prompt | grasps | success |",
              "|---|---|---|---|"]  # fmt: skip
    for (text, kind), oks in by_prompt.items():
        lines.append(f"| {text} | {kind} | {len(oks)} | {np.mean(oks):.0%} |")
    if steering:
        lines += ["", "## Steering (Steer-1: thumb tip at a requested point)", "",
                  "| object | method | median distance of the thumb to the point | within 1 cm |",
                  "|---|---|---|---|"]  # fmt: skip
        for s in steering:
            lines.append(f"| {s['object_id']} | {s['method']} | {s['median_dist_m'] * 100:.1f} cm"
                         f" | {s['within_1cm']:.0%} |")  # fmt: skip
        for method in summary:
            within = [s["within_1cm"] for s in steering if s["method"] == method]
            lines.append(f"| all | {method} | | {np.mean(within):.0%} |")
    if renders:
        lines += ["", "## Best and worst grasps", ""]
        for r in renders:
            if "error" in r:
                lines.append(f"(renders unavailable: {r['error']})")
                break
            lines.append(f"**{r['label']}** — {r['instruction']} ({r['verdict']})  ")
            lines.append(f"![{r['grasp_id']}]({r['file']})")
            lines.append("")
    lines += ["", "Evaluation details: `eval/eval_info.json`, `eval/summary.md`, plots in `eval/`."]
    (out / "report.md").write_text("\n".join(lines) + "\n")
    (out / "demo_info.json").write_text(
        json.dumps(
            {
                "aggregate": agg,
                "methods": summary,
                "steering": steering,
                "parse": parse,
                "seconds": seconds,
                "refine_seconds": refine_seconds,
                "raw_temperatures": raw_temperatures,
            },
            indent=1,
        )
    )
