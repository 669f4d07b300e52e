"""``dexter bench --docs``: the figures table of a docs page is written from a real run, the
rows of benchmarks left out are kept, and a page without markers is refused before any
benchmark runs."""

import json

from dexter_lm.cli import main
from dexter_lm.cli.bench_docs import TABLE_BEGIN, TABLE_END

OLD_SYNTH = (
    "| `synthesis` | 1.00 validated/s over 2 workers (9 of 99 attempts kept, pool start "
    "included) | 0.50 of the target | ≥ 2 validated/s | missed | 0.50 | 2026-01-01 |"
)
OLD_TRAIN = "| `training` | 1 tokens/s | – | – | | 9.99 | 2026-01-01 |"


def _page(tmp_path):
    doc = tmp_path / "bench.md"
    head = f"# Bench\n\nbefore\n\n{TABLE_BEGIN}\n| benchmark | figure |\n|---|---|\n"
    doc.write_text(f"{head}{OLD_TRAIN}\n{OLD_SYNTH}\n{TABLE_END}\n\nafter\n", encoding="utf-8")
    return doc


def test_bench_docs_writes_the_run_and_keeps_the_rest(tmp_path, capsys):
    doc = _page(tmp_path)
    assert main(["bench", "--only", "training", "--threads", "1", "--docs", str(doc)]) == 0
    out = json.loads(capsys.readouterr().out)
    text = doc.read_text(encoding="utf-8")
    assert text.startswith("# Bench\n\nbefore\n\n") and text.endswith("\n\nafter\n")
    block = text.split(TABLE_BEGIN)[1].split(TABLE_END)[0]
    rows = [r for r in block.splitlines() if r.startswith("| `")]
    # this run's row replaces the old one, in the benchmarks' order; synthesis is kept as it was
    assert [r.split("`")[1] for r in rows] == ["training", "synthesis"]
    assert rows[1] == OLD_SYNTH and OLD_TRAIN not in block
    fig = out["training"]
    assert f"{fig['tokens_per_s']:,.0f} tokens/s" in rows[0]
    assert f"| {out['load_average_1min']:.2f} |" in rows[0]


def test_bench_docs_refuses_a_page_without_markers_first(tmp_path, capsys):
    doc = tmp_path / "plain.md"
    doc.write_text("# no table here\n", encoding="utf-8")
    assert main(["bench", "--only", "synthesis", "--docs", str(doc)]) == 2
    err = capsys.readouterr().err
    assert "plain.md" in err and "markers" in err
    assert doc.read_text(encoding="utf-8") == "# no table here\n"
    assert main(["bench", "--only", "synthesis", "--docs", str(tmp_path / "gone.md")]) == 2
    assert "not found" in capsys.readouterr().err


def test_bench_docs_keeps_figures_a_skipped_benchmark_cannot_replace(tmp_path, capsys):
    from dexter_lm.cli.bench_cmd import BENCHMARKS, TARGETS
    from dexter_lm.cli.bench_docs import write_docs

    old_eval = "| `evaluation` | 4.7 grasps/s | overhead ratio 0.86 | – | | 0.48 | 2026-01-01 |"
    doc = tmp_path / "bench.md"
    doc.write_text(f"{TABLE_BEGIN}\n{old_eval}\n{TABLE_END}\n", encoding="utf-8")
    skipped = {"skipped": "no DexGraspNet sample (../shared/data/dexgraspnet)"}
    out = {"load_average_1min": 0.5, "evaluation": skipped, "contacts": skipped}
    write_docs(doc, out, TARGETS, BENCHMARKS, date="2026-02-02")
    rows = [r for r in doc.read_text(encoding="utf-8").splitlines() if r.startswith("| `")]
    # the old evaluation row stays; contacts, which had none, says why it has no figures
    assert rows == [old_eval, "| `contacts` | skipped: no DexGraspNet sample "
                    "(../shared/data/dexgraspnet) | – | – |  | 0.50 | 2026-02-02 |"]  # fmt: skip
