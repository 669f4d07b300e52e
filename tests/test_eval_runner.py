"""Runner, report and CLI: worker independence, resumability, NaN safety, eval_info schema."""

from __future__ import annotations

import json

import numpy as np
import pytest
from eval_fixtures import WRAP_QPOS, away_qpos, cylinder_pieces, inside_qpos

from dexter_lm.cli import main
from dexter_lm.geometry.convex_obj import save_convex_pieces
from dexter_lm.grasp.grasp import Grasp
from dexter_lm.grasp.table import GraspTable, write_grasp_table
from eval.judge import EvalItem
from eval.protocols import ProtocolConfig
from eval.runner import evaluate_items, load_results, results_path

FAST = ("penetration", "contact")  # cheap per-grasp metrics keep these tests short


@pytest.fixture(scope="module")
def cylinder_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("obj") / "cylinder.obj"
    save_convex_pieces(path, cylinder_pieces())
    return path


def _items(path) -> list[EvalItem]:
    nan = WRAP_QPOS.copy()
    nan[3] = np.nan
    poses = {"wrap": WRAP_QPOS, "away": away_qpos(), "inside": inside_qpos(), "nan": nan}
    return [EvalItem(k, "cylinder", str(path), 1.0, q) for k, q in poses.items()]


def _verdicts(records):
    return [(r["grasp_id"], r["success"], r["reason"], r.get("held_count"),
             [d["translation"] for d in r.get("directions", [])]) for r in records]  # fmt: skip


def test_verdicts_do_not_depend_on_the_number_of_workers(cylinder_path):
    items = _items(cylinder_path)
    one = evaluate_items(items, metrics=FAST, workers=1, progress=False)
    two = evaluate_items(items, metrics=FAST, workers=2, progress=False, chunk_size=1)
    assert _verdicts(one) == _verdicts(two)  # bit-identical, not just the same booleans
    by_id = {r["grasp_id"]: r for r in one}
    assert by_id["wrap"]["success"] and not by_id["away"]["success"]
    assert by_id["inside"]["reason"] == "penetration"
    assert by_id["nan"]["reason"] == "non_finite"


def test_rerun_skips_judged_grasps(cylinder_path, tmp_path):
    items = _items(cylinder_path)
    first = evaluate_items(items[1:3], metrics=FAST, out_dir=tmp_path, progress=False)
    assert len(load_results(tmp_path, "force")) == 2
    # a second run over all four judges only the two new ones: the old records come back as-is
    second = evaluate_items(items[1:], metrics=FAST, out_dir=tmp_path, progress=False)
    lines = results_path(tmp_path, "force").read_text().splitlines()
    assert len(lines) == 3
    assert second[:2] == first
    assert [r["grasp_id"] for r in second] == ["away", "inside", "nan"]
    # a cut-off last line (killed run) is judged again rather than breaking the resume
    with results_path(tmp_path, "force").open("a") as f:
        f.write('{"grasp_id": "wr')
    assert len(load_results(tmp_path, "force")) == 3


def test_rerun_judges_a_changed_grasp_under_an_old_id(cylinder_path, tmp_path):
    """The same ids with one pose changed (the wrap replaced by the grasp inside the object):
    only that one is judged again, and its new verdict is the one returned."""
    from dataclasses import replace

    items = _items(cylinder_path)
    by_id = {it.grasp_id: it for it in items}
    first = evaluate_items([by_id["wrap"], by_id["away"]], metrics=FAST, out_dir=tmp_path,
                           progress=False)  # fmt: skip
    assert first[0]["success"]
    changed = replace(by_id["wrap"], qpos=by_id["inside"].qpos)
    second = evaluate_items([changed, by_id["away"]], metrics=FAST, out_dir=tmp_path,
                            progress=False)  # fmt: skip
    assert second[0]["reason"] == "penetration" and second[1] == first[1]
    assert len(results_path(tmp_path, "force").read_text().splitlines()) == 3


def test_rerun_with_other_metrics_judges_again(cylinder_path, tmp_path):
    """A verdict stored without a metric is not reused for a run that asks for it."""
    away = _items(cylinder_path)[1]
    first = evaluate_items([away], metrics=("penetration",), out_dir=tmp_path, progress=False)
    assert "contact_count" not in first[0]["metrics"]
    second = evaluate_items([away], metrics=FAST, out_dir=tmp_path, progress=False)
    assert "contact_count" in second[0]["metrics"]
    assert second[0]["success"] == first[0]["success"]
    again = evaluate_items([away], metrics=FAST, out_dir=tmp_path, progress=False)
    assert again == second and len(results_path(tmp_path, "force").read_text().splitlines()) == 2


def test_cli_writes_report_with_schema(cylinder_path, tmp_path, capsys):
    items = _items(cylinder_path)[1:]  # the cheap ones: away, inside (no NaN: tables refuse it)
    table = GraspTable(
        grasps=Grasp(np.stack([it.qpos for it in items[:2]])),
        object_id=["cylinder"] * 2,
        object_path=[str(cylinder_path)] * 2,
        object_scale=[1.0, 1.0],
        grasp_type=["large_diameter", None],
    )
    write_grasp_table(tmp_path / "g.parquet", table)
    out = tmp_path / "run"
    rc = main(["eval", str(tmp_path / "g.parquet"), "--out", str(out), "--quiet",
               "--no-q1", "--no-penetration-volume", "--no-pfid"])  # fmt: skip
    assert rc == 0
    info = json.loads((out / "eval_info.json").read_text())
    agg = info["aggregate"]
    assert agg["n"] == 2 and agg["n_success"] == 0
    assert agg["success_rate"] == 0.0  # both are known failures
    assert [g["success"] for g in info["grasps"]] == [False, False]
    assert "max_penetration_mm" in agg and "contact_distance_mm" in agg and "q1" not in agg
    assert "std_joints_rad" in agg  # set metric (diversity) over the object's grasps
    assert set(info["per_object"]) == {"cylinder"}
    assert set(info["per_grasp_type"]) == {"large_diameter", "unknown"}
    assert len(info["grasps"]) == 2 and info["settings"]["derive_rule"]["delta"] == 0.1
    for name in ("summary.md", "success_by_object.png", "success_by_grasp_type.png",
                 "penetration_hist.png"):  # fmt: skip
        assert (out / name).stat().st_size > 0
    assert "| cylinder |" in (out / "summary.md").read_text()
    assert main(["eval", str(tmp_path / "g.parquet"), "--out", str(out),
                 "--metrics", "nonsense"]) == 2  # fmt: skip
    assert "unknown metric 'nonsense'" in capsys.readouterr().err


def test_protocol_config_refuses_bad_values():
    with pytest.raises(ValueError, match="protocol"):
        ProtocolConfig("wind")
    with pytest.raises(ValueError, match="hold_time"):
        ProtocolConfig("force", hold_time=-1)
