"""Task functions for the Ray backend's tests, in a module of their own that imports nothing
heavy: each Ray worker imports it when it starts, and a worker that had to import the test
module (MuJoCo, torch) would take seconds longer to start."""

from __future__ import annotations

import os
import signal
from pathlib import Path


def task(arg: tuple[str, str]) -> str:
    """``("ok", x)`` → x; ``("die_once", marker)`` → SIGKILL its process the first time (the
    marker file remembers); ``("raise", msg)``."""
    kind, value = arg
    if kind == "die_once" and not Path(value).exists():
        Path(value).write_text(str(os.getpid()))
        os.kill(os.getpid(), signal.SIGKILL)
    if kind == "raise":
        raise ValueError(value)
    return f"done {value}"


def die_always(arg: tuple[str, str]) -> str:
    if arg[0] == "die":
        os.kill(os.getpid(), signal.SIGKILL)
    return f"done {arg[1]}"


def broken_init() -> None:
    raise RuntimeError("no such scene")
