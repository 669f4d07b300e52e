"""Python API of the evaluator.

from eval.api import SuccessTest, evaluate_grasps

test = SuccessTest(pieces)                     # or SuccessTest.from_mesh(path, scale)
verdict = test.check(qpos)                     # (29,) or Grasp; pregrasp/squeeze optional
verdict.success, verdict.reason, verdict.record

info = evaluate_grasps(table, protocol="force", workers=2, out_dir="runs/eval")
info["aggregate"]["success_rate"]
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dexter_lm.geometry.convex_obj import load_convex_pieces
from dexter_lm.grasp.grasp import Grasp
from dexter_lm.grasp.table import GraspTable, read_grasp_table
from dexter_lm.parallel import Backend
from eval.derive import DeriveRule
from eval.judge import EvalItem, judge_grasp
from eval.metrics import resolve
from eval.protocols import ProtocolConfig
from eval.render import render_records
from eval.report import build_info, set_metrics_per_object, write_report
from eval.runner import evaluate_items, items_from_table, read_items
from eval.scene import GraspScene, Pieces, SimOptions


@dataclass
class Verdict:
    success: bool
    reason: str | None  # None on success
    record: dict  # the full per-grasp result (directions, penetration, metrics, …)

    def __bool__(self) -> bool:
        return self.success


class SuccessTest:
    """The simulator's success test for candidates on one object (the data engine calls this).

    The scene compiles once; each :meth:`check` resets it fully, so the verdict of a
    candidate never depends on the ones checked before it.
    """

    def __init__(
        self,
        pieces: Pieces | GraspScene,
        protocol: str | ProtocolConfig = "force",
        rule: DeriveRule = DeriveRule(),
        metrics: tuple[str, ...] = (),
        sim_options: SimOptions = SimOptions(visual_meshes=False),
        object_id: str = "object",
    ) -> None:
        self.scene = pieces if isinstance(pieces, GraspScene) else GraspScene(pieces, sim_options)
        self.config = protocol if isinstance(protocol, ProtocolConfig) else ProtocolConfig(protocol)
        self.rule, self.metrics, self.object_id = rule, tuple(metrics), object_id
        self._count = 0

    @classmethod
    def from_mesh(cls, path: str | Path, scale: float = 1.0, **kwargs) -> SuccessTest:
        return cls(load_convex_pieces(path, scale), **kwargs)

    def check(
        self,
        grasp: np.ndarray | Grasp,
        pregrasp: np.ndarray | None = None,
        squeeze: np.ndarray | None = None,
        grasp_id: str | None = None,
    ) -> Verdict:
        """Judge one grasp: a (29,) pose (NaN allowed → failed verdict) or a 1-row Grasp."""
        if isinstance(grasp, Grasp):
            if len(grasp) != 1:
                raise ValueError(f"grasp: check() takes one grasp, got {len(grasp)}")
            pregrasp = grasp.pregrasp_qpos[0] if grasp.pregrasp_qpos is not None else pregrasp
            squeeze = grasp.squeeze_qpos[0] if grasp.squeeze_qpos is not None else squeeze
            grasp = grasp.qpos[0]
        self._count += 1
        item = EvalItem(
            grasp_id=grasp_id or f"candidate_{self._count}",
            object_id=self.object_id,
            object_path="",
            scale=1.0,
            qpos=grasp,
            pregrasp=pregrasp,
            squeeze=squeeze,
        )
        rec = judge_grasp(self.scene, item, self.config, self.rule, self.metrics)
        return Verdict(bool(rec["success"]), rec["reason"], rec)


def evaluate_grasps(
    grasps: GraspTable | list[EvalItem] | str | Path,
    protocol: str = "force",
    *,
    workers: int = 1,
    out_dir: str | Path | None = None,
    metrics: list[str] | None = None,
    disable: list[str] | None = None,
    reference: GraspTable | list[EvalItem] | str | Path | None = None,
    rule: DeriveRule = DeriveRule(),
    config: ProtocolConfig | None = None,
    progress: bool = False,
    render: int = 0,
    feature_fn=None,
    start_method: str | None = None,
    sim_options: SimOptions | None = None,
    backend: Backend | None = None,
) -> dict:
    """Judge a grasp table (object, path or list of items); returns the ``eval_info`` dict.

    With ``out_dir`` the run resumes (judged grasps are skipped) and the report files are
    written there. ``sim_options`` (default: the exact geometry, ``SimOptions.preset("exact")``)
    may pick the cheaper collision preset (``SimOptions.preset("fast")``, docs/scale.md);
    ``backend`` runs the workers on Ray (:class:`dexter_lm.parallel.Backend`).
    """
    sim_options = sim_options or SimOptions(visual_meshes=False)
    items = _as_items(grasps)
    ref_items = _as_items(reference) if reference is not None else None
    enabled = resolve(metrics, disable)
    config = config or ProtocolConfig(protocol)
    records = evaluate_items(
        items, config, rule=rule, metrics=enabled, workers=workers, out_dir=out_dir,
        progress=progress, start_method=start_method, sim_options=sim_options, backend=backend,
    )  # fmt: skip
    sets = set_metrics_per_object(items, ref_items, enabled, feature_fn)
    settings = {
        "protocol": config.name,
        "protocol_config": vars(config) | {"stops_early": config.stops_early},
        "sim": vars(sim_options),
        "derive_rule": vars(rule),
        "metrics": list(enabled),
        "workers": workers,
        "reference": reference is not None,
    }
    info = build_info(records, settings, sets)
    if out_dir is not None:
        if render > 0:
            try:
                paths = render_records(items, records, out_dir, render)
                info["renders"] = [str(p.relative_to(out_dir)) for p in paths]
            except Exception as err:  # no GL on this machine: the evaluation still stands
                info["renders_error"] = f"{type(err).__name__}: {err}"
        write_report(out_dir, info)
    return info


def _as_items(grasps) -> list[EvalItem]:
    if isinstance(grasps, (str, Path)):
        return read_items(grasps)
    if isinstance(grasps, GraspTable):
        return items_from_table(grasps)
    items = list(grasps)
    if items and not isinstance(items[0], EvalItem):
        raise ValueError(
            f"grasps: expected a GraspTable, a path or EvalItems, got {type(items[0])}"
        )
    return items


__all__ = ["SuccessTest", "Verdict", "evaluate_grasps", "EvalItem", "read_grasp_table"]
