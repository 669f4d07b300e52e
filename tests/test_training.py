"""Training: typed configs, data schema, loss span, exact resume, 2-process (gloo) training."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from dexter_lm.training.config import load_config
from dexter_lm.training.data import TrainingStream, load_grasps, load_objects
from dexter_lm.training.synthetic import make_synthetic_dataset, tiny_run_config
from dexter_lm.training.trainer import read_log, train

REPO = Path(__file__).resolve().parents[1]


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    return make_synthetic_dataset(tmp_path_factory.mktemp("data"), 3, 8, 300, seed=3)


def test_shipped_configs_load():
    paper = load_config(REPO / "configs" / "paper.yaml")
    o, t = paper.optim, paper.train
    assert (o.lr, o.betas, o.eps, o.weight_decay) == (1e-4, [0.9, 0.95], 1e-8, 1e-10)
    assert (o.scheduler, o.warmup_steps, o.grad_clip) == ("cosine", 1000, 1.0)
    assert (t.batch_size, t.steps, t.mixed_precision, t.gradient_checkpointing) == (
        64, 100_000, "bf16", True,
    )  # fmt: skip
    assert paper.data.position_dropout == 0.5
    for name in ("cpu", "tiny", "self_train"):
        load_config(REPO / "configs" / f"{name}.yaml")


def test_overrides_and_validation(tmp_path):
    cfg = load_config(REPO / "configs" / "tiny.yaml", ["optim.lr=3e-4", "data.with_contacts=false"])
    assert cfg.optim.lr == 3e-4 and cfg.data.with_contacts is False
    # the share of shuffled contact orders: true / false are every / no example
    for value, share in (("true", 1.0), ("false", 0.0), ("0.25", 0.25)):
        cfg = load_config(REPO / "configs" / "tiny.yaml", [f"data.shuffle_contacts={value}"])
        assert cfg.data.shuffle_contacts == share
    bad = {
        "optim.lr=-1": "optim.lr",
        "train.steps=zero": "train.steps",
        "model.hidden_size=31": "model.hidden_size",
        "train.typo=1": "train.typo",
        "optim.warmup_steps=50": "optim.warmup_steps",
        "data.position_dropout=2": "data.position_dropout",
        "data.shuffle_contacts=1.5": "data.shuffle_contacts",
        "data.shuffle_contacts=maybe": "data.shuffle_contacts",
        "nosection": "override",
    }
    for override, field in bad.items():
        with pytest.raises(ValueError, match=field.replace(".", r"\.")):
            load_config(REPO / "configs" / "tiny.yaml", [override])
    p = tmp_path / "c.yaml"
    p.write_text("optim: [1, 2]\n")
    with pytest.raises(ValueError, match="optim"):
        load_config(p)


def test_data_schema_errors(tmp_path, data_dir):
    import datasets

    with pytest.raises(ValueError, match="does not exist"):
        load_grasps(tmp_path / "nope")
    with pytest.raises(ValueError, match="split"):
        load_grasps(data_dir, "unseen_obj")
    bad = tmp_path / "bad"
    datasets.Dataset.from_dict({"object_id": ["a"], "grasp": [[0.0] * 29]}).save_to_disk(
        str(bad / "grasps")
    )
    with pytest.raises(ValueError, match="instruction"):
        load_grasps(bad)
    with pytest.raises(ValueError, match="objects"):
        load_objects(bad)


def test_stream_is_deterministic_and_shards_without_overlap(data_dir):
    from dexter_lm.training.build import build_processor

    cfg = tiny_run_config()
    rec, obj = load_grasps(data_dir), load_objects(data_dir)
    proc = build_processor(cfg.model, cfg.data, rec, obj)
    s = TrainingStream(rec, obj, proc, cfg.data, seed=0)
    a = [s.batch_positions(3, 8, r, 2, m, 2) for m in range(2) for r in range(2)]
    flat = sorted(p for x in a for p in x)
    assert flat == list(range(24, 32))
    e1, e2 = s.example(5), TrainingStream(rec, obj, proc, cfg.data, seed=0).example(5)
    assert e1["input_ids"] == e2["input_ids"]
    np.testing.assert_array_equal(e1["points"], e2["points"])
    # each epoch visits every row once
    assert sorted(s.row(p) for p in range(len(rec), 2 * len(rec))) == list(range(len(rec)))


def test_a_share_of_examples_writes_its_contacts_out_of_the_links_order(data_dir):
    """data.shuffle_contacts = 0 writes every example's contacts in the order the dataset
    stores them, 1 almost none (a shuffle may keep the order), a share in between about that
    share."""
    from dexter_lm.training.build import build_processor

    cfg = tiny_run_config()
    rec, obj = load_grasps(data_dir), load_objects(data_dir)
    proc = build_processor(cfg.model, cfg.data, rec, obj)
    link_ids = {proc.ids.links[k]: name for k, name in enumerate(proc.spec.links)}

    def out_of_order(share: float) -> float:
        data = replace(cfg.data, shuffle_contacts=share, position_dropout=0.0)
        s = TrainingStream(rec, obj, proc, data, seed=0)
        shuffled = many = 0
        for position in range(400):
            order = [link_ids[t] for t in s.example(position)["input_ids"] if t in link_ids]
            stored = [c[0] for c in rec.contacts[s.row(position)]]
            assert sorted(order) == sorted(stored)
            if len(order) > 2:
                many += 1
                shuffled += order != stored
        return shuffled / many

    assert out_of_order(0.0) == 0.0
    assert out_of_order(1.0) > 0.6
    assert 0.1 < out_of_order(0.25) < 0.4


def test_resume_matches_uninterrupted_run(tmp_path, data_dir):
    cfg = tiny_run_config()
    straight = train(cfg, data_dir, tmp_path / "a", progress=False)
    assert straight["steps_done"] == 6
    train(cfg, data_dir, tmp_path / "b", progress=False, stop_after=3)  # "killed" after step 3
    with pytest.raises(ValueError, match="--resume"):
        train(cfg, data_dir, tmp_path / "b", progress=False)
    resumed = train(cfg, data_dir, tmp_path / "b", progress=False, resume=True)
    assert resumed["start_step"] == 3
    la, lb = read_log(tmp_path / "a"), read_log(tmp_path / "b")
    assert [e["step"] for e in lb] == [1, 2, 3, 4, 5, 6]
    np.testing.assert_allclose([e["loss"] for e in lb], [e["loss"] for e in la], rtol=1e-6)
    np.testing.assert_allclose([e["lr"] for e in lb], [e["lr"] for e in la])
    # checkpoint layout
    last = tmp_path / "b" / "checkpoints" / "last"
    assert last.is_symlink() and last.resolve().name == "000006"
    model_dir = last / "pretrained_model"
    for f in ("model.safetensors", "config.json", "grasp_tokenizer.json", "stats.json",
              "run_config.yaml", "tokenizer.json", "dexter_processor.json"):  # fmt: skip
        assert (model_dir / f).is_file(), f
    for f in ("optimizer.pt", "scheduler.pt", "rng_state_0.pt", "training_state.json"):
        assert (last / "training_state" / f).is_file(), f
    from safetensors.torch import load_file
    from transformers import AutoProcessor

    from dexter_lm.modeling import DexterProcessor

    assert isinstance(AutoProcessor.from_pretrained(model_dir), DexterProcessor)

    wa = load_file(
        tmp_path / "a" / "checkpoints" / "last" / "pretrained_model" / "model.safetensors"
    )
    wb = load_file(model_dir / "model.safetensors")
    for k in wa:
        torch.testing.assert_close(wa[k], wb[k], rtol=1e-5, atol=1e-7)
    with pytest.raises(ValueError, match="no checkpoint"):
        train(cfg, data_dir, tmp_path / "c", progress=False, resume=True)


def test_init_from_fine_tunes_a_trained_model(tmp_path, data_dir):
    base = train(tiny_run_config(train__steps=20, train__save_every=20, optim__lr=3e-3),
                 data_dir, tmp_path / "base", progress=False)  # fmt: skip
    base_model = Path(base["checkpoint"]) / "pretrained_model"
    cfg = tiny_run_config(train__steps=2, train__init_from=str(tmp_path / "base"))
    train(cfg, data_dir, tmp_path / "ft", progress=False)
    fresh = train(tiny_run_config(train__steps=2), data_dir, tmp_path / "fresh", progress=False)
    assert fresh["steps_done"] == 2
    ft_model = tmp_path / "ft" / "checkpoints" / "last" / "pretrained_model"
    # the token meanings are the base model's, not refitted
    for f in ("grasp_tokenizer.json", "tokenizer.json"):
        assert (ft_model / f).read_bytes() == (base_model / f).read_bytes(), f
    first = {run: read_log(tmp_path / run)[0]["loss"] for run in ("base", "ft", "fresh")}
    last_base = read_log(tmp_path / "base")[-1]["loss"]
    assert first["ft"] < 0.9 * first["fresh"]  # it starts where the base run ended
    assert abs(first["ft"] - last_base) < 0.1 * last_base
    bad = tiny_run_config(train__steps=2, train__init_from=str(tmp_path / "base"),
                          model__num_layers=3)  # fmt: skip
    with pytest.raises(ValueError, match="model.num_layers"):
        train(bad, data_dir, tmp_path / "bad", progress=False)
    with pytest.raises(ValueError, match="train.init_from: .*does not exist"):
        train(tiny_run_config(train__steps=2, train__init_from=str(tmp_path / "nowhere")),
              data_dir, tmp_path / "bad2", progress=False)  # fmt: skip


def test_training_reduces_loss(tmp_path, data_dir):
    cfg = tiny_run_config(train__steps=40, train__save_every=40, train__log_every=5,
                          optim__lr=3e-3)  # fmt: skip
    train(cfg, data_dir, tmp_path / "run", progress=False)
    log = read_log(tmp_path / "run")
    assert log[-1]["loss"] < 0.88 * log[0]["loss"]  # 6.6 → ~5.6 in 40 tiny steps


LAUNCHED = textwrap.dedent(
    """
    import json, sys, torch
    from pathlib import Path
    from accelerate import PartialState
    from dexter_lm.training.synthetic import tiny_run_config
    from dexter_lm.training.trainer import train
    data, out = sys.argv[1], Path(sys.argv[2])
    torch.set_num_threads(1)
    summary = train(tiny_run_config(train__steps=3), data, out, progress=False, cpu=True)
    state = PartialState()
    (out / f"rank_{state.process_index}.json").write_text(json.dumps(summary))
    """
)


@pytest.mark.slow
def test_two_process_gloo_training_ranks_agree(tmp_path, data_dir):
    script = tmp_path / "launched.py"
    script.write_text(LAUNCHED)
    out = tmp_path / "run"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "TOKENIZERS_PARALLELISM": "false"}
    # torchrun sets RANK/WORLD_SIZE; Accelerator(cpu=True) then joins a gloo process group.
    # (`accelerate launch --cpu` starts a single process unless a config says MULTI_CPU.)
    port = str(29500 + os.getpid() % 1000)
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2",
           "--master_port", port, str(script), str(data_dir), str(out)]  # fmt: skip
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=240)
    assert res.returncode == 0, res.stderr[-3000:]
    ranks = [json.loads((out / f"rank_{r}.json").read_text()) for r in range(2)]
    assert [r["num_processes"] for r in ranks] == [2, 2]
    assert [r["process_index"] for r in ranks] == [0, 1]
    assert ranks[0]["loss"] == ranks[1]["loss"]
    assert ranks[0]["param_checksum"] == ranks[1]["param_checksum"]  # DDP kept them in sync
    assert [e["step"] for e in read_log(out)] == [1, 2, 3]
