"""The figures table of ``dexter bench --docs FILE``: one row per benchmark that ran, written
between two marker comments of a docs page, so the page's figures come from a run, never typed
by hand. Rows of benchmarks that did not run (``--only``, or skipped for want of the DexGraspNet
sample) are kept as they were, each with the load average and date of its own run."""

from __future__ import annotations

import datetime
from pathlib import Path

from dexter_lm.io.marked_block import check_markers, replace_marked_block

TABLE_BEGIN = "<!-- dexter bench: figures (written by `dexter bench --docs`) -->"
TABLE_END = "<!-- end of dexter bench figures -->"
HEADER = (
    "| benchmark | figure | same-run baseline | target | | load (1 min) | run |\n"
    "|---|---|---|---|---|---|---|\n"
)


def _met(ok: bool) -> str:
    return "met" if ok else "missed"


def _cells(name: str, fig: dict, targets: dict[str, float]) -> tuple[str, str, str, str]:
    """(figure, baseline, target, verdict) of one benchmark's JSON."""
    if name == "generation":
        rate, target = fig["grasps_per_s"], targets["generation"]
        return (f"{rate:,.1f} grasps/s at batch {fig['batch_size']} on {fig['threads']} "
                f"thread(s)",
                f"{100 * fig['roofline_fraction']:.1f} % of a "
                f"{fig['matmul_roofline_gflops']:,.1f} GFLOP/s matmul roofline",
                f"≥ {target:g} grasps/s", _met(rate >= target))  # fmt: skip
    if name == "training":
        return (f"{fig['tokens_per_s']:,.0f} tokens/s, {fig['seconds_per_step']:.2f} s/step "
                f"at batch {fig['batch_size']}, peak {fig['peak_memory_mb'] / 1e3:.2f} GB",
                "–", "–", "")  # fmt: skip
    if name == "refinement":
        one, many = fig["refine_grasps_per_s"], fig["refine_grasps_per_s_workers"]
        target = targets["refinement"]
        return (f"{one:.1f} grasps/s in one process ({fig['refine_s_per_grasp']:.2f} s each; "
                f"{fig['polished']} of {fig['grasps']} polished), {many:.1f} grasps/s over "
                f"{fig['workers']} workers",
                f"{fig['refine_cost_vs_generation']:.1f} × the time of sampling them; "
                f"{fig['speedup_vs_baseline']:.1f} × the exact-query, serial-Q1 baseline "
                f"({fig['baseline_refine_grasps_per_s']:.1f} grasps/s)",
                f"≥ {target:g} grasps/s", _met(max(one, many) >= target))  # fmt: skip
    if name == "evaluation":
        rate, ratio = fig["grasps_per_second"], fig["overhead_ratio"]
        t = fig["target"]
        return (f"{rate:.1f} grasps/s over {fig['workers']} workers ({fig['n_grasps']} grasps, "
                f"{fig['total_mj_steps'] / max(fig['n_grasps'], 1):,.0f} MuJoCo steps each)",
                f"overhead ratio {ratio:.2f} (a bare mj_step replay over the evaluator)",
                f"≥ {t['grasps_per_second']:g} grasps/s; ratio ≥ {t['overhead_ratio']:g}",
                f"grasps/s {_met(rate >= t['grasps_per_second'])}; "
                f"ratio {_met(ratio >= t['overhead_ratio'])}")  # fmt: skip
    if name == "contacts":
        rate, target = fig["grasps_per_s"], targets["contacts"]
        return (f"{rate:,.0f} grasps/s over {fig['workers']} workers", "–",
                f"≥ {target:,g} grasps/s", _met(rate >= target))  # fmt: skip
    if name == "synthesis":
        rate, target = fig["validated_per_s"], targets["synthesis"]
        return (f"{rate:.2f} validated/s over {fig['workers']} workers ({fig['validated']} of "
                f"{fig['attempts']} attempts kept, pool start included)",
                f"{fig['ratio_to_target']:.2f} of the target", f"≥ {target:g} validated/s",
                _met(rate >= target))  # fmt: skip
    raise ValueError(f"no table row for benchmark {name!r}")


def figure_rows(out: dict, targets: dict[str, float], order: tuple[str, ...],
                date: str | None = None) -> dict[str, str]:  # fmt: skip
    """``dexter bench``'s JSON → {benchmark: table row} for the benchmarks that ran (a skipped
    one gets a row saying why)."""
    date = date or datetime.date.today().isoformat()
    load = f"{out['load_average_1min']:.2f}"
    rows = {}
    for name in order:
        if name not in out:
            continue
        fig = out[name]
        if "skipped" in fig:
            cells = (f"skipped: {fig['skipped']}", "–", "–", "")
        else:
            cells = _cells(name, fig, targets)
        rows[name] = "| " + " | ".join((f"`{name}`", *cells, load, date)) + " |"
    return rows


def _old_rows(path: Path) -> dict[str, str]:
    text = path.read_text(encoding="utf-8")
    block = text.split(TABLE_BEGIN, 1)[1].split(TABLE_END, 1)[0]
    rows = {}
    for line in block.splitlines():
        if line.startswith("| `"):
            rows[line.split("`", 2)[1]] = line
    return rows


def check_docs(path: Path) -> None:
    """Raise before any benchmark runs if ``path`` cannot take the table."""
    check_markers(path, TABLE_BEGIN, TABLE_END, "--docs", "figures")


def write_docs(path: Path, out: dict, targets: dict[str, float], order: tuple[str, ...],
               date: str | None = None) -> None:  # fmt: skip
    """Rewrite the figures table of ``path``: this run's rows, and the earlier rows of the
    benchmarks it did not run, in ``order``."""
    check_docs(path)
    old = _old_rows(path)
    new = figure_rows(out, targets, order, date)
    # a benchmark skipped here (no DexGraspNet sample) keeps the figures of a run that had it
    skipped = {n for n in new if "skipped" in out[n] and n in old}
    rows = {**old, **{n: r for n, r in new.items() if n not in skipped}}
    body = "".join(rows[n] + "\n" for n in order if n in rows)
    replace_marked_block(path, TABLE_BEGIN, TABLE_END, HEADER + body)
