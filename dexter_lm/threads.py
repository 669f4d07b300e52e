"""How many torch threads generation uses.

The shipped model is a few million parameters: one decoding step is a handful of small matrix
products, too small to split across cores. Extra OpenMP threads then only spin-wait, and on a
loaded machine they make sampling and refinement several times slower (docs/benchmarks.md).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

import torch

# below this many parameters a CPU model decodes fastest on one thread
SMALL_MODEL_PARAMS = 20_000_000


def available_cores() -> int:
    """The CPUs this process may run on (its affinity where the system tells it)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def auto_threads(model: torch.nn.Module) -> int | None:
    """1 for a small model on CPU, None (leave torch's setting) otherwise."""
    params = next(model.parameters(), None)
    if params is None or params.device.type != "cpu":
        return None
    n = sum(p.numel() for p in model.parameters())
    return 1 if n < SMALL_MODEL_PARAMS else None


@contextmanager
def torch_threads(n: int | None) -> Iterator[None]:
    """Run the block on ``n`` torch threads (None or 0: unchanged), then restore the count."""
    if not n:
        yield
        return
    if n < 0:
        raise ValueError(f"threads: must be >= 0, got {n}")
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)
