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

A checkpoint is data, never code: the ``.pt`` files hold only tensors and plain values (the
RNG states are stored as lists and tensors, not as pickled NumPy objects) and are read with
``torch.load(weights_only=True)``, which refuses any other Python object, so a crafted file
cannot run code on ``--resume``; a file that is truncated, corrupt or refused is a
``ValueError`` naming it. ``training_state.json`` also records a fingerprint of the training
split, so resuming on a different dataset is refused rather than silently mixed.
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import random
import shutil
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

try:
    from numpy._core.multiarray import _reconstruct
except ImportError:  # NumPy 1
    from numpy.core.multiarray import _reconstruct

from dexter_lm.io.atomic import atomic_path, atomic_write_json

CHECKPOINTS = "checkpoints"
LAST = "last"
MODEL_DIR = "pretrained_model"
STATE_DIR = "training_state"


def step_dir(run_dir: Path, step: int) -> Path:
    return Path(run_dir) / CHECKPOINTS / f"{step:06d}"


def tmp_dir(run_dir: Path, step: int) -> Path:
    return Path(run_dir) / CHECKPOINTS / f".tmp-{step:06d}"


def rng_state() -> dict[str, Any]:
    """Every RNG's state as tensors, ints and floats only (what ``weights_only`` loads)."""
    version, internal, gauss = random.getstate()
    name, keys, pos, has_gauss, cached = np.random.get_state()
    state: dict[str, Any] = {
        "python": [int(version), [int(x) for x in internal], gauss],
        "numpy": {
            "name": str(name),
            "keys": torch.from_numpy(np.asarray(keys, dtype=np.int64)),
            "pos": int(pos),
            "has_gauss": int(has_gauss),
            "cached_gaussian": float(cached),
        },
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    """Restore :func:`rng_state` (or the pickled tuples of checkpoints written before it)."""
    py = state["python"]
    random.setstate((int(py[0]), tuple(int(x) for x in py[1]), py[2]))
    npy = state["numpy"]
    if isinstance(npy, dict):
        keys = np.asarray(npy["keys"].numpy(), dtype=np.uint32)
        npy = (npy["name"], keys, npy["pos"], npy["has_gauss"], npy["cached_gaussian"])
    np.random.set_state(npy)
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_state(obj: Any, path: Path) -> None:
    """``torch.save`` of a state made of tensors and plain values, atomically."""
    with atomic_path(path) as tmp:
        try:
            torch.save(obj, tmp)
        except RuntimeError as exc:  # torch reports a failed write (a full disk) this way
            raise OSError(f"cannot write {str(path)!r}: {exc}") from exc


# Checkpoints written before the RNG states were stored as lists hold NumPy's state as a
# pickled uint32 array: these let ``weights_only`` rebuild such arrays (numbers only; an
# object array would need further globals and is still refused).
_LEGACY_NUMPY = [_reconstruct, np.ndarray, np.dtype, np.dtypes.UInt32DType]


def load_state(path: Path) -> Any:
    """Read a ``.pt`` training-state file with ``torch.load(weights_only=True)``.

    Raises ValueError naming the file when it is missing, truncated or corrupt, or holds
    anything but tensors and plain values (which is refused unread: unpickling arbitrary
    objects can run code).
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"checkpoint: {str(path)!r} is missing")
    try:
        with torch.serialization.safe_globals(_LEGACY_NUMPY):
            return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        detail = _refusal_detail(str(exc))
        raise ValueError(
            f"checkpoint: {str(path)!r} refused: it holds Python objects other than tensors "
            f"and plain values ({detail}); loading them could run code, so it was not loaded. "
            "A checkpoint from another source cannot be trusted; resume from one this program "
            "wrote"
        ) from None
    except (RuntimeError, EOFError, OSError, zipfile.BadZipFile, ValueError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ValueError(
            f"checkpoint: {str(path)!r} is unreadable (truncated or corrupt: {first})"
        ) from None


def _refusal_detail(message: str) -> str:
    for line in message.splitlines():
        if "GLOBAL" in line or "Unsupported" in line:
            return line.strip()
    return "an unsupported pickle instruction"


def check_weights(path: Path) -> None:
    """ValueError naming ``path`` unless it is a complete safetensors file (header and every
    tensor's bytes present): a truncated or corrupt file is caught before a model is built."""
    from safetensors import safe_open

    try:
        with safe_open(str(path), framework="pt") as f:
            f.keys()
    except Exception as exc:  # safetensors raises its own error type for every corruption
        raise ValueError(f"model weights {str(path)!r} are unreadable (truncated or corrupt: "
                         f"{exc})") from None  # fmt: skip


def data_fingerprint(object_ids: list[str], actions: np.ndarray, instructions: list) -> str:
    """A digest of a training split's rows: which objects, grasps and instructions."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(actions, dtype="<f8").tobytes())
    h.update("\x1f".join(object_ids).encode())
    h.update(json.dumps(instructions).encode())
    return h.hexdigest()[:16]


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
