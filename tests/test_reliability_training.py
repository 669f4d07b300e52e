"""Reliability of ``dexter train --resume``: no code runs from a checkpoint, a damaged one is
named, a run is never resumed on another dataset, and the RNG state round-trips exactly."""

from __future__ import annotations

import errno
import os
import pickle
import random
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from dexter_lm.cli import main
from dexter_lm.training import checkpoint as ckpt
from dexter_lm.training.synthetic import make_synthetic_dataset, tiny_run_config
from dexter_lm.training.trainer import train

pytestmark = pytest.mark.usefixtures("one_torch_thread")


class _Payload:
    """Unpickling this runs ``os.system``: the attack a crafted checkpoint would carry."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    return make_synthetic_dataset(tmp_path_factory.mktemp("data"), 3, 8, 300, seed=3)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory, data_dir):
    """A tiny run stopped after 2 steps (one checkpoint), copied by each test."""
    run = tmp_path_factory.mktemp("runs") / "run"
    cfg = tiny_run_config(train__steps=4, train__save_every=2)
    train(cfg, data_dir, run, progress=False, stop_after=2)
    return run


def _copy(run_dir: Path, tmp_path: Path) -> tuple[Path, Path]:
    run = tmp_path / "run"
    shutil.copytree(run_dir, run, symlinks=True)
    return run, (run / "checkpoints" / "last").resolve() / "training_state"


def _resume(run: Path, data: Path) -> list[str]:
    return ["train", "--data", str(data), "--output-dir", str(run), "--resume", "--no-progress"]


@pytest.mark.parametrize("name", ["optimizer.pt", "scheduler.pt", "rng_state_0.pt"])
@pytest.mark.parametrize("form", ["torch_zip", "pickle_2", "pickle_4"])
def test_a_crafted_pickle_in_a_checkpoint_runs_nothing(run_dir, data_dir, tmp_path, capsys,
                                                        name, form):  # fmt: skip
    run, state = _copy(run_dir, tmp_path)
    marker = tmp_path / "pwned"
    payload = {"state": _Payload(marker), "param_groups": []}
    if form == "torch_zip":
        torch.save(payload, state / name)
    else:  # a plain pickle, as torch.save's legacy format
        (state / name).write_bytes(pickle.dumps(payload, protocol=int(form[-1])))
    assert main(_resume(run, data_dir)) == 2
    err = capsys.readouterr().err
    assert not marker.exists(), "the checkpoint ran code"
    assert f"{state / name}" in err and "refused" in err and "could run code" in err
    assert "Traceback" not in err
    # what was refused: the os.system global (protocol 4 is stopped earlier, at its framing)
    assert ("posix.system" if form != "pickle_4" else "Unsupported operand") in err


@pytest.mark.parametrize("name", ["optimizer.pt", "scheduler.pt", "rng_state_0.pt"])
def test_a_truncated_training_state_is_named(run_dir, data_dir, tmp_path, capsys, name):
    run, state = _copy(run_dir, tmp_path)
    data = (state / name).read_bytes()
    (state / name).write_bytes(data[: len(data) // 2])
    assert main(_resume(run, data_dir)) == 2
    err = capsys.readouterr().err
    assert f"{state / name}' is unreadable (truncated or corrupt" in err
    assert "Traceback" not in err


def test_truncated_model_weights_and_state_json_are_named(run_dir, data_dir, tmp_path, capsys):
    run, state = _copy(run_dir, tmp_path)
    weights = state.parent / "pretrained_model" / "model.safetensors"
    data = weights.read_bytes()
    weights.write_bytes(data[: len(data) - 1000])
    assert main(_resume(run, data_dir)) == 2
    err = capsys.readouterr().err
    assert f"model weights '{weights}' are unreadable (truncated or corrupt" in err
    weights.write_bytes(data)
    (state / "training_state.json").write_text('{"step": 2, "see')
    assert main(_resume(run, data_dir)) == 2
    assert "unreadable training state" in capsys.readouterr().err


def test_resume_on_another_dataset_is_refused(run_dir, tmp_path, capsys):
    run, _ = _copy(run_dir, tmp_path)
    other = make_synthetic_dataset(tmp_path / "other", 3, 8, 300, seed=4)  # same shape
    assert main(_resume(run, other)) == 2
    err = capsys.readouterr().err
    assert "was trained on another dataset" in err and "fingerprint" in err
    assert str(other) in err and "Traceback" not in err


def test_rng_state_is_plain_data_and_round_trips(tmp_path):
    random.seed(5)
    np.random.seed(6)
    torch.manual_seed(7)
    state = ckpt.rng_state()
    ckpt.save_state(state, tmp_path / "rng.pt")
    expected = (random.random(), np.random.rand(), torch.rand(1).item())
    ckpt.set_rng_state(ckpt.load_state(tmp_path / "rng.pt"))  # weights_only=True inside
    assert (random.random(), np.random.rand(), torch.rand(1).item()) == expected
    # a checkpoint written before: NumPy's state as a pickled uint32 array still loads
    np.random.seed(6)
    legacy = {"python": random.getstate(), "numpy": np.random.get_state(),
              "torch": torch.get_rng_state()}  # fmt: skip
    torch.save(legacy, tmp_path / "legacy.pt")
    first = np.random.rand()
    ckpt.set_rng_state(ckpt.load_state(tmp_path / "legacy.pt"))
    assert np.random.rand() == first
    assert not list(tmp_path.glob(".*tmp"))


def test_a_failed_checkpoint_save_leaves_nothing_half_written(tmp_path, data_dir, monkeypatch):
    """A full disk while saving: the error names the file, the previous checkpoint stays and
    no temporary checkpoint folder or file is left."""
    cfg = tiny_run_config(train__steps=4, train__save_every=2)
    run = tmp_path / "run"
    train(cfg, data_dir, run, progress=False, stop_after=2)
    real = torch.save

    def full_disk(obj, f, *a, **k):
        if str(f).find("scheduler.pt") >= 0:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(obj, f, *a, **k)

    monkeypatch.setattr(torch, "save", full_disk)
    with pytest.raises(OSError, match="scheduler.pt"):
        train(cfg, data_dir, run, progress=False, resume=True)
    assert (run / "checkpoints" / "last").resolve().name == "000002"
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["000002", "last"]
    assert not [p for p in run.rglob("*") if ".tmp" in p.name]
