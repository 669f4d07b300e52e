"""``DIR/eval_info.json``, ``DIR/summary.md`` and PNG plots from a list of verdicts.

``eval_info.json`` (schema version 1)::

    {
      "schema": "dexter_lm.eval_info/1",
      "protocol": "force" | "gravity",
      "settings": {protocol, sim and derive-rule numbers, enabled metrics},
      "aggregate": {"n", "n_success", "success_rate" (fraction in [0, 1]),
                    "all_six_rate", "any_of_six_rate" (gravity), "penetration_ok_rate",
                    "derived_stages_rate", "reasons": {reason: count}, "time_s_mean",
                    "joints_past_limits" (count judged with a joint past its limit, clamped
                    by the simulator), "joint_limit_excess_max" (radians),
                    <every enabled per-grasp metric: NaN-safe mean>,
                    <every enabled set metric: mean over objects>},
      "per_object": {object_id: {same keys as aggregate, "set_metrics": {...}}},
      "per_grasp_type": {grasp_type or "unknown": {same keys as aggregate}},
      "grasps": [per-grasp verdicts: grasp_id, object_id, scale, grasp_type, success, reason,
                 message, max_penetration, self_penetration, penetration_ok, all_six,
                 any_of_six (gravity), held_count, directions [{direction, translation (m),
                 rotation_deg, held}], n_steps, time_s, metrics {...}]
    }

``success`` is the protocol's verdict: force — pre-check passed and held in all six; gravity —
held in all six and penetration within the cap. ``any_of_six_rate`` is DextER's DexGYS count.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import numpy as np

from dexter_lm.geometry.convex_obj import load_convex_pieces
from dexter_lm.grasp.constants import POSE_DIM
from dexter_lm.io.atomic import atomic_write_bytes, atomic_write_text
from eval.metrics import REGISTRY, names
from eval.metrics.set_level import SetHelper
from eval.runner import nan_safe_mean

SCHEMA = "dexter_lm.eval_info/1"


def _rate(records: list[dict], key: str) -> float | None:
    vals = [bool(r.get(key)) for r in records if key in r]
    return float(np.mean(vals)) if vals else None


def summarize_records(records: list[dict]) -> dict:
    n = len(records)
    out: dict = {
        "n": n,
        "n_success": int(sum(bool(r.get("success")) for r in records)),
        "success_rate": float(np.mean([bool(r.get("success")) for r in records])) if n else 0.0,
        "all_six_rate": float(np.mean([bool(r.get("all_six")) for r in records])) if n else 0.0,
    }
    if any("any_of_six" in r for r in records):
        out["any_of_six_rate"] = float(np.mean([bool(r.get("any_of_six")) for r in records]))
        pen = [bool(r.get("penetration_ok")) for r in records]
        out["any_of_six_and_penetration_ok_rate"] = float(
            np.mean([bool(r.get("any_of_six")) and p for r, p in zip(records, pen)])
        )
    out["penetration_ok_rate"] = _rate(records, "penetration_ok")
    out["derived_stages_rate"] = _rate(records, "derived_stages")
    out["reasons"] = dict(Counter(r.get("reason") or "success" for r in records))
    # judged although a joint was past its limit (the simulator clamps it): say how many
    past = [r["joint_limit_excess"] for r in records if r.get("joint_limit_excess")]
    out["joints_past_limits"] = len(past)
    out["joint_limit_excess_max"] = max(past) if past else None
    out["time_s_mean"] = nan_safe_mean(r.get("time_s") for r in records)
    keys = sorted({k for r in records for k in (r.get("metrics") or {})})
    for k in keys:
        if k.endswith("_error"):
            continue
        out[k] = nan_safe_mean((r.get("metrics") or {}).get(k) for r in records)
    return out


def _valid_qpos(items) -> tuple[np.ndarray, list[str]]:
    rows, ids = [], []
    for it in items:
        q = None if it.qpos is None else np.asarray(it.qpos, dtype=np.float64).reshape(-1)
        if q is not None and q.shape == (POSE_DIM,) and np.isfinite(q).all():
            rows.append(q)
            ids.append(it.grasp_id)
    return (np.asarray(rows) if rows else np.zeros((0, POSE_DIM))), ids


def set_metrics_per_object(
    items, reference_items=None, enabled: tuple[str, ...] | None = None, feature_fn=None
) -> dict[str, dict]:
    """Run the enabled set metrics per object (reference metrics only with references).

    Grasps and references are grouped by (object, scale): a grasp of an object at one scale
    is never compared with references at another. The result is keyed by object id, or by
    ``"<object_id>@<scale>"`` for an object generated at several scales.
    """
    chosen = [n for n in names("set") if enabled is None or n in enabled]
    by_key: dict[tuple[str, float], list] = {}
    for it in items:
        by_key.setdefault((it.object_id, _scale_key(it.scale)), []).append(it)
    refs: dict[tuple[str, float], list] = {}
    for it in reference_items or []:
        refs.setdefault((it.object_id, _scale_key(it.scale)), []).append(it)
    scales: dict[str, int] = {}
    for obj, _ in by_key:
        scales[obj] = scales.get(obj, 0) + 1
    out: dict[str, dict] = {}
    for (obj, scale), group in by_key.items():
        gen, gen_ids = _valid_qpos(group)
        ref, ref_ids = _valid_qpos(refs.get((obj, scale), []))
        helper = SetHelper(None, feature_fn)
        res: dict = {}
        for name in chosen:
            metric = REGISTRY[name]
            if len(gen) == 0 or (metric.needs_reference and len(ref) == 0):
                continue
            if name == "contact_map":
                helper.pieces = load_convex_pieces(group[0].object_path, group[0].scale)
            try:
                res.update(metric.fn(gen, ref, gen_ids, ref_ids, helper))
            except Exception as err:
                res[f"{name}_error"] = f"{type(err).__name__}: {err}"
        out[obj if scales[obj] == 1 else f"{obj}@{scale:g}"] = res
    return out


def _scale_key(scale: float) -> float:
    # scales come from float32 parquet columns and float64 tables: compare them to 1e-6
    return round(float(scale), 6)


def build_info(
    records: list[dict],
    settings: dict,
    set_metrics: dict[str, dict] | None = None,
) -> dict:
    per_object: dict[str, dict] = {}
    per_type: dict[str, list] = {}
    by_obj: dict[str, list] = {}
    for r in records:
        by_obj.setdefault(r["object_id"], []).append(r)
        per_type.setdefault(r.get("grasp_type") or "unknown", []).append(r)
    for obj, recs in by_obj.items():
        per_object[obj] = summarize_records(recs)
        if set_metrics and obj in set_metrics:
            per_object[obj]["set_metrics"] = set_metrics[obj]
        elif set_metrics:
            at = {k.split("@", 1)[1]: v for k, v in set_metrics.items() if k.startswith(obj + "@")}
            if at:
                per_object[obj]["set_metrics"] = at  # per scale
    aggregate = summarize_records(records)
    keys: list[str] = []
    if set_metrics:
        keys = sorted({k for v in set_metrics.values() for k in v if not k.endswith("_error")})
        for k in keys:
            aggregate[k] = nan_safe_mean(v.get(k) for v in set_metrics.values())
    return {
        "schema": SCHEMA,
        "protocol": settings.get("protocol"),
        "settings": settings,
        "aggregate": aggregate,
        "per_object": per_object,
        "per_grasp_type": {k: summarize_records(v) for k, v in per_type.items()},
        "set_metric_keys": keys,
        "grasps": records,
    }


def _atomic_write(path: Path, data: bytes | str) -> None:
    if isinstance(data, str):
        atomic_write_text(path, data)
    else:
        atomic_write_bytes(path, data)


def markdown_summary(info: dict) -> str:
    proto = info["protocol"]
    lines = [f"# Evaluation ({proto} protocol)", ""]
    cols = ["n", "success_rate", "all_six_rate"]
    if proto == "gravity":
        cols += ["any_of_six_rate"]
    cols += ["penetration_ok_rate", "max_penetration_mm", "q1", "contact_count"]
    cols = [c for c in cols if c in info["aggregate"]]
    lines.append("| object | " + " | ".join(cols) + " |")
    lines.append("|---" * (len(cols) + 1) + "|")

    def fmt(v):
        if v is None:
            return "–"
        if isinstance(v, float):
            return f"{v:.3f}"
        return str(v)

    rows = list(info["per_object"].items()) + [("**all**", info["aggregate"])]
    for name, summary in rows:
        lines.append(f"| {name} | " + " | ".join(fmt(summary.get(c)) for c in cols) + " |")
    lines += ["", "Failure reasons: " + ", ".join(
        f"{k} {v}" for k, v in sorted(info["aggregate"]["reasons"].items()))]  # fmt: skip
    agg = info["aggregate"]
    if agg.get("joints_past_limits"):
        lines += ["", f"Warning: {agg['joints_past_limits']} grasp(s) have joints past the "
                  f"hand's limits (up to {agg['joint_limit_excess_max']:.3f} rad); the simulator "
                  "clamps them, so those verdicts are of the nearest pose the hand can take "
                  "(grasps too far past are refused: reason joint_limits)."]  # fmt: skip
    lost = agg["reasons"].get("worker_lost", 0)
    if lost:
        lines += ["", f"Warning: {lost} grasp(s) lost their worker process twice and were not "
                  "judged; rerun the same command to judge them."]  # fmt: skip
    lines += _per_type_lines(info, fmt)
    set_keys = info.get("set_metric_keys", [])
    if set_keys:
        lines += ["", "Set metrics (mean over objects): " + ", ".join(
            f"{k} {fmt(info['aggregate'][k])}" for k in set_keys)]  # fmt: skip
    return "\n".join(lines) + "\n"


TYPE_COLUMNS = ("n", "success_rate", "type_fidelity", "type_link_recall", "naturalness")


def _per_type_lines(info: dict, fmt) -> list[str]:
    """The per-grasp-type table (success, type fidelity, naturalness), when grasps have types."""
    groups = info.get("per_grasp_type", {})
    if not groups or set(groups) == {"unknown"}:
        return []
    cols = [c for c in TYPE_COLUMNS if any(c in g for g in groups.values())]
    lines = ["", "| grasp type | " + " | ".join(cols) + " |", "|---" * (len(cols) + 1) + "|"]
    for name in sorted(groups):
        lines.append(f"| {name} | " + " | ".join(fmt(groups[name].get(c)) for c in cols) + " |")
    return lines


def write_plots(out_dir: Path, info: dict) -> list[Path]:
    # matplotlib only when plotting; its file backend must be chosen before pyplot loads
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for key, fname, title in (
        ("per_object", "success_by_object.png", "success by object"),
        ("per_grasp_type", "success_by_grasp_type.png", "success by grasp type"),
    ):
        groups = info[key]
        names = list(groups)
        fig, ax = plt.subplots(figsize=(max(4, 1.2 * len(names) + 2), 3.5))
        x = np.arange(len(names))
        ax.bar(x - 0.2, [groups[n]["success_rate"] for n in names], 0.4, label="success")
        if info["protocol"] == "gravity":
            ax.bar(x + 0.2, [groups[n].get("any_of_six_rate", 0) for n in names], 0.4,
                   label="≥1 of 6")  # fmt: skip
        ax.set_xticks(x, [n[:24] for n in names], rotation=20, ha="right", fontsize=8)
        ax.set_ylim(0, 1)
        ax.set_ylabel("rate")
        ax.set_title(f"{title} ({info['protocol']})")
        ax.legend(fontsize=8)
        fig.tight_layout()
        path = out_dir / fname
        fig.savefig(path, dpi=100)
        plt.close(fig)
        paths.append(path)
    pen = [r.get("max_penetration") for r in info["grasps"]]
    pen = [p * 1e3 for p in pen if isinstance(p, (int, float)) and np.isfinite(p)]
    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.hist(pen, bins=40, color="tab:red")
    ax.set_xlabel("max hand-into-object penetration (mm)")
    ax.set_ylabel("grasps")
    ax.set_title("penetration")
    fig.tight_layout()
    path = out_dir / "penetration_hist.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    paths.append(path)
    return paths


def write_report(out_dir: str | Path, info: dict, plots: bool = True) -> dict[str, Path]:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    files = {"eval_info": out_dir / "eval_info.json", "summary": out_dir / "summary.md"}
    _atomic_write(files["eval_info"], json.dumps(info, indent=1, allow_nan=True))
    _atomic_write(files["summary"], markdown_summary(info))
    if plots:
        for p in write_plots(out_dir, info):
            files[p.stem] = p
    return files
