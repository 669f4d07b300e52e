"""The metric registry: what a metric is and how one is registered (see ``eval.metrics``)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass
class GraspContext:
    scene: Any  # eval.scene.GraspScene
    grasp: np.ndarray  # (29,)
    proximity: Any  # dexter_lm.hand.contact.ProximityResult for this one grasp
    sim: dict | None  # eval.protocols.run_protocol output, None when not simulated
    verdict: dict


@dataclass(frozen=True)
class Metric:
    name: str
    kind: str  # "grasp" | "set"
    fn: Callable
    help: str
    needs_reference: bool = False


REGISTRY: dict[str, Metric] = {}


def register(name: str, kind: str, help: str, needs_reference: bool = False):
    if kind not in ("grasp", "set"):
        raise ValueError(f"kind: must be 'grasp' or 'set', got {kind!r}")

    def wrap(fn: Callable) -> Callable:
        REGISTRY[name] = Metric(name, kind, fn, help, needs_reference)
        return fn

    return wrap
