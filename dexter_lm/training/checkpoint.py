"""Checkpoints in the lerobot layout, written atomically::

    RUN/checkpoints/<step:06d>/pretrained_model/   model (safetensors) + config, processor
                                                   (tokenizer, grasp_tokenizer.json with the
                                                   normalization stats), stats.json,
                                                   run_config.yaml
    RUN/checkpoints/<step:06d>/training_state/     optimizer.pt, scheduler.pt,
                                                   rng_state_<rank>.pt, training_state.json
    RUN/checkpoints/last -> <step:06d>

A checkpoint is assembled under a temporary name and renamed into place, and ``last`` is
switched with an atomic rename too, so a kill at any moment leaves the previous one usable.
"""

from __future__ import annotations

import json
import os
import random
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dexter_lm.io.atomic import atomic_write_json

CHECKPOINTS = "checkpoints"
LAST = "last"
MODEL_DIR = "pretrained_model"
STATE_DIR = "training_state"


def step_dir(run_dir: Path, step: int) -> Path:
    return Path(run_dir) / CHECKPOINTS / f"{step:06d}"


def tmp_dir(run_dir: Path, step: int) -> Path:
    return Path(run_dir) / CHECKPOINTS / f".tmp-{step:06d}"


def rng_state() -> dict[str, Any]:
    state = {
        "python": random.getstate(),
        "numpy": np.random.get_state(),
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def finalize(run_dir: Path, step: int, keep: int = 0) -> Path:
    """Rename the assembled temporary checkpoint into place and point ``last`` at it."""
    root = Path(run_dir) / CHECKPOINTS
    final = step_dir(run_dir, step)
    if final.exists():
        shutil.rmtree(final)
    os.replace(tmp_dir(run_dir, step), final)
    link_tmp = root / f".{LAST}.tmp"
    if link_tmp.is_symlink() or link_tmp.exists():
        link_tmp.unlink()
    os.symlink(final.name, link_tmp)
    os.replace(link_tmp, root / LAST)
    if keep > 0:
        steps = sorted(p for p in root.iterdir() if p.name.isdigit())
        for old in steps[:-keep]:
            shutil.rmtree(old)
    return final


def last_checkpoint(run_dir: str | Path) -> Path | None:
    link = Path(run_dir) / CHECKPOINTS / LAST
    if not link.exists():
        return None
    return link.resolve()


def write_json(path: Path, data: dict[str, Any]) -> None:
    atomic_write_json(path, data)


def read_training_state(ckpt: Path) -> dict[str, Any]:
    path = Path(ckpt) / STATE_DIR / "training_state.json"
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"checkpoint {str(ckpt)!r}: unreadable training state ({exc})") from None
