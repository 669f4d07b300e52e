"""The quality probe: what a model has learned, in minutes, on fixed rows of a dataset.

Per split (default seen_val and unseen_obj):

- **teacher-forced** (``tf_rows`` rows): the reference answer in context, the model's most likely
  bin at every position or action bin of the answer (among that family's bins, as constrained
  decoding writes them). The action is decoded from the reference contacts and the predicted
  action tokens (for an anchored or solved model, the palm pose is solved from those contacts
  and the predicted tokens exactly as at generation), so the errors say how well the model
  writes a grasp given the contacts: palm translation (mm), palm rotation (deg), joints (mean
  |Δ|, rad), the contact positions it writes after the reference link tokens (mm) and, for a
  model with contact patches, the share of contacts whose patch it names right.
  For an anchored or solved model it also gives the **uncorrected solve**: the palm pose
  decoded from the reference contacts and the reference joints with the correction the model
  writes set to none (no rotation correction, no position residual). That is the floor the
  solve alone reaches; a model whose teacher-forced errors sit at it has not learned the
  correction;
- **sampled** (``rows`` rows, one sample each, the row's instruction; the links and the numeric
  tokens at the unrefined path's defaults unless given): the error of the sampled grasp to the
  nearest reference grasp of the same object, and the raw force-protocol success of that one
  sample (the unrefined path, as ``dexter generate --no-refine`` samples it), optionally also of
  one refined sample (drawn as a refined run draws it) and of the best of ``candidates``
  refined samples (ranked as a refined run ranks them; the first of them is the refined one
  then).

The rows are a fixed seeded subset, so two models, or two versions of one, are compared on the
same rows.
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from dexter_lm.dataset import load_grasp_dataset
from dexter_lm.dataset.rows import draw_rows, rows_table
from dexter_lm.generation import GenerationOptions, GraspObject, generate_grasps, load_model
from dexter_lm.geometry.convex_obj import load_convex_pieces
from dexter_lm.grasp.constants import NUMERIC_TEMPERATURE
from dexter_lm.grasp.rotation import rotation_angle_between
from dexter_lm.parallel import fork_map_bar
from dexter_lm.refinement import GraspRefiner
from eval.api import evaluate_grasps

PROBE_SPLITS = ("seen_val", "unseen_obj")


def _contacts(row) -> list[tuple[str, np.ndarray]]:
    return [(c["link"], np.asarray(c["point"], np.float64)) for c in (row["contacts"] or [])]


def teacher_forced(model, processor, rows, objects, batch: int = 16) -> tuple[dict, np.ndarray]:
    """Errors of the model's most likely answer tokens with the reference answer in context,
    and (N, 29) the grasps those tokens decode to (the reference's contacts and patches, the
    model's action bins)."""
    pos_ids = set(processor.ids.pos_bins)
    act_ids = set(processor.ids.action_bins)
    patch_ids = set(processor.ids.patches)
    pos_index = torch.tensor(list(processor.ids.pos_bins))
    act_index = torch.tensor(list(processor.ids.action_bins))
    patch_index = torch.tensor(list(processor.ids.patches), dtype=torch.long)
    t_err, r_err, j_err, c_err, patch_hit = [], [], [], [], []
    floor_t, floor_r = [], []
    decoded = []
    rng = np.random.default_rng(0)
    for start in range(0, len(rows), batch):
        chunk = rows[start : start + batch]
        examples = []
        for r in chunk:
            cloud = objects[r["object_id"]]
            contacts = _contacts(r) if processor.with_contacts else None
            ex = processor.build_example(
                cloud.points, r["instruction"], np.asarray(r["grasp"], np.float64), contacts,
                rng=rng, centre=cloud.points.astype(np.float64).mean(0), normals=cloud.normals,
            )  # fmt: skip
            examples.append(ex)
        b = processor.collate(examples)
        with torch.inference_mode():
            extra = {k: b[k] for k in ("bin_slots", "bin_values") if k in b}
            logits = model(
                input_ids=b["input_ids"],
                points=b["points"],
                attention_mask=b["attention_mask"],
                **extra,
            ).logits
        # position t predicts token t + 1; at a slot the answer fills with a position (or an
        # action) bin, the most likely bin of that family, as constrained decoding writes it
        # (an unconstrained argmax could name another kind of token there)
        pos_pick = pos_index[logits[:, :-1][..., pos_index].argmax(-1)]
        act_pick = act_index[logits[:, :-1][..., act_index].argmax(-1)]
        if patch_ids:
            patch_pick = patch_index[logits[:, :-1][..., patch_index].argmax(-1)]
        for k, (r, ex) in enumerate(zip(chunk, examples)):
            ids = list(ex["input_ids"])
            start_answer = next(i for i, lab in enumerate(ex["labels"]) if lab != -100)
            mixed = list(ids)
            pos_true, pos_pred = [], []
            for i in range(start_answer, len(ids)):
                tok = ids[i]
                if tok in act_ids:
                    mixed[i] = int(act_pick[k, i - 1])
                elif tok in pos_ids:
                    pos_true.append(tok)
                    pos_pred.append(int(pos_pick[k, i - 1]))
                elif tok in patch_ids:  # the reference patch stays in context
                    patch_hit.append(int(patch_pick[k, i - 1]) == tok)
            g = processor.decode(mixed[start_answer:], ex["centre"])
            decoded.append(g.action)
            ref = np.asarray(r["grasp"], np.float64)
            t_err.append(np.linalg.norm(g.action[:3] - ref[:3]))
            r_err.append(float(np.degrees(rotation_angle_between(g.action[3:7], ref[3:7]))))
            j_err.append(float(np.abs(g.action[7:] - ref[7:]).mean()))
            if pos_true:
                gt = processor.grasp_tokenizer
                width = gt.position_bin_width()
                lookup = {t: i for i, t in enumerate(processor.ids.pos_bins)}
                tb = np.array([lookup[t] for t in pos_true]).reshape(-1, 3)
                pb = np.array([lookup[t] for t in pos_pred]).reshape(-1, 3)
                c_err += list(np.linalg.norm((tb - pb) * width, axis=1))
        if processor.anchored is not None:
            t_f, r_f = uncorrected_errors(processor, chunk, [ex["centre"] for ex in examples])
            floor_t += t_f
            floor_r += r_f
    floor = {}
    if floor_t:
        floor = {
            "palm_translation_mm_uncorrected_median": 1e3 * float(np.median(floor_t)),
            "palm_rotation_deg_uncorrected_median": float(np.median(floor_r)),
        }
    return {
        "n": len(rows),
        "palm_translation_mm_median": 1e3 * float(np.median(t_err)),
        "palm_translation_mm_mean": 1e3 * float(np.mean(t_err)),
        "palm_rotation_deg_median": float(np.median(r_err)),
        "joints_rad_mean": float(np.mean(j_err)),
        "contact_position_mm_median": 1e3 * float(np.median(c_err)) if c_err else None,
        **({"patch_accuracy": float(np.mean(patch_hit))} if patch_hit else {}),
        **floor,
    }, np.asarray(decoded)


def uncorrected_grasps(processor, rows, centres) -> np.ndarray:
    """(N, 29) object-frame grasps of the anchored solve alone: each row's reference contacts
    (none for a model without contacts, whose answers carry none), patches and joints, in the
    frame centred on ``centres`` (the examples' own), the written correction set to none."""
    enc = processor.anchored
    actions = np.asarray([r["grasp"] for r in rows], np.float64)
    actions[:, :3] -= np.asarray(centres)
    contacts = [
        [(link, p - c) for link, p in (_contacts(r) if processor.with_contacts else [])]
        for r, c in zip(rows, centres)
    ]
    patches = enc.patch_labels(actions, contacts) if enc.patches is not None else None
    solved = enc.decode(
        enc.without_correction(enc.encode(actions, contacts, patches)), contacts, patches
    )
    solved[:, :3] += np.asarray(centres)
    return solved


def uncorrected_errors(processor, rows, centres) -> tuple[list[float], list[float]]:
    """Palm translation (m) and rotation (deg) errors of :func:`uncorrected_grasps`."""
    solved = uncorrected_grasps(processor, rows, centres)
    actions = np.asarray([r["grasp"] for r in rows], np.float64)
    t = np.linalg.norm(solved[:, :3] - actions[:, :3], axis=1)
    r = np.degrees(rotation_angle_between(solved[:, 3:7], actions[:, 3:7]))
    return [float(x) for x in t], [float(x) for x in r]


def _nearest_errors(qpos: np.ndarray, refs: np.ndarray) -> tuple[float, float, float]:
    """Translation (m), rotation (deg), joints (rad) to the nearest reference (by translation
    plus rotation, 1 cm ~ 10 degrees)."""
    dt = np.linalg.norm(refs[:, :3] - qpos[:3], axis=1)
    dr = np.degrees(rotation_angle_between(np.repeat(qpos[None, 3:7], len(refs), 0), refs[:, 3:7]))
    k = int(np.argmin(dt / 0.01 + dr / 10.0))
    return float(dt[k]), float(dr[k]), float(np.abs(refs[k, 7:] - qpos[7:]).mean())


def raw_options(
    seed: int,
    action_temperature: float | None = NUMERIC_TEMPERATURE,
    position_temperature: float | None = NUMERIC_TEMPERATURE,
    temperature: float | None = None,
) -> GenerationOptions:
    """One unrefined sample, at the given link and numeric temperatures (their unrefined
    defaults when None)."""
    return GenerationOptions(num_samples=1, refine=False, seed=seed, temperature=temperature,
                             action_temperature=action_temperature,
                             position_temperature=position_temperature)  # fmt: skip


def sampled(
    model, processor, rows, objects, references, out: Path, workers: int, refine: bool,
    seed: int = 0, action_temperature: float | None = NUMERIC_TEMPERATURE,
    position_temperature: float | None = NUMERIC_TEMPERATURE, samples: int = 1,
    temperature: float | None = None, candidates: int = 1,
) -> dict:  # fmt: skip
    """``samples`` raw samples per row (one refined): errors to the nearest reference grasp of
    its object; force success raw (the share of every row's samples) and refined; with
    ``candidates`` > 1 also ranked (the best of that many refined samples by the Q1 of its
    settled contacts, as ``dexter generate --candidates`` keeps it); the refined figure is then
    the first candidate of each group (the sample a one-sample run draws)."""
    refiner = GraspRefiner() if refine else None
    cache: dict[str, GraspObject] = {}
    for r in rows:  # built once here, so that forked workers inherit them
        oid = r["object_id"]
        if oid not in cache:
            c = objects[oid]
            cache[oid] = GraspObject(c.points, c.normals, load_convex_pieces(c.mesh_path, c.scale))
            if refine:
                cache[oid].proximity  # noqa: B018 (builds and keeps it)

    def one(i: int):
        r = rows[i]
        oid = r["object_id"]
        # the raw column is the unrefined path (its own numeric temperatures); the refined one
        # refines samples drawn as a refined run draws them
        opts = raw_options(seed + i, action_temperature, position_temperature, temperature)
        res = generate_grasps(model, processor, cache[oid], r["instruction"], None,
                              replace(opts, num_samples=samples))  # fmt: skip
        refined = ranked = None
        if refine:
            ranking = candidates > 1
            got = generate_grasps(model, processor, cache[oid], r["instruction"], None,
                                  replace(opts, refine=True, candidates=candidates,
                                          keep_first=ranking), refiner)  # fmt: skip
            # the first candidate of a ranked group: the sample a one-sample run draws, refined
            # in one batch with its group (the chaotic fit makes its pose differ by rounding)
            refined = (got.first if ranking else got.grasps).grasps.qpos[0]
            ranked = got.grasps.grasps.qpos[0] if ranking else None
        raw = res.raw
        return raw.grasps.qpos, refined, raw.stats["parsed"], raw.stats["sampled"], ranked

    # every row has its own seed, so the rows may be shared out over forked workers; a few
    # rows at a time, so that the bar moves
    bar = tqdm(total=len(rows), desc=f"{out.name}: sample", unit="row")
    done = fork_map_bar(one, len(rows), workers, "probe worker", bar, per_worker=2)
    bar.close()
    # every row's samples, row by row (a row whose samples did not all parse has fewer)
    raw_rows = [i for i, d in enumerate(done) for _ in range(len(d[0]))]
    raw_q = [q for d in done for q in d[0]]
    ref_q = [d[1] for d in done]
    parsed = sum(d[2] for d in done)
    sampled_n = sum(d[3] for d in done)
    errs = [_nearest_errors(q, references[rows[i]["object_id"]]) for q, i in zip(raw_q, raw_rows)]
    errs = np.asarray(errs)
    out_stats = {
        "n": len(rows),
        "samples": samples,
        **({"candidates": candidates} if refine else {}),
        "parse_rate": parsed / max(sampled_n, 1),
        "nearest_translation_mm_median": 1e3 * float(np.median(errs[:, 0])),
        "nearest_rotation_deg_median": float(np.median(errs[:, 1])),
        "nearest_joints_rad_mean": float(np.mean(errs[:, 2])),
    }
    variants = [("raw", raw_q, raw_rows)]
    if refine:
        variants.append(("refined", ref_q, list(range(len(rows)))))
        if candidates > 1:
            variants.append(("ranked", [d[4] for d in done], list(range(len(rows)))))
    if processor.anchored is not None and processor.with_contacts:
        # the layout's ceiling: each row's own answer decoded with no correction, what a model
        # that wrote the reference's contacts, patches and joints would get without any
        centres = [objects[r["object_id"]].points.astype(np.float64).mean(0) for r in rows]
        alone = list(uncorrected_grasps(processor, rows, centres))
        variants.append(("uncorrected", alone, list(range(len(rows)))))
    for name, qs, at in variants:
        a = judge(qs, [rows[i] for i in at], objects, out / name, workers)
        out_stats[f"success_{name}"] = a["success_rate"]
        out_stats[f"reasons_{name}"] = a.get("reasons")
        out_stats[f"contact_distance_mm_{name}"] = a.get("contact_distance_mm")
        out_stats[f"max_penetration_mm_{name}"] = a.get("max_penetration_mm")
    return out_stats


def judge(qs, rows, objects, out: Path, workers: int) -> dict:
    """The force protocol's aggregate for grasps ``qs``, ``rows[i]``'s object each; judged
    grasps under ``out``. Rows that appear more than once (several samples of a row) are told
    apart by their index; one grasp per row keeps the row's grasp_id."""
    ids = [r["grasp_id"] for r in rows]
    if len(set(ids)) < len(ids):
        ids = [f"{g}/s{k}" for k, g in enumerate(ids)]
    table = rows_table(rows, qs, objects, "dexter-lm", grasp_ids=ids)
    info = evaluate_grasps(table, "force", workers=workers, out_dir=out, progress=True,
                           metrics=["penetration", "contact"])  # fmt: skip
    return info["aggregate"]


def run_probe(
    model_path: Path | None,
    data_dir: Path,
    out: Path,
    *,
    splits=PROBE_SPLITS,
    rows: int = 24,
    tf_rows: int = 64,
    workers: int = 2,
    refine: bool = False,
    seed: int = 0,
    action_temperature: float | None = NUMERIC_TEMPERATURE,
    position_temperature: float | None = NUMERIC_TEMPERATURE,
    samples: int = 1,
    temperature: float | None = None,
    candidates: int = 1,
) -> dict:
    if candidates > 1 and not refine:
        raise ValueError("candidates: ranking scores refined grasps; give --refine as well")
    t0 = time.perf_counter()
    model, processor, model_dir = load_model(model_path)
    data, objects = load_grasp_dataset(data_dir)
    # the raw column's temperatures, as the unrefined path resolves them
    raw = raw_options(seed, action_temperature, position_temperature, temperature)
    result: dict = {"model": str(model_dir), "splits": {}, "temperature": raw.link_temperature(),
                    **raw.numeric_temperatures()}  # fmt: skip
    for split in splits:
        if split not in data or len(data[split]) == 0:
            raise ValueError(f"--splits: {split!r} is not a non-empty split of {data_dir}")
        ds = data[split]
        references: dict[str, np.ndarray] = {}
        for oid, g in zip(ds["object_id"], ds["grasp"]):
            references.setdefault(oid, []).append(g)
        references = {k: np.asarray(v, np.float64) for k, v in references.items()}
        tf_rows_of = draw_rows(ds, tf_rows, seed)
        tf, tf_q = teacher_forced(model, processor, tf_rows_of, objects)
        # the teacher-forced answers judged too: how often the model's own action tokens hold
        # when the contacts (and patches) are the reference's
        held = judge(tf_q, tf_rows_of, objects, out / split / "teacher_forced", workers)
        tf["success"] = held["success_rate"]
        tf["reasons"] = held.get("reasons")
        smp = sampled(model, processor, draw_rows(ds, rows, seed), objects, references,
                      out / split, workers, refine, seed, action_temperature,
                      position_temperature, samples, temperature, candidates)  # fmt: skip
        result["splits"][split] = {"teacher_forced": tf, "sampled": smp}
        print(f"{split}: teacher-forced {tf}\n{split}: sampled {smp}", flush=True)
    result["seconds"] = time.perf_counter() - t0
    return result
