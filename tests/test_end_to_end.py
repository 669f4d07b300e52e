"""The whole system at tiny scale, as a user runs it: recipe → train → demo (report)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from dexter_lm.cli import main

REPO = Path(__file__).resolve().parents[1]


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.mark.slow
def test_recipe_train_demo(tmp_path, capsys):
    data = tmp_path / "data"
    assert (
        main(["prep", "recipe", str(REPO / "configs" / "data_tiny.yaml"), "--out", str(data)]) == 0
    )
    info = json.loads((data / "dataset" / "meta" / "info.json").read_text())
    assert info["layout"] == "dexter29"
    synth = json.loads((data / "synth" / "synth_report.json").read_text())
    assert synth["validated"] >= 1, synth  # the engine kept grasps that passed the sim test
    run = tmp_path / "run"
    tiny = str(REPO / "configs" / "tiny.yaml")
    assert main(["train", "--config", tiny, "--data", str(data / "dataset"),
                 "--output-dir", str(run), "--no-progress"]) == 0  # fmt: skip
    log = [json.loads(line) for line in (run / "train_log.jsonl").read_text().splitlines()]
    assert all(torch.isfinite(torch.tensor(r["loss"])) for r in log if "loss" in r)
    capsys.readouterr()
    out = tmp_path / "demo"
    assert main(["demo", "--model", str(run), "--out", str(out), "--objects", "1",
                 "--samples", "2", "--render", "1", "--workers", "1",
                 "--candidates", "2"]) == 0  # fmt: skip
    printed = capsys.readouterr().out
    assert "report:" in printed
    report = (out / "report.md").read_text()
    # 4 prompts × 2 grasps × 2 candidates sampled, every one counted
    assert "| success |" in report and "parse rate: 16/16" in report
    demo = json.loads((out / "demo_info.json").read_text())
    assert demo["aggregate"]["n"] == 8 and 0.0 <= demo["aggregate"]["success_rate"] <= 1.0
    methods = {"model", "model + refine", "model + refine + rank"}
    assert set(demo["methods"]) == methods
    assert all(f"| {m} | 8 |" in report for m in methods)
    assert {s["method"] for s in demo["steering"]} == methods
    for sub in ("eval", "eval_refine", "eval_raw"):  # ranked, one refined sample, raw
        eval_info = json.loads((out / sub / "eval_info.json").read_text())
        assert len(eval_info["grasps"]) == 8

    res = tmp_path / "results"
    assert main(["results", "--data", str(data / "dataset"), "--model", str(run), "--woer",
                 str(run), "--out", str(res), "--per-split", "2", "--gravity-per-split", "1",
                 "--steer-rows", "1", "--robust-rows", "1", "--workers", "1",
                 "--candidates", "2"]) == 0  # fmt: skip
    results = json.loads((res / "results.json").read_text())
    for split in results["methods"].values():
        assert set(split) == {"model", "w/o ER", "retrieval", "dataset", "model + refine",
                              "w/o ER + refine", "model + refine + rank",
                              "w/o ER + refine + rank", "retrieval + rank",
                              "retrieval + refine", "retrieval + refine + rank"}  # fmt: skip
        assert split["dataset"]["chamfer_cm"] == pytest.approx(0.0, abs=1e-9)  # its own reference
        # a parse rate counts every sampled sequence, the unranked candidates included
        assert split["model + refine + rank"]["parse_rate"] == 1.0
    assert "steer_0" in results["steering"] and "partial_noisy" in results["robustness"]
    assert "steer_1+refine" in results["steering"] and "full+refine" in results["robustness"]
    assert "**Steering**" in (res / "results.md").read_text()

    # refined retrieval settles the very grasps plain retrieval draws, on the row's object
    from data_prep.dataset import load_grasp_dataset
    from dexter_lm.cli.experiments import retrieval
    from dexter_lm.geometry.convex_obj import load_convex_pieces
    from dexter_lm.hand.contact import HandObjectProximity
    from dexter_lm.refinement import GraspRefiner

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


def test_partial_clouds_see_part_of_the_object():
    import numpy as np
    import trimesh

    from dexter_lm.cli.experiments import hidden_point_removal, partial_noisy_cloud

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
    assert "no DextER model" in capsys.readouterr().err
