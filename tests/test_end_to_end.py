"""The whole system at tiny scale, as a user runs it: recipe → train → demo → results.

Each stage is one module-scoped fixture (it runs once, the next stage builds on it) and one
test of its own, so a failure names the stage that broke: a stage that fails makes its own test
fail and every later stage's test error in setup, naming the fixture.
"""

from __future__ import annotations

import contextlib
import io
import json
import re
from pathlib import Path

import numpy as np
import pytest
import trimesh

from data_prep.dataset import load_grasp_dataset
from dexter_lm.cli import main
from dexter_lm.cli.experiments import (
    _summary,
    headline_table,
    hidden_point_removal,
    partial_noisy_cloud,
    results_markdown,
    results_page,
    retrieval,
    type_fidelity_by_type,
)
from dexter_lm.geometry.convex_obj import load_convex_pieces
from dexter_lm.hand.contact import HandObjectProximity
from dexter_lm.refinement import GraspRefiner

REPO = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.usefixtures("one_torch_thread")

# what the seeded tiny run yields (configs/data_tiny.yaml, configs/tiny.yaml, seed 0)
SYNTH_VALIDATED = 7
# method → force-protocol success of the demo's 8 grasps: a model trained for six steps places
# no grasp that holds; refinement, which sees the object, makes one of them hold
DEMO_SUCCESS = {"model": 0.0, "model + refine": 0.125, "model + refine + rank": 0.125}
RESULTS_METHODS = {
    "model", "model + refine", "model + refine + rank", "w/o ER", "w/o ER + refine",
    "w/o ER + refine + rank", "retrieval", "retrieval + rank", "retrieval + refine",
    "retrieval + refine + rank", "dataset",
}  # fmt: skip


