"""Pluggable metrics. Each has a name, a kind and a switch (``--no-NAME`` on the command line).

- per-grasp metrics (``kind="grasp"``) run in the worker right after a grasp is judged and see
  a :class:`GraspContext` (scene, grasp, proximity result, simulation result);
- set metrics (``kind="set"``) run once per object in the report over all judged grasps of
  that object (diversity), optionally against reference grasps (Chamfer, contact map,
  coverage, P-FID).

Register a new one with :func:`register`; it is then enabled by default and switchable.
"""

from __future__ import annotations

from eval.metrics import grasp_level, set_level, taxonomy  # noqa: F401  (importing registers them)
from eval.metrics.registry import REGISTRY, GraspContext, Metric, register

__all__ = ["REGISTRY", "GraspContext", "Metric", "grasp_metrics", "names", "register", "resolve"]


def names(kind: str | None = None) -> tuple[str, ...]:
    return tuple(k for k, m in REGISTRY.items() if kind is None or m.kind == kind)


def resolve(enabled: list[str] | None, disabled: list[str] | None) -> tuple[str, ...]:
    """Metric names to run: ``enabled`` (all if None) minus ``disabled``; unknown → ValueError."""
    chosen = list(REGISTRY) if not enabled else list(enabled)
    for name in chosen + list(disabled or []):
        if name not in REGISTRY:
            raise ValueError(f"metrics: unknown metric {name!r}; known: {sorted(REGISTRY)}")
    return tuple(n for n in chosen if n not in set(disabled or []))


def grasp_metrics(ctx: GraspContext, enabled: tuple[str, ...] | None) -> dict:
    """Run the enabled per-grasp metrics; each returns a dict of floats merged into one."""
    out: dict = {}
    for name, metric in REGISTRY.items():
        if metric.kind != "grasp" or (enabled is not None and name not in enabled):
            continue
        try:
            out.update(metric.fn(ctx))
        except Exception as err:  # one metric failing must not lose the verdict
            out[f"{name}_error"] = f"{type(err).__name__}: {err}"
    return out
