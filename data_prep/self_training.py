"""Self-training data: a trained model's own grasps on training rows, judged in simulation.

The model is sampled raw (no refinement: nothing looks at the object's surface) on a seeded
draw of training rows, every sample is judged with the force protocol, and each sample that
holds becomes a training row of its own: the grasp as decoded, its contacts annotated from
MuJoCo as the data engine annotates every grasp, the instruction it was prompted with. A
dataset with these rows added to its train split (``repeat`` times each) fine-tunes the model
(``dexter train ... train.init_from=MODEL``). This is filtered behaviour cloning on the
model's own distribution (expert iteration): the data engine's grasps show what holds, the
model's own holding grasps show which of the answers it actually writes hold, so its mass
moves onto those.

Nothing of the held-out splits is read: rows come from the train split only (not from rows an
earlier round added, so a second round draws from the same prompts), and the new rows go
into it. A sample carries no grasp type (its type is not the reference row's), so a
type prompt never names one for it.

Every prompt with samples that held and samples that did not also gives judged pairs: each
holding sample beside one that failed, both as the exact token ids the model wrote. They are
written to the dataset's ``preferences/`` for preference fine-tuning (DPO,
:mod:`dexter_lm.training.preference`), which uses the failures that filtered cloning drops.

A share of the prompts (``gripper_share``) asks instead for a grasp where a parallel gripper
would hold: the row's own grasp converted to a gripper pose (two-point opposition,
:mod:`dexter_lm.grasp.opposition`), its type's opposing links steered to the jaws' contacts,
as ``dexter generate --gripper`` does. Unprompted answers alone never show the model what holds
when its contacts are pinned where a user put them. Such a sample counts as held only when it
holds *and* its own opposition is where the gripper's is (closing axis and centre within
``WITHIN_ANGLE_DEG`` and ``WITHIN_CENTRE_CM`` of the gripper's, as ``dexter taxonomy`` counts
*within*): what was asked for is part of the verdict. Its pair's prompt carries the type's
sentence when the model was trained with types in its prompts; the steered contacts are the
answer's first tokens, alike in both answers of a pair.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from data_prep.contacts import annotate_grasps
from data_prep.dataset.build import replace_dir
from dexter_lm.dataset.load import dataset_layout, load_grasp_dataset
from dexter_lm.dataset.rows import check_row_objects, draw_rows, rows_table
from dexter_lm.dataset.schema import PREFERENCE_FEATURES
from dexter_lm.generation import GraspObject, generate_grasps
from dexter_lm.generation.pipeline import GenerationOptions
from dexter_lm.geometry.convex_obj import load_convex_pieces
from dexter_lm.grasp.constants import NUMERIC_TEMPERATURE
from dexter_lm.grasp.grasp import Grasp
from dexter_lm.grasp.layouts import from_layout, get_layout
from dexter_lm.grasp.opposition import (
    WITHIN_ANGLE_DEG,
    WITHIN_CENTRE_CM,
    GripperPose,
    convert_table,
    gripper_agreement,
    gripper_steering,
)
from dexter_lm.grasp.taxonomy import with_grasp_type
from dexter_lm.io.atomic import atomic_write_text
from dexter_lm.parallel import fork_map_bar
from dexter_lm.training.preference import PREFERENCES, token_fingerprint
from eval.api import evaluate_grasps
from eval.protocols import ProtocolConfig

SOURCE = "self"  # the ``source`` of every self-training row
INFO_KEY = "self_training"  # meta/info.json: how the rows were made
# the link tokens' temperature of the raw samples (the numeric ones are greedy, as in every raw
# answer): the model's full spread of contact sets, so that a prompt's samples differ
SAMPLE_TEMPERATURE = 1.0


@dataclass
class SelfSamples:
    """The judged samples: ``rows`` the holding ones as dataset rows, ``judged`` and ``held``
    the counts, ``rows_with_hold`` how many prompts got at least one."""

    rows: list[dict]
    pairs: list[dict]  # PREFERENCE_FEATURES rows
    judged: int
    held: int
    prompts: int
    rows_with_hold: int
    seconds: dict[str, float]
    gripper_prompts: int = 0  # of ``prompts``, those asked for a gripper's grasp
    gripper_judged: int = 0
    gripper_held: int = 0  # held, whether or not where the gripper is
    gripper_within: int = 0  # held and where the gripper is: counted in ``held``


def _level(row: dict) -> int:
    levels = list(row.get("instruction_levels") or [])
    texts = list(row.get("instructions") or [])
    if row["instruction"] in texts and len(levels) == len(texts):
        return int(levels[texts.index(row["instruction"])])
    return 0


def gripper_prompts(
    drawn: list[dict], objects: dict, share: float, seed: int, layout: str = "dexter29"
) -> dict[int, tuple[GripperPose, str, list]]:
    """A seeded ``share`` of the drawn rows whose own grasp converts to a gripper pose (it has
    a grasp type the templates know, and the contacts of its opposition): row index → (the
    pose, the row's type, the steering contacts it asks for). The share is of all drawn rows,
    at most the rows that convert. ``layout``: the rows' grasp layout (the dataset's)."""
    if share <= 0:
        return {}
    typed = [i for i, r in enumerate(drawn) if r.get("grasp_type")]
    if not typed:
        return {}
    rows = [drawn[i] for i in typed]
    qpos = from_layout(np.asarray([r["grasp"] for r in rows], np.float64), layout).qpos
    conversions = dict(zip(typed, convert_table(rows_table(rows, qpos, objects, SOURCE))))
    out = {}
    for i in typed:
        c = conversions[i]
        if not c.ok:
            continue
        t = drawn[i]["grasp_type"]
        try:
            steer = gripper_steering(c.gripper, objects[drawn[i]["object_id"]].points, t)
        except ValueError:  # its closing line misses this cloud: nothing to steer to
            continue
        out[i] = (c.gripper, t, steer)
    want = min(len(out), int(round(share * len(drawn))))
    keys = sorted(out)
    pick = np.random.default_rng([seed, 5]).permutation(len(keys))[:want]
    return {keys[k]: out[keys[k]] for k in sorted(pick)}


def self_samples(
    model,
    processor,
    data_dir: str | Path,
    work_dir: str | Path,
    *,
    rows: int = 800,
    samples: int = 8,
    seed: int = 0,
    workers: int = 2,
    gripper_share: float = 0.0,
    type_phrase: bool = False,
    progress: bool = True,
    log: Callable[[str], None] = print,
) -> SelfSamples:
    """Sample ``samples`` raw grasps on each of ``rows`` training rows of ``data_dir`` (over
    ``workers`` forked processes: the same samples as one), judge them (force protocol, on
    ``workers`` processes; its verdicts are resumed from ``work_dir/judge`` after a kill), and
    return the holding ones as rows of the dataset schema. ``gripper_share`` of the rows are
    prompted with their own grasp's gripper pose (module docstring), with the type's sentence
    in the prompt when ``type_phrase``."""
    splits, objects = load_grasp_dataset(data_dir)
    train = splits["train"] if hasattr(splits, "keys") else splits
    if "source" in train.column_names:  # a grown dataset: prompts of its own rows only once
        import datasets

        datasets.disable_progress_bars()  # a bar for a filter of a few thousand rows is noise
        train = train.filter(lambda s: s != SOURCE, input_columns="source")
    drawn = draw_rows(train, rows, seed)
    check_row_objects(drawn, objects, f"{data_dir}: train ")  # before any work
    # every object's scene before any work, so that forked workers inherit them
    pieces = {o: load_convex_pieces(objects[o].mesh_path, objects[o].scale)
              for o in sorted({r["object_id"] for r in drawn})}  # fmt: skip
    scenes = {o: GraspObject(objects[o].points, objects[o].normals, p) for o, p in pieces.items()}
    layout = dataset_layout(data_dir)  # rows are stored in the dataset's own layout
    grippers = gripper_prompts(drawn, objects, gripper_share, seed, layout)
    if grippers:
        log(f"{len(grippers)} of {len(drawn)} prompts ask for a gripper's grasp")

    def prompt(i: int) -> str:
        r = drawn[i]
        typed = type_phrase and i in grippers
        return with_grasp_type(r["instruction"], grippers[i][1]) if typed else r["instruction"]

    def one(i: int) -> tuple[np.ndarray, list[list[int]]]:
        r = drawn[i]
        # each prompt has its own seed, so which worker samples it changes nothing
        row_seed = int(np.random.SeedSequence([seed, i]).generate_state(1)[0])
        # the links at SAMPLE_TEMPERATURE, not generation's cooler default: a prompt's samples
        # must differ, to give pairs and varied rows
        options = GenerationOptions(num_samples=samples, refine=False, seed=row_seed,
                                    temperature=SAMPLE_TEMPERATURE,
                                    action_temperature=NUMERIC_TEMPERATURE,
                                    position_temperature=NUMERIC_TEMPERATURE)  # fmt: skip
        res = generate_grasps(model, processor, scenes[r["object_id"]], prompt(i),
                              grippers[i][2] if i in grippers else None, options).raw  # fmt: skip
        return res.grasps.qpos, res.token_ids

    t0 = time.perf_counter()
    bar = tqdm(total=len(drawn), desc="sample", unit="prompt", disable=not progress)
    sampled = fork_map_bar(one, len(drawn), workers, "prep self sampling worker", bar, 4)
    qpos = [g for q, _ in sampled for g in q]
    answers = [a for _, ids in sampled for a in ids]
    at = [i for i, (q, _) in enumerate(sampled) for _ in range(len(q))]
    bar.close()
    t_sample = time.perf_counter() - t0
    # a gripper-prompted sample's id says so ("g"), for whoever reads the verdicts
    ids = [f"{drawn[i]['grasp_id']}/self{seed}{'g' * (i in grippers)}-{j}"
           for j, i in enumerate(at)]  # fmt: skip
    # no grasp type: a sample's type is not its prompt row's
    table = rows_table([drawn[i] for i in at], np.asarray(qpos), objects, SOURCE,
                       grasp_types=[None] * len(at), grasp_ids=ids)  # fmt: skip
    t1 = time.perf_counter()
    log(f"judging {len(ids)} samples of {len(drawn)} prompts (force protocol, {workers} workers)")
    # ending a load direction once the drop is certain changes no verdict and makes the
    # (mostly failing) samples cheap to judge
    info = evaluate_grasps(table, "force", workers=workers, out_dir=Path(work_dir) / "judge",
                           progress=progress, metrics=["penetration"],
                           config=ProtocolConfig("force", stop_when_dropped=True))  # fmt: skip
    t_judge = time.perf_counter() - t1
    verdict = {g["grasp_id"]: bool(g.get("success")) for g in info["grasps"]}
    prompted = [j for j, i in enumerate(at) if i in grippers]
    gripper_held = sum(verdict.get(ids[j], False) for j in prompted)
    if prompted:  # held, and where the gripper is: the verdict of what was asked for
        back = convert_table(rows_table([drawn[at[j]] for j in prompted],
                                        np.asarray(qpos)[prompted], objects, SOURCE,
                                        grasp_types=[grippers[at[j]][1] for j in prompted],
                                        grasp_ids=[ids[j] for j in prompted]))  # fmt: skip
        for j, conv in zip(prompted, back):
            agree = gripper_agreement(grippers[at[j]][0], conv, WITHIN_ANGLE_DEG,
                                      WITHIN_CENTRE_CM)  # fmt: skip
            verdict[ids[j]] = verdict.get(ids[j], False) and agree["within"]
    held = [j for j, gid in enumerate(ids) if verdict.get(gid)]
    t2 = time.perf_counter()
    encoded = get_layout(layout).encode(Grasp(np.asarray(qpos)[held])) if held else []
    out = []
    for n, j in enumerate(held):
        r = drawn[at[j]]
        gc = annotate_grasps(np.asarray(qpos[j])[None], pieces[r["object_id"]])[0]
        out.append({
            "grasp_id": ids[j], "object_id": r["object_id"],
            "base_object_id": r.get("base_object_id") or r["object_id"],
            "category": r.get("category") or "", "scale": float(r.get("scale") or 1.0),
            "layout": layout, "grasp": [float(x) for x in encoded[n]],
            "pregrasp": [], "squeeze": [],
            "contacts": [{"link": k, "point": [float(x) for x in p]} for k, p in gc.contacts],
            "contact_points": [{"link": k, "points": gc.points[k].tolist()} for k in gc.links],
            "parts_touched": [], "grasp_type": None,
            "instruction": r["instruction"], "instructions": [r["instruction"]],
            "instruction_levels": [_level(r)], "source": SOURCE,
        })  # fmt: skip
    t_annotate = time.perf_counter() - t2
    prompts = [prompt(i) for i in range(len(drawn))]
    pairs = judged_pairs(drawn, at, ids, answers, verdict, token_fingerprint(processor), prompts)
    return SelfSamples(
        rows=out, pairs=pairs, judged=len(ids), held=len(held), prompts=len(drawn),
        rows_with_hold=len({at[j] for j in held}),
        seconds={"sample": t_sample, "judge": t_judge, "annotate": t_annotate},
        gripper_prompts=len(grippers), gripper_judged=len(prompted), gripper_held=gripper_held,
        gripper_within=sum(verdict.get(ids[j], False) for j in prompted),
    )  # fmt: skip


def judged_pairs(
    drawn: list[dict],
    at: list[int],
    ids: list[str],
    answers: list[list[int]],
    verdict: dict[str, bool],
    fingerprint: str,
    prompts: list[str] | None = None,
) -> list[dict]:
    """Per prompt, each sample that held paired with one that did not (the failed ones in
    turn, reused when fewer), in sample order; a prompt with no hold or no failure gives none.
    ``prompts`` are the instructions the rows were sampled with (default: their own)."""
    by_prompt: dict[int, tuple[list[int], list[int]]] = {}
    for j, i in enumerate(at):
        held, failed = by_prompt.setdefault(i, ([], []))
        (held if verdict.get(ids[j]) else failed).append(j)
    pairs = []
    for i in sorted(by_prompt):
        held, failed = by_prompt[i]
        for k, w in enumerate(held if failed else []):
            lose = failed[k % len(failed)]
            r = drawn[i]
            text = r["instruction"] if prompts is None else prompts[i]
            pairs.append({"object_id": r["object_id"], "instruction": text,
                          "chosen": list(answers[w]), "rejected": list(answers[lose]),
                          "chosen_id": ids[w], "rejected_id": ids[lose],
                          "fingerprint": fingerprint})  # fmt: skip
    return pairs


def write_self_dataset(
    data_dir: str | Path, out: str | Path, found: SelfSamples, repeat: int, record: dict
) -> int:
    """``data_dir``'s dataset with ``found.rows`` added to its train split ``repeat`` times
    each, written to ``out`` (whole or not at all); returns the new train split's size."""
    import datasets

    from dexter_lm.dataset.schema import GRASP_FEATURES

    datasets.disable_progress_bars()  # one bar per split saved says nothing to a user
    src, out = Path(data_dir), Path(out)
    splits = datasets.load_from_disk(str(src / "grasps"))
    if not hasattr(splits, "keys"):
        splits = datasets.DatasetDict({"train": splits})
    train = splits["train"]
    if found.rows:  # (from_list of no rows has no columns to concatenate)
        extra = datasets.Dataset.from_list(found.rows, features=GRASP_FEATURES)
        extra = extra.cast(train.features)
        train = datasets.concatenate_datasets([train] + [extra] * repeat)
    # an empty split saved by datasets does not load back: it is left out
    kept = {k: v for k, v in splits.items() if k != "train" and len(v)}
    tmp = out.with_name(f".{out.name}.tmp{os.getpid()}")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    try:
        datasets.DatasetDict({"train": train, **kept}).save_to_disk(str(tmp / "grasps"))
        if found.pairs:  # this round's pairs only: they are its model's token ids
            pairs = datasets.Dataset.from_list(found.pairs, features=PREFERENCE_FEATURES)
            pairs.save_to_disk(str(tmp / PREFERENCES))
        shutil.copytree(src / "objects", tmp / "objects")
        shutil.copytree(src / "meta", tmp / "meta")
        if (src / "tokenizer").is_dir():
            shutil.copytree(src / "tokenizer", tmp / "tokenizer")
        info_path = tmp / "meta" / "info.json"
        info = json.loads(info_path.read_text(encoding="utf-8"))
        info["splits"] = {"train": len(train), **{k: len(v) for k, v in kept.items()}}
        info["num_grasps"] = int(sum(info["splits"].values()))
        info["sources"] = dict(info.get("sources") or {})
        info["sources"][SOURCE] = info["sources"].get(SOURCE, 0) + len(found.rows) * repeat
        info[INFO_KEY] = list(info.get(INFO_KEY) or []) + [record]
        atomic_write_text(info_path, json.dumps(info, indent=2, sort_keys=True))
        card = src / "README.md"
        text = card.read_text(encoding="utf-8") if card.is_file() else ""
        text += (
            f"\n## Self-training rows\n\n{len(found.rows)} grasps of the model "
            f"`{record['model']}`, each judged to hold (force protocol) on a training prompt "
            f"({found.judged} raw samples of {found.prompts} prompts), added to `train` "
            f"{repeat} times each (source `{SOURCE}`; `meta/info.json`, `{INFO_KEY}`).\n"
        )
        if found.pairs:
            text += (
                f"\n`preferences/` holds {len(found.pairs)} judged pairs of that model's own "
                "answers to one prompt (one held, one did not), as its token ids, for "
                "preference fine-tuning (`train.preference_weight`).\n"
            )
        atomic_write_text(tmp / "README.md", text)
        replace_dir(tmp, out)  # a non-dataset folder at out is refused, not replaced
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    return len(train)