@pytest.fixture(scope="module")
def data(tmp_path_factory, one_torch_thread) -> Path:
    """Stage 1: the tiny data recipe (objects, synthesis, dataset build)."""
    out = tmp_path_factory.mktemp("e2e") / "data"
    recipe = str(REPO / "configs" / "data_tiny.yaml")
    assert main(["prep", "recipe", recipe, "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def run(data, tmp_path_factory) -> Path:
    """Stage 2: a tiny model trained on that dataset."""
    out = tmp_path_factory.mktemp("e2e") / "run"
    tiny = str(REPO / "configs" / "tiny.yaml")
    assert main(["train", "--config", tiny, "--data", str(data / "dataset"),
                 "--output-dir", str(out), "--no-progress"]) == 0  # fmt: skip
    return out


@pytest.fixture(scope="module")
def demo(run, tmp_path_factory) -> tuple[Path, str]:
    """Stage 3: the demo with that model (its report folder and what it printed)."""
    out = tmp_path_factory.mktemp("e2e") / "demo"
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        rc = main(["demo", "--model", str(run), "--out", str(out), "--objects", "1",
                   "--samples", "2", "--render", "1", "--workers", "1",
                   "--candidates", "2"])  # fmt: skip
    assert rc == 0
    return out, printed.getvalue()


@pytest.fixture(scope="module")
def results(data, run, tmp_path_factory) -> tuple[Path, str]:
    """Stage 4: the results tables, the model standing in for its own w/o-ER ablation (the
    folder, and its progress bar's output)."""
    out = tmp_path_factory.mktemp("e2e") / "results"
    progress = io.StringIO()
    with contextlib.redirect_stderr(progress):
        rc = main(["results", "--data", str(data / "dataset"), "--model", str(run), "--woer",
                   str(run), "--out", str(out), "--per-split", "2", "--gravity-per-split", "1",
                   "--steer-rows", "1", "--robust-rows", "1", "--workers", "1",
                   "--candidates", "2"])  # fmt: skip
    assert rc == 0
    return out, progress.getvalue()


@pytest.mark.slow
def test_recipe_builds_a_dataset_of_grasps_that_passed_the_simulator(data):
    info = json.loads((data / "dataset" / "meta" / "info.json").read_text())
    assert info["layout"] == "dexter29"
    synth = json.loads((data / "synth" / "synth_report.json").read_text())
    assert synth["validated"] == SYNTH_VALIDATED, synth
    assert info["num_grasps"] == synth["validated"]


@pytest.mark.slow
def test_training_writes_a_checkpoint_and_finite_losses(run):
    log = [json.loads(line) for line in (run / "train_log.jsonl").read_text().splitlines()]
    losses = [r["loss"] for r in log if "loss" in r]
    assert len(losses) == 6 and all(np.isfinite(losses))  # configs/tiny.yaml: 6 steps
    assert (run / "checkpoints" / "last" / "pretrained_model" / "config.json").is_file()


@pytest.mark.slow
def test_demo_judges_every_grasp_and_writes_its_report(demo):
    out, printed = demo
    assert f"report: {(out / 'report.md').resolve()}" in printed
    report = (out / "report.md").read_text()
    # 4 prompts × 2 grasps × 2 candidates sampled for refinement, and the 4 × 2 unrefined
    # grasps of the `model` rows drawn apart from them: every one counted
    assert "| success |" in report and "parse rate: 24/24" in report
    info = json.loads((out / "demo_info.json").read_text())
    # the unrefined rows decode their numbers greedily and their links at 0.5, as every
    # unrefined answer does
    assert info["raw_temperatures"] == {"link_temperature": 0.5, "action_temperature": 0.0,
                                        "position_temperature": 0.0}  # fmt: skip
    assert "temperatures of the `model` rows: link 0.5, action 0.0, position 0.0" in report
    methods = {"model", "model + refine", "model + refine + rank"}
    assert set(info["methods"]) == methods
    # the seeded figures are the same on a rerun on one machine, but move by a grasp between
    # CPU types (the tiny model's training rounds differently: on an AMD EPYC the ranked row
    # held 0 of 8 where the machine it was pinned on held 1), so the pin has that slack
    got = {m: a["success_rate"] for m, a in info["methods"].items()}
    assert got.keys() == DEMO_SUCCESS.keys()
    assert all(abs(got[m] - DEMO_SUCCESS[m]) <= 1 / 8 + 1e-9 for m in got), got
    assert all(f"| {m} | 8 |" in report for m in methods)
    assert {s["method"] for s in info["steering"]} == methods
    for sub, method in (("eval", "model + refine + rank"), ("eval_refine", "model + refine"),
                        ("eval_raw", "model")):  # fmt: skip
        verdicts = json.loads((out / sub / "eval_info.json").read_text())["grasps"]
        assert len(verdicts) == 8
        # the report's rate is the share of the verdicts that held
        assert sum(v["success"] for v in verdicts) / 8 == info["methods"][method]["success_rate"]


@pytest.mark.slow
def test_results_tables_cover_every_method(results):
    results, progress = results
    res = json.loads((results / "results.json").read_text())
    for split in res["methods"].values():
        assert set(split) == RESULTS_METHODS
        assert split["dataset"]["chamfer_cm"] == pytest.approx(0.0, abs=1e-9)  # its own reference
        # a parse rate counts every sampled sequence, the unranked candidates included
        assert split["model + refine + rank"]["parse_rate"] == 1.0
    assert "steer_0" in res["steering"] and "partial_noisy" in res["robustness"]
    assert "steer_1+refine" in res["steering"] and "full+refine" in res["robustness"]
    assert "**Steering**" in (results / "results.md").read_text()
    assert res["raw_numeric_temperature"] == 0.0 and res["action_temperature"] is None
    assert res["temperature"] is None and res["raw_link_temperature"] == 0.5
    assert res["link_temperature"] == 0.5
    page = results_page(res)
    assert "link tokens at temperature 0.5 in the unrefined rows, 0.5 in the refined ones" in page
    assert "action bins 0 in the unrefined rows, 0.5 in the refined ones" in page
    # a run recorded before the link temperature could be left unset: the one it sampled at
    old = {k: v for k, v in res.items() if k not in ("raw_link_temperature", "link_temperature")}
    page = results_page({**old, "temperature": 1.0})
    assert "link tokens at temperature 1.0 (action bins 0 in the unrefined rows, 1 in" in page
    for split in res["methods"].values():  # the tiny dataset's rows all have a known type
        for s in split.values():
            assert 0.0 <= s["type_fidelity"] <= 1.0 and s["type_fidelity_by_type"]["untyped"] == 0
    table = "**Type fidelity by grasp type** (model + refine + rank;"
    assert table in (results / "results.md").read_text()
    # the progress bar planned exactly the steps that ran: it ends at its total
    done = re.findall(r"results: 100%.*?\| (\d+)/(\d+)", progress)
    assert done and done[-1][0] == done[-1][1], progress[-300:]


@pytest.fixture(scope="module")
def ball_train(data, tmp_path_factory) -> Path:
    """The tiny recipe's ball rows as the train split: the shipped model holds some of its raw
    grasps of the ball (of the cylinder, the recipe's one train row, none at these seeds)."""
    import shutil

    import datasets

    src = tmp_path_factory.mktemp("ball") / "ball"
    splits = datasets.load_from_disk(str(data / "dataset" / "grasps"))
    datasets.DatasetDict({"train": splits["unseen_obj"], "seen_val": splits["train"]}
                         ).save_to_disk(str(src / "grasps"))  # fmt: skip
    for sub in ("objects", "meta"):
        shutil.copytree(data / "dataset" / sub, src / sub)
    return src


@pytest.mark.slow
def test_self_training_rows_are_the_models_own_grasps_that_hold(ball_train, tmp_path, capsys):
    import datasets

    from eval.api import evaluate_grasps
    from eval.protocols import ProtocolConfig

    src = ball_train
    out = tmp_path / "self"
    args = ["prep", "self", "--data", str(src), "--out", str(out), "--rows", "4",
            "--samples", "8", "--repeat", "2", "--seed", "0", "--workers", "1",
            "--no-progress"]  # fmt: skip
    assert main(args) == 0  # the shipped default model
    printed = capsys.readouterr().out
    before, _ = load_grasp_dataset(src)
    after, objects = load_grasp_dataset(out)
    info = json.loads((out / "meta" / "info.json").read_text())
    rec = info["self_training"][-1]
    assert rec["prompts"] == 4 and rec["judged"] == 32
    assert f"{rec['held']} of 32 samples held" in printed
    assert rec["held"] >= 1  # the seeded draw holds some: the rows below are not vacuous
    n0 = len(before["train"])
    assert len(after["train"]) == n0 + 2 * rec["held"] == info["splits"]["train"]
    assert after["train"]["grasp_id"][:n0] == before["train"]["grasp_id"]  # kept, in order
    for split in ("seen_val", "unseen_obj"):  # held-out splits as they were
        if split in before and len(before[split]):
            assert after[split]["grasp_id"] == before[split]["grasp_id"]
    added = [after["train"][i] for i in range(n0, n0 + rec["held"])]
    assert [r["grasp_id"] for r in added] == [
        after["train"][i + rec["held"]]["grasp_id"] for i in range(n0, n0 + rec["held"])
    ]
    assert all(r["source"] == "self" and r["grasp_type"] is None for r in added)
    # each added grasp holds when judged again (the full protocol, no early end), and its
    # contacts are MuJoCo's: at least the links its annotation names touch within 5 mm
    from dexter_lm.dataset.rows import rows_table

    table = rows_table(added, np.array([r["grasp"] for r in added]), objects, "self")
    again = evaluate_grasps(table, "force", config=ProtocolConfig("force"))
    assert all(g["success"] for g in again["grasps"]), again["grasps"]
    from data_prep.contacts import annotate_grasps

    for r in added:
        obj = objects[r["object_id"]]
        pieces = load_convex_pieces(obj.mesh_path, obj.scale)
        (gc,) = annotate_grasps(np.array([r["grasp"]]), pieces)
        assert gc.links == [c["link"] for c in r["contacts"]] and len(gc.links) >= 2
    # the judged pairs: each holding sample beside a failed one of its prompt, as the exact
    # answers the model wrote (they decode to the grasps the judge saw)
    log = tmp_path / ".self.work" / "judge" / "results_force.jsonl"
    lines = log.read_text().splitlines(keepends=True)
    verdicts = {json.loads(x)["grasp_id"]: json.loads(x)["success"] for x in lines}
    prompt = {gid: gid.rsplit("/self", 1)[0] for gid in verdicts}
    failing = {prompt[g] for g, ok in verdicts.items() if not ok}
    held_ids = [g for g, ok in verdicts.items() if ok]
    pairs = datasets.load_from_disk(str(out / "preferences"))
    assert rec["pairs"] == len(pairs) == sum(prompt[g] in failing for g in held_ids) >= 1
    assert sorted(pairs["chosen_id"]) == sorted(g for g in held_ids if prompt[g] in failing)
    from dexter_lm.generation import load_model
    from dexter_lm.training.preference import token_fingerprint

    _, processor, _ = load_model(None)
    by_id = {r["grasp_id"]: r for r in added}
    for p in pairs:
        assert verdicts[p["chosen_id"]] and not verdicts[p["rejected_id"]]
        assert prompt[p["chosen_id"]] == prompt[p["rejected_id"]]
        assert p["fingerprint"] == token_fingerprint(processor)
        centre = processor.object_centre(objects[p["object_id"]].points)
        a = processor.decode(p["chosen"], centre).action  # dexter29, as the rows
        b = np.array(by_id[p["chosen_id"]]["grasp"])
        np.testing.assert_allclose(a[:3], b[:3], atol=1e-6)
        np.testing.assert_allclose(a[7:], b[7:], atol=1e-6)
        qa, qb = a[3:7] / np.linalg.norm(a[3:7]), b[3:7] / np.linalg.norm(b[3:7])
        assert abs(float(qa @ qb)) == pytest.approx(1.0, abs=1e-6)
    # killed while judging (10 of the 32 verdicts written): a rerun judges the rest, once each,
    # and writes the same rows
    assert len(lines) == 32
    log.write_text("".join(lines[:10]))
    # the rerun samples over two forked workers: the same samples as one process, so the kept
    # verdicts still stand for them
    assert args[-3:] == ["--workers", "1", "--no-progress"]
    assert main([*args[:-3], "--workers", "2", "--no-progress"]) == 0
    assert len(log.read_text().splitlines()) == 32
    again_ds, _ = load_grasp_dataset(out)
    assert again_ds["train"]["grasp_id"] == after["train"]["grasp_id"]
    np.testing.assert_array_equal(np.array(again_ds["train"]["grasp"]),
                                  np.array(after["train"]["grasp"]))  # fmt: skip
    capsys.readouterr()
    assert main(["prep", "self", "--data", str(src), "--out", str(src)]) == 2
    assert "--out: is the --data folder" in capsys.readouterr().err


@pytest.mark.slow
def test_gripper_prompted_self_samples_hold_where_the_gripper_is(ball_train, tmp_path):
    from data_prep.self_training import gripper_prompts, self_samples
    from dexter_lm.dataset.rows import rows_table
    from dexter_lm.generation import load_model
    from dexter_lm.grasp.opposition import (
        WITHIN_ANGLE_DEG,
        WITHIN_CENTRE_CM,
        convert_table,
        gripper_agreement,
    )

    model, processor, _ = load_model(None)
    splits, objects = load_grasp_dataset(ball_train)
    train = splits["train"]
    rows = [train[i] for i in range(len(train))]
    asked = gripper_prompts(rows, objects, 1.0, 0)
    assert asked, "the tiny recipe's train rows convert to gripper poses"
    assert gripper_prompts(rows, objects, 0.0, 0) == {}
    half = gripper_prompts(rows, objects, 0.5, 0)
    assert len(half) == min(len(asked), round(0.5 * len(rows))) and set(half) <= set(asked)
    found = self_samples(model, processor, ball_train, tmp_path / "work", rows=len(rows),
                         samples=8, seed=4, workers=1, gripper_share=1.0, progress=False,
                         log=lambda _: None)  # fmt: skip
    assert found.gripper_prompts == len(asked) and found.gripper_judged == 8 * len(asked)
    # the verdicts the judge wrote, and each gripper sample's place against its gripper
    log = tmp_path / "work" / "judge" / "results_force.jsonl"
    verdicts = {json.loads(x)["grasp_id"]: json.loads(x)["success"]
                for x in log.read_text().splitlines()}  # fmt: skip
    g_ids = sorted(g for g in verdicts if "/self4g-" in g)
    assert len(g_ids) == found.gripper_judged
    assert found.gripper_held == sum(verdicts[g] for g in g_ids)
    by_id = {r["grasp_id"]: r for r in rows}
    drawn = [by_id[g.rsplit("/self", 1)[0]] for g in g_ids]
    pose = {r["grasp_id"]: asked[rows.index(r)][0] for r in drawn}
    kept = {r["grasp_id"]: r for r in found.rows}
    for gid in g_ids:
        if gid in kept:  # a kept gripper sample holds and sits where its gripper is
            r, row = kept[gid], by_id[gid.rsplit("/self", 1)[0]]
            table = rows_table([r], np.array([r["grasp"]]), objects, "self",
                               grasp_types=[row["grasp_type"]])  # fmt: skip
            (conv,) = convert_table(table)
            agree = gripper_agreement(pose[row["grasp_id"]], conv, WITHIN_ANGLE_DEG,
                                      WITHIN_CENTRE_CM)  # fmt: skip
            assert verdicts[gid] and agree["within"], (gid, agree)
    # held is not enough: of the ball's gripper samples some held away from their gripper,
    # and none of those is kept as a row or chosen in a pair
    assert found.gripper_within == sum(g in kept for g in g_ids) < found.gripper_held
    chosen = {p["chosen_id"] for p in found.pairs}
    assert all(g in kept for g in g_ids if g in chosen)
    assert all(verdicts[p["rejected_id"]] is False or p["rejected_id"] in g_ids
               for p in found.pairs)  # fmt: skip


@pytest.mark.slow
def test_results_judge_the_held_out_splits_a_dataset_has_or_names(data, run, tmp_path, capsys):
    """A dataset built with --unseen-families gets its unseen_family split judged beside the
    others, in the tables and the headline; --splits judges only the splits it names."""
    built = tmp_path / "family"
    assert main(["prep", "build", "--tables", str(data / "synth" / "grasps.parquet"),
                 "--objects", str(data / "objects"), "--out", str(built),
                 "--unseen-objects", "0", "--unseen-families", "ball", "--num-points", "1024",
                 "--no-progress"]) == 0  # fmt: skip
    out = tmp_path / "results"
    assert main(["results", "--data", str(built), "--model", str(run), "--out", str(out),
                 "--per-split", "2", "--gravity-per-split", "1", "--workers", "1",
                 "--no-refine", "--candidates", "1"]) == 0  # fmt: skip
    res = json.loads((out / "results.json").read_text())
    family = res["methods"]["unseen_family"]
    assert family["model"]["n"] == 2 and family["dataset"]["n"] == 2
    assert family["dataset"]["chamfer_cm"] == pytest.approx(0.0, abs=1e-9)
    assert "unseen_obj" not in res["methods"]  # no held-out objects: no such split
    assert "**unseen_family**" in (out / "results.md").read_text()
    assert "unseen_family" in headline_table(res).splitlines()[0]
    # --splits judges only the splits it names; steering and robustness need unseen_obj's rows
    out = tmp_path / "results_grasp"
    assert main(["results", "--data", str(data / "dataset"), "--model", str(run), "--out",
                 str(out), "--splits", "unseen_grasp", "--per-split", "1",
                 "--gravity-per-split", "1", "--workers", "1", "--no-refine",
                 "--candidates", "1"]) == 0  # fmt: skip
    res = json.loads((out / "results.json").read_text())
    assert set(res["methods"]) == {"unseen_grasp"} and res["setup"]["splits"] == ["unseen_grasp"]
    assert res["steering"] == {} and res["robustness"] == {}
    for bad, said in (("unseen_family", "has no rows"), ("test", "not a held-out split")):
        capsys.readouterr()
        assert main(["results", "--data", str(data / "dataset"), "--out", str(out),
                     "--splits", bad]) == 2  # fmt: skip
        assert said in capsys.readouterr().err


@pytest.mark.slow
def test_refined_retrieval_settles_the_drawn_grasps_on_the_rows_object(data):
    splits, objects = load_grasp_dataset(data / "dataset")
    rows = [splits["unseen_obj"][i] for i in range(2)]
    raw = retrieval(rows, splits["train"], objects, seed=0)
    settled = retrieval(rows, splits["train"], objects, seed=0, refiner=GraspRefiner())
    assert settled.shape == raw.shape and not np.allclose(settled, raw)
    assert np.linalg.norm(settled[:, :3] - raw[:, :3], axis=1).max() < 0.05
    for r, q_raw, q_set in zip(rows, raw, settled):
        obj = objects[r["object_id"]]
        prox = HandObjectProximity(load_convex_pieces(obj.mesh_path, obj.scale))
        deep = prox.query(np.stack([q_raw, q_set])).max_penetration
        assert deep[1] <= max(deep[0], 0.003)


def _verdict(grasp_type, fidelity=None, judged=True) -> dict:
    """A judged grasp as ``evaluate_grasps`` lists it: the type_fidelity metric gives no value
    to a grasp of no or an unknown type, and a grasp refused before the metrics has none."""
    v = {"grasp_type": grasp_type, "success": bool(fidelity)}
    if judged:
        v["metrics"] = {} if fidelity is None else {"type_fidelity": float(fidelity)}
    return v


def test_results_report_type_fidelity_per_method_and_per_grasp_type():
    verdicts = [
        _verdict("Tripod", 1), _verdict("Tripod", 0), _verdict("Lateral", 1),
        _verdict(None), _verdict("Dexonomy Ring"),  # no type, a type with no template
        _verdict("Tripod", judged=False),  # refused before the metrics (joint limits)
    ]  # fmt: skip
    by_type = type_fidelity_by_type(verdicts)
    assert by_type["type_fidelity"] == pytest.approx(2 / 3)
    assert (by_type["n"], by_type["untyped"], by_type["unmeasured"]) == (3, 2, 1)
    assert by_type["per_type"] == {"Lateral": {"n": 1, "type_fidelity": 1.0},
                                   "Tripod": {"n": 2, "type_fidelity": 0.5}}  # fmt: skip
    force = {"aggregate": {"n": 6, "success_rate": 0.5}, "grasps": verdicts}
    raw = {"aggregate": {"n": 2, "success_rate": 0.0},
           "grasps": [_verdict("Tripod", 0), _verdict("Lateral", 0)]}  # fmt: skip
    results = {
        "methods": {"unseen_obj": {"model": _summary(raw, None, None),
                                   "model + refine + rank": _summary(force, None, None)}},
        "steering": {}, "robustness": {}, "dexgraspnet": {},
    }  # fmt: skip
    lines = results_markdown(results).splitlines()
    header = next(line for line in lines if line.startswith("| method |")).split(" | ")
    col = header.index("type fidelity")
    rows = {line.split(" | ")[0]: line.split(" | ") for line in lines if line.startswith("| model")}
    assert rows["| model"][col] == "0.0 %" and rows["| model + refine + rank"][col] == "66.7 %"
    start = lines.index(next(line for line in lines if line.startswith("**Type fidelity")))
    assert "(model + refine + rank;" in lines[start]
    assert lines[start + 2 : start + 7] == [
        "| grasp type | unseen_obj |",
        "|---|---|",
        "| Lateral | 100.0 % (n=1) |",
        "| Tripod | 50.0 % (n=2) |",
        "| all of a known type | 66.7 % (n=3) |",
    ]
    assert "2 grasp(s) of no or an unknown grasp type are left out." in lines[start + 8]
    assert "1 grasp(s) of a known type have no value" in lines[start + 8]


def test_partial_clouds_see_part_of_the_object():
    sphere = trimesh.creation.icosphere(radius=0.04)
    pts = np.asarray(trimesh.sample.sample_surface(sphere, 4000, seed=0)[0])
    seen = hidden_point_removal(pts, np.array([0.5, 0.0, 0.0]))
    assert 0.4 < len(seen) / len(pts) < 0.55  # a little under half a sphere from 0.5 m
    assert np.all(pts[seen, 0] > -0.005)  # and the half facing the camera
    cloud = partial_noisy_cloud(pts, np.random.default_rng(0))
    assert 0.45 < len(cloud) / len(pts) < 0.95
    radial = np.linalg.norm(cloud, axis=1) - 0.04
    assert 0.001 < radial.std() < 0.01  # millimetre-scale depth noise, not none, not cm


def test_demo_ranking_without_refinement_says_so(tmp_path, capsys):
    out = tmp_path / "d"
    assert main(["demo", "--out", str(out), "--candidates", "2", "--no-refine"]) == 2
    assert "--candidates" in capsys.readouterr().err and not out.exists()


def test_demo_with_a_wrong_model_dir_says_so(tmp_path, capsys):
    assert main(["demo", "--model", str(tmp_path / "nowhere"), "--out", str(tmp_path / "d")]) == 2
    assert "--model:" in (err := capsys.readouterr().err) and "does not exist" in err
    (tmp_path / "empty").mkdir()
    assert main(["demo", "--model", str(tmp_path / "empty"), "--out", str(tmp_path / "d")]) == 2
    assert "no DextER model" in capsys.readouterr().err


def test_the_ablation_table_names_the_temperatures_a_probe_sampled_at():
    from dexter_lm.cli.probe_table import _numeric

    # probes before the numeric temperatures were recorded sampled every token at 1
    assert _numeric({}) == ""
    assert _numeric({"action_temperature": 0.0, "position_temperature": 0.0}) == " (T 0 / 0)"
    assert _numeric({"action_temperature": 0.0, "position_temperature": 0.0,
                     "temperature": 0.5}) == " (T 0 / 0; links T 0.5)"  # fmt: skip
    assert _numeric({"temperature": 0.3}) == " (links T 0.3)"


@pytest.mark.slow
def test_probe_measures_a_solved_model_and_writes_the_ablation_table(data, tmp_path, capsys):
    """Stage 5: a tiny model in the solved layout, with contact patches, trains, samples, is
    probed, and its probe becomes a row of a docs page's ablation table."""
    tiny = str(REPO / "configs" / "tiny.yaml")
    run = tmp_path / "solved"
    assert main(["train", "--config", tiny, "--data", str(data / "dataset"), "--output-dir",
                 str(run), "--no-progress", "model.action_layout=solved29",
                 "data.position_dropout=0.0", "train.bin_label_sigma=1.0",
                 "model.contact_patches=8"]) == 0  # fmt: skip
    splits = load_grasp_dataset(data / "dataset")[0]
    split = next(s for s in ("seen_val", "unseen_obj", "train") if len(splits.get(s, [])) > 0)
    out = tmp_path / "probe_solved"
    assert main(["probe", "--model", str(run), "--data", str(data / "dataset"), "--out",
                 str(out), "--splits", split, "--rows", "1", "--tf-rows", "2",
                 "--workers", "1"]) == 0  # fmt: skip
    probe = json.loads((out / "probe.json").read_text())
    tf = probe["splits"][split]["teacher_forced"]
    sampled = probe["splits"][split]["sampled"]
    assert tf["n"] == 2 and sampled["n"] == 1 and sampled["parse_rate"] == 1.0
    # the raw column is the unrefined path, which decodes the numeric tokens greedily
    assert probe["action_temperature"] == probe["position_temperature"] == 0.0
    assert probe["temperature"] == 0.5  # the link tokens' (--temperature), as resolved
    assert np.isfinite(tf["palm_translation_mm_median"]) and sampled["success_raw"] in (0.0, 1.0)
    # the solve alone, from the reference contacts and joints: a floor near the teacher-forced
    # error of any model of this layout
    assert 0.0 <= tf["palm_translation_mm_uncorrected_median"] < 1e3
    assert 0.0 <= tf["palm_rotation_deg_uncorrected_median"] <= 180.0
    assert 0.0 <= tf["patch_accuracy"] <= 1.0  # the patches it names with the contacts given
    doc = tmp_path / "model.md"
    from dexter_lm.cli.probe_table import TABLE_BEGIN, TABLE_END

    doc.write_text(f"# page\n\n{TABLE_BEGIN}\nSTALE\n{TABLE_END}\n\nafter\n")
    capsys.readouterr()
    assert main(["probe", "--compare", str(out / "probe.json"), "--docs", str(doc)]) == 0
    text = doc.read_text()
    assert "STALE" not in text and text.endswith("after\n")
    row = next(line for line in text.splitlines() if line.startswith("| probe_solved |"))
    # the tiny config's sizes differ from the default size's, so the design says so
    design = (
        "solved29, bin label sigma 1, position dropout 0, num visual tokens 8, hidden size 32, "
        "num layers 2, contact patches 8"
    )
    assert f"| {design} | 6 |" in row, row
    assert f"| {tf['palm_translation_mm_median']:.1f} |" in row
    assert f"| {tf['palm_translation_mm_uncorrected_median']:.1f} / " in row
    # the solve alone's grasps judged too: the layout's ceiling on the sampled rows
    # the teacher-forced answers judged: the model's action tokens with the reference contacts
    assert tf["success"] in (0.0, 0.5, 1.0) and f"| {100 * tf['success']:.0f} % of 2 |" in row
    held = sampled["success_uncorrected"]
    assert held in (0.0, 1.0) and f", holds {100 * held:.0f} % |" in row
    assert row.endswith(" of 1 (T 0 / 0; links T 0.5) | – |"), row  # not refined: –
    # --keep: the rows of probes not given stay, those given are replaced, not repeated
    old_row = "| probe_gone | dexter29 | 10 | seen_val |" + " 1 |" * 10
    doc.write_text(text.replace(row, f"{old_row}\n{row}"))
    assert main(["probe", "--compare", str(out / "probe.json"), "--docs", str(doc),
                 "--keep"]) == 0  # fmt: skip
    rows = [line for line in doc.read_text().splitlines() if line.startswith("| probe_")]
    assert rows == [old_row, row]
    # a row kept from a table with fewer columns gets "–" in those it lacks, the rest in place
    older = (
        "| probe | design | steps | split | TF palm mm | TF rot deg | TF joints rad | "
        "TF contact mm | solve alone mm / deg | nearest mm | nearest deg | raw success |"
    )
    doc.write_text(f"{TABLE_BEGIN}\n{older}\n| --- | --- |\n| probe_gone | d | 10 | seen_val "
                   f"| 1 | 2 | 3 | 4 | 5 / 6 | 7 | 8 | 0 % of 24 |\n{TABLE_END}\n")  # fmt: skip
    assert main(["probe", "--compare", str(out / "probe.json"), "--docs", str(doc),
                 "--keep"]) == 0  # fmt: skip
    rows = [line for line in doc.read_text().splitlines() if line.startswith("| probe_")]
    assert rows == [
        "| probe_gone | d | 10 | seen_val | 1 | 2 | 3 | 4 | – | 5 / 6 | 7 | 8 | 0 % of 24 | – |",
        row,
    ]
    # the old table's separator row is not kept as a row: the table has one, under its header
    lines = doc.read_text().splitlines()
    assert sum(line.startswith("| --- ") for line in lines) == 1
    assert lines[lines.index(next(x for x in lines if x.startswith("| probe |"))) + 1].startswith(
        "| --- "
    )
    capsys.readouterr()
    assert main(["probe", "--compare", str(out / "probe.json"), "--keep"]) == 2
    assert "--keep" in capsys.readouterr().err
    # bad input: no markers, no such probe
    (tmp_path / "plain.md").write_text("# no markers\n")
    assert main(["probe", "--compare", str(out / "probe.json"), "--docs",
                 str(tmp_path / "plain.md")]) == 2  # fmt: skip
    assert "no ablation markers" in capsys.readouterr().err
    # --samples: several raw samples per row, all judged, the share of them reported
    many = tmp_path / "probe_many"
    assert main(["probe", "--model", str(run), "--data", str(data / "dataset"), "--out",
                 str(many), "--splits", split, "--rows", "1", "--tf-rows", "2",
                 "--workers", "1", "--samples", "3"]) == 0  # fmt: skip
    got = json.loads((many / "probe.json").read_text())["splits"][split]["sampled"]
    judged = (many / split / "raw" / "results_force.jsonl").read_text().splitlines()
    assert got["n"] == 1 and got["samples"] == 3 and len(judged) == 3
    assert round(3 * got["success_raw"]) == sum(json.loads(j)["success"] for j in judged)
    # rows sampled over two forked workers: the figures of one process
    big = max(("seen_val", "unseen_obj", "train"), key=lambda s: len(splits.get(s, [])))
    assert len(splits[big]) >= 2
    figures = []
    for w in ("1", "2"):
        assert main(["probe", "--model", str(run), "--data", str(data / "dataset"), "--out",
                     str(tmp_path / f"probe_w{w}"), "--splits", big, "--rows", "3",
                     "--tf-rows", "1", "--samples", "2", "--workers", w]) == 0  # fmt: skip
        probed = json.loads((tmp_path / f"probe_w{w}" / "probe.json").read_text())
        figures.append(probed["splits"][big]["sampled"])
    assert figures[0] == figures[1] and figures[0]["n"] == min(3, len(splits[big]))
    assert main(["probe", "--compare", str(many / "probe.json"), "--docs", str(doc)]) == 0
    row = next(line for line in doc.read_text().splitlines() if line.startswith("| probe_many"))
    assert row.endswith(" of 1 × 3 (T 0 / 0; links T 0.5) | – |"), row
    # --refine --candidates: the refined sample and the best of K, from one run, both judged
    ranked = tmp_path / "probe_ranked"
    assert main(["probe", "--model", str(run), "--data", str(data / "dataset"), "--out",
                 str(ranked), "--splits", split, "--rows", "1", "--tf-rows", "1",
                 "--workers", "1", "--refine", "--candidates", "2"]) == 0  # fmt: skip
    got = json.loads((ranked / "probe.json").read_text())["splits"][split]["sampled"]
    assert got["candidates"] == 2
    assert got["success_refined"] in (0.0, 1.0) and got["success_ranked"] in (0.0, 1.0)
    for name in ("refined", "ranked"):
        assert len((ranked / split / name / "results_force.jsonl").read_text().splitlines()) == 1
    assert main(["probe", "--compare", str(ranked / "probe.json"), "--docs", str(doc)]) == 0
    row = next(line for line in doc.read_text().splitlines() if line.startswith("| probe_rank"))
    cell = f"{100 * got['success_refined']:.0f} % / {100 * got['success_ranked']:.0f} %"
    assert row.endswith(f"| {cell} (best of 2) of 1 |"), row
    capsys.readouterr()  # ranking needs --refine
    assert main(["probe", "--model", str(run), "--data", str(data / "dataset"), "--out",
                 str(ranked), "--candidates", "2"]) == 2  # fmt: skip
    assert "--refine" in capsys.readouterr().err
    assert main(["probe", "--model", str(run), "--data", str(data / "dataset"), "--out",
                 str(many), "--samples", "0"]) == 2  # fmt: skip
    assert "--samples" in capsys.readouterr().err


@pytest.mark.slow
def test_rows_generated_over_forked_workers_are_those_of_one_process(data, run):
    from dexter_lm.cli.experiments import ObjectCache, generate_for_rows
    from dexter_lm.generation import load_model

    splits, objects = load_grasp_dataset(data / "dataset")
    rows = [splits["train"][0]] * 3  # the tiny dataset's one row, sampled at 3 seeds
    model, processor, _ = load_model(run)
    cache = ObjectCache(objects)
    kw = dict(seed=5, refiner=GraspRefiner(), candidates=2, cache=cache)
    got = [generate_for_rows(model, processor, rows, objects, workers=w, **kw) for w in (1, 2)]
    assert np.array_equal(got[0][0], got[1][0]) and got[0][0].shape == (3, 29)
    assert not np.allclose(got[0][0][0], got[0][0][1])  # each row its own seed, in order
    assert got[0][2] == got[1][2] and got[0][2]["sequences"] == 6  # 3 rows × 2 candidates
