"""`dexter train` and `dexter generate` end to end on a synthetic dataset (tiny model)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from dexter_lm.cli import main
from dexter_lm.training.synthetic import make_synthetic_dataset

REPO = Path(__file__).resolve().parents[1]


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_train_resume_generate(tmp_path, capsys):
    data = make_synthetic_dataset(tmp_path / "data", 3, 6, 300, seed=4)
    run = tmp_path / "run"
    tiny = str(REPO / "configs" / "tiny.yaml")
    base = ["train", "--config", tiny, "--data", str(data), "--output-dir", str(run),
            "--no-progress"]  # fmt: skip
    assert main([*base, "--stop-after", "3", "train.steps=4"]) == 0
    assert main(base + ["train.steps=4"]) == 2  # refuses to overwrite a run
    err = capsys.readouterr().err
    assert "--resume" in err
    assert main(["train", "--data", str(data), "--output-dir", str(run), "--resume",
                 "--no-progress"]) == 0  # fmt: skip
    summary = json.loads(capsys.readouterr().out)
    assert summary["steps_done"] == 4 and summary["start_step"] == 3
    assert main([*base, "optim.lr=oops"]) == 2
    assert "optim.lr" in capsys.readouterr().err

    cloud = np.random.default_rng(0).normal(size=(400, 3)) * 0.03 + [0.1, 0.0, 0.0]
    np.save(tmp_path / "obj.npy", cloud)
    out = tmp_path / "grasps.parquet"
    gen = ["generate", "--model", str(run), "--object", str(tmp_path / "obj.npy"),
           "--instruction", "hold the sphere", "--num-samples", "5", "--out", str(out),
           "--contact", "rh_thdistal"]  # fmt: skip
    assert main(gen) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["grasps"] == 5 and report["parsed"] == 5
    assert report["refine"]["settled"] is False  # a point cloud: fitted, not settled
    # the totals count refinement too; the sampling's own rate is the faster (each figure is
    # rounded to 1 ms on its own, so the sum of two may exceed the total by 1 ms and a hair)
    assert report["total_seconds"] >= report["seconds"] + report["refine_seconds"] - 1.5e-3
    assert 0 < report["total_grasps_per_s"] <= report["grasps_per_s"]
    from dexter_lm.grasp.table import read_grasp_table

    table = read_grasp_table(out)
    assert len(table) == 5 and table.grasps.qpos.shape == (5, 29)
    assert all(c[0][0] == "rh_thdistal" for c in table.contacts)
    assert table.instruction[0] == "hold the sphere"

    bad = [*gen[:-1], "rh_thdistal@9,9,9"]
    assert main(bad) == 2
    assert "outside the model's contact range" in capsys.readouterr().err
    assert main([*gen[:4], str(tmp_path / "missing.npy"), *gen[5:]]) == 2

    import trimesh

    trimesh.creation.box(extents=(0.06, 0.04, 0.1)).export(tmp_path / "box.obj")
    mesh_gen = ["generate", "--model", str(run), "--object", str(tmp_path / "box.obj"),
                "--instruction", "lift the box", "--num-samples", "2", "--cloud-points", "500",
                "--out", str(tmp_path / "box.parquet")]  # fmt: skip
    assert main(mesh_gen) == 0
    capsys.readouterr()
    t = read_grasp_table(tmp_path / "box.parquet")
    # refinement over two forked workers (two grasps each) gives the grasps of one process
    four = [*mesh_gen[:-2], "--num-samples", "4", "--out"]
    assert main([*four, str(tmp_path / "one.parquet"), "--refine-workers", "1"]) == 0
    two = [*four, str(tmp_path / "two.parquet"), "--refine-workers", "2"]
    assert main(two) == 0
    got = [read_grasp_table(tmp_path / f"{k}.parquet").grasps.qpos for k in ("one", "two")]
    assert np.array_equal(*got) and len(got[0]) == 4
    assert main([*two, "--refine-workers", "0"]) == 2
    assert "--refine-workers: must be >= 1" in capsys.readouterr().err
    assert Path(t.object_path[0]).name == "box.obj" and len(t) == 2  # convex: used as it is
    assert t.extra["refined"]["settled"] is True  # a mesh: settled on its geometry
    assert main([*mesh_gen[:-1], str(tmp_path / "raw.parquet"), "--no-refine"]) == 0
    raw = read_grasp_table(tmp_path / "raw.parquet")
    assert raw.extra["refined"] is None
    assert not np.allclose(raw.grasps.qpos, t.grasps.qpos)
    # ranking: 3 candidates per grasp, the best of each kept; it needs the mesh and refinement
    ranked = [*mesh_gen[:-1], str(tmp_path / "ranked.parquet"), "--candidates", "3"]
    assert main(ranked) == 0
    r = read_grasp_table(tmp_path / "ranked.parquet")
    assert len(r) == 2 and r.extra["candidates"] == 3
    assert main([*ranked, "--no-refine"]) == 2
    assert "--candidates" in capsys.readouterr().err
    assert main([*gen, "--candidates", "2"]) == 2  # a point cloud has no mesh to score on

    # an L of two boxes: two convex components, two pieces (hulls, no CoACD needed), and an
    # OBJ of groups is used as it is
    a = trimesh.creation.box(extents=(0.08, 0.03, 0.03))
    b = trimesh.creation.box(extents=(0.03, 0.03, 0.08))
    b.apply_translation((0.025, 0, 0.055))
    trimesh.util.concatenate([a, b]).export(tmp_path / "ell.stl")
    ell = [*mesh_gen[:4], str(tmp_path / "ell.stl"), *mesh_gen[5:-1], str(tmp_path / "e.parquet")]
    assert main(ell) == 0
    e = read_grasp_table(tmp_path / "e.parquet")
    from dexter_lm.geometry.convex_obj import load_convex_pieces

    assert Path(e.object_path[0]).name == "e.convex.obj"
    assert len(load_convex_pieces(e.object_path[0])) == 2
    again = [*ell[:4], e.object_path[0], *ell[5:-1], str(tmp_path / "f.parquet")]
    assert main(again) == 0
    assert read_grasp_table(tmp_path / "f.parquet").object_path[0] == e.object_path[0]
    flat = [*ell[:-1], str(tmp_path / "h.parquet"), "--no-decompose", "--no-refine"]
    assert main(flat) == 0  # one hull, still as an OBJ the evaluator reads
    assert len(load_convex_pieces(read_grasp_table(tmp_path / "h.parquet").object_path[0])) == 1
    # a non-convex group (a part-labelled OBJ) is not mistaken for a convex piece
    from dexter_lm.cli.generate_cmd import collision_mesh

    trimesh.util.concatenate([a, b]).export(tmp_path / "ell.obj")
    pieces = collision_mesh(tmp_path / "ell.obj", tmp_path / "g.parquet", decompose=True)
    assert pieces.name == "g.convex.obj" and len(load_convex_pieces(pieces)) == 2


def test_probe_design_names_what_a_run_was_trained_with(tmp_path):
    """The ablation table's design column, from a run config: options off their defaults, and
    none of the contact options for a w/o-ER run, which has no contacts to point at or place."""
    import yaml

    from dexter_lm.cli.probe_table import design

    cfg = {
        "model": {"action_layout": "solved29", "contact_pointer": True, "contact_patches": 16},
        "data": {"position_dropout": 0.0, "with_contacts": True},
        "train": {"bin_label_sigma": 1.0, "steps": 900},
    }
    (tmp_path / "run_config.yaml").write_text(yaml.safe_dump(cfg))
    assert design(tmp_path) == (
        "solved29, bin label sigma 1, position dropout 0, contact pointer, contact patches 16",
        900,
    )
    cfg["data"]["with_contacts"] = False
    (tmp_path / "run_config.yaml").write_text(yaml.safe_dump(cfg))
    assert design(tmp_path) == ("solved29, bin label sigma 1, position dropout 0, w/o ER", 900)
    assert design(tmp_path / "missing") == ("?", None)
    # a fine-tune names what it started from; its steps are on top of that model's
    cfg["train"].update(init_from="runs/self/ft1", steps=300)
    (tmp_path / "run_config.yaml").write_text(yaml.safe_dump(cfg))
    assert design(tmp_path) == ("solved29, bin label sigma 1, position dropout 0, w/o ER, "
                                "fine-tuned from ft1", "+300")  # fmt: skip
    cfg["train"].update(preference_weight=1.0, preference_beta=0.2)
    (tmp_path / "run_config.yaml").write_text(yaml.safe_dump(cfg))
    assert design(tmp_path)[0].endswith("preference weight 1, preference beta 0.2, "
                                        "fine-tuned from ft1")  # fmt: skip
    cfg["train"].update(preference_weight=0.0, preference_beta=0.1)
    ckpt = tmp_path / "checkpoints" / "000100" / "pretrained_model"
    ckpt.mkdir(parents=True)
    (ckpt / "run_config.yaml").write_text(yaml.safe_dump(cfg))
    assert design(ckpt)[1] == "+100 of 300"


def test_an_actions_first_model_trains_samples_and_steers(tmp_path, capsys):
    """model.actions_first: the answer's action block comes before its contacts, in training
    and in sampling; steering still forces the contacts (after the free action block); the
    tokenizer keeps the order through save and load."""
    from dexter_lm.generation import load_model, predict_grasps
    from dexter_lm.tokenizer.grasp_tokenizer import GraspTokenizer

    data = make_synthetic_dataset(tmp_path / "data", 3, 6, 300, seed=4)
    run = tmp_path / "run"
    tiny = str(REPO / "configs" / "tiny.yaml")
    assert main(["train", "--config", tiny, "--data", str(data), "--output-dir", str(run),
                 "--no-progress", "train.steps=3", "model.actions_first=true",
                 "model.action_layout=solved29", "data.position_dropout=0",
                 "model.contact_patches=8"]) == 0  # fmt: skip
    capsys.readouterr()
    model, processor, _ = load_model(run)
    gt = processor.grasp_tokenizer
    assert gt.actions_first
    assert GraspTokenizer.from_dict(gt.to_dict()).actions_first
    ids = processor.ids
    cloud = np.random.default_rng(0).normal(size=(400, 3)) * 0.03 + [0.1, 0.0, 0.0]
    free = predict_grasps(model, processor, cloud, "hold the sphere", num_samples=4, seed=0)
    assert free.stats["parsed"] == 4
    for answer in free.token_ids:
        a, c = answer.index(ids.action_start), answer.index(ids.contact_start)
        assert a == 0 and c == gt.action_dim + 2 and answer[-1] == ids.im_end
    steered = predict_grasps(model, processor, cloud, "hold the sphere", num_samples=3, seed=0,
                             contacts=["rh_thdistal@0.1,0.0,0.03", "rh_ffdistal"])  # fmt: skip
    assert steered.stats["parsed"] == 3
    for contacts in steered.contacts:
        assert [link for link, _ in contacts[:2]] == ["rh_thdistal", "rh_ffdistal"]
        assert np.allclose(contacts[0][1], [0.1, 0.0, 0.03], atol=gt.position_bin_width().max())
    assert (
        main(
            [
                "train",
                "--config",
                tiny,
                "--data",
                str(data),
                "--output-dir",
                str(tmp_path / "bad"),
                "--no-progress",
                "model.actions_first=maybe",
            ]
        )
        == 2
    )
    assert "model.actions_first" in capsys.readouterr().err
