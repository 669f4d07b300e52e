"""The ablation table of ``dexter probe --compare``: probe results side by side, with the design
each probed model was trained with (read from its run config), written into a docs page
between two marker comments so that the figures come from the probes, never typed by hand."""

from __future__ import annotations

import json
import re
from pathlib import Path

import yaml

from dexter_lm.io.marked_block import check_markers, replace_marked_block
from dexter_lm.io.paths import model_path

TABLE_BEGIN = "<!-- dexter probe: ablation (written by `dexter probe --compare ... --docs`) -->"
TABLE_END = "<!-- end of ablation -->"

# the training options that tell the designs apart, with their defaults (not shown); the layout
# is always shown
DESIGN_KEYS = (
    ("model", "action_layout", None),
    ("train", "bin_label_sigma", 0.0),
    ("data", "position_dropout", 0.5),
    ("data", "rotation_augment", "none"),
    ("data", "with_contacts", True),
    ("data", "shuffle_contacts", 1.0),  # a share since it was a flag: true is 1
    ("model", "num_visual_tokens", 64),  # the default size's
    ("model", "hidden_size", 256),
    ("model", "num_layers", 4),
    ("model", "point_normals", False),
    ("model", "retrieval", False),
    ("model", "numeric_bins", False),
    ("model", "contact_pointer", False),
    ("model", "pointer_relative", False),
    ("data", "grasp_type_prompt", 0.0),
    ("model", "contact_patches", 0),
    ("model", "actions_first", False),
    ("train", "preference_weight", 0.0),  # DPO on judged pairs beside the answer loss
    ("train", "preference_beta", 0.1),
    ("train", "init_from", None),  # a fine-tune: its steps are on top of that model's
)


def _load(path: Path) -> dict:
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"--compare: {str(path)!r} is not a probe.json ({e})") from None
    if "splits" not in data or "model" not in data:
        raise ValueError(f"--compare: {str(path)!r} is not a probe.json (no splits/model)")
    return data


def design(model_dir: str | Path) -> tuple[str, int | str | None]:
    """A model's design in words (the options that differ from the paper's format) and its
    training steps (``"800 of 1600"`` for a checkpoint before the run's end), from the run
    config saved with it."""
    cfg_path = Path(model_dir) / "run_config.yaml"
    if not cfg_path.is_file():
        return "?", None
    cfg = yaml.safe_load(cfg_path.read_text(encoding="utf-8")) or {}
    parts = []
    for section, key, off in DESIGN_KEYS:
        value = (cfg.get(section) or {}).get(key)
        if key == "action_layout":
            value = value or "dexter29"
        if value is None or value == off:
            continue
        if key in ("contact_pointer", "pointer_relative", "contact_patches") and not (
            (cfg.get("data") or {}).get("with_contacts", True)
        ):
            continue  # without contacts there is no pointer and no patch
        if key == "action_layout":
            parts.append(str(value))
        elif key == "with_contacts":
            parts.append("w/o ER")
        elif key == "init_from":
            path = model_path(value)
            name = "the shipped model" if path is None else path.name
            parts.append(f"fine-tuned from {name}")
        elif key == "shuffle_contacts":
            parts.append(f"contact order shuffled {float(value):g}")
        elif isinstance(value, bool):
            parts.append(key.replace("_", " "))
        else:
            parts.append(f"{key.replace('_', ' ')} {value:g}" if isinstance(value, float)
                         else f"{key.replace('_', ' ')} {value}")  # fmt: skip
    steps = (cfg.get("train") or {}).get("steps")
    plus = "+" if (cfg.get("train") or {}).get("init_from") else ""
    folder = Path(model_dir)
    if folder.name == "pretrained_model" and folder.parent.name.isdigit():
        done = int(folder.parent.name)  # a checkpoint of the run: its own step
        if steps is not None and done != steps:
            return ", ".join(parts), f"{plus}{done} of {steps}"
    return ", ".join(parts), f"{plus}{steps}" if plus and steps is not None else steps


def _mm(v) -> str:
    return "–" if v is None else f"{v:.1f}"


def _floor(tf: dict, sm: dict) -> str:
    """The uncorrected solve's palm errors (anchored layouts; probes before it: –), and the
    force success of its grasps on the sampled rows where the probe judged them."""
    t = tf.get("palm_translation_mm_uncorrected_median")
    r = tf.get("palm_rotation_deg_uncorrected_median")
    if t is None or r is None:
        return "–"
    ok = sm.get("success_uncorrected")
    return f"{t:.1f} / {r:.1f}" + ("" if ok is None else f", holds {100 * ok:.0f} %")


def _numeric(probe: dict) -> str:
    """The sampled rows' temperatures where not 1: the numeric tokens' (probes that did not
    record them sampled every token at 1) and the link tokens' (recorded since it could be
    set; 1 before)."""
    t = (probe.get("action_temperature"), probe.get("position_temperature"))
    t = tuple(1.0 if v is None else float(v) for v in t)
    link = float(probe.get("temperature", 1.0))
    out = "" if t == (1.0, 1.0) else f"T {t[0]:g} / {t[1]:g}"
    if link != 1.0:
        out += ("; " if out else "") + f"links T {link:g}"
    return f" ({out})" if out else ""


def _refined(sm: dict) -> str:
    """The refined sample's success and, where the probe ranked, the best-of-K's (–: not
    judged)."""
    ref, ranked = sm.get("success_refined"), sm.get("success_ranked")
    if ref is None:
        return "–"
    out = f"{100 * ref:.0f} %"
    if ranked is not None:
        out += f" / {100 * ranked:.0f} % (best of {sm.get('candidates', '?')})"
    return f"{out} of {sm['n']}"


COLUMNS = [
    "probe", "design", "steps", "split", "TF palm mm", "TF rot deg", "TF joints rad",
    "TF contact mm", "TF holds", "solve alone mm / deg, holds", "nearest mm", "nearest deg",
    "raw success", "refined / ranked",
]  # fmt: skip
# columns of older tables under their names of today
RENAMED = {"solve alone mm / deg": "solve alone mm / deg, holds"}


def ablation_table(paths: list[Path]) -> str:
    """Markdown: one row per probe and split."""
    lines = [_row(COLUMNS), _row(["---"] * len(COLUMNS))]
    for path in paths:
        data = _load(path)
        what, steps = design(data["model"])
        for split, s in data["splits"].items():
            tf, sm = s["teacher_forced"], s["sampled"]
            ok = sm.get("success_raw")
            per = sm.get("samples", 1)
            n = f"{sm['n']} × {per}" if per > 1 else f"{sm['n']}"
            raw = "–" if ok is None else f"{100 * ok:.0f} % of {n}{_numeric(data)}"
            held = tf.get("success")
            tf_held = "–" if held is None else f"{100 * held:.0f} % of {tf['n']}"
            lines.append(_row([
                Path(path).parent.name, what, steps or "?", split,
                _mm(tf["palm_translation_mm_median"]), f"{tf['palm_rotation_deg_median']:.1f}",
                f"{tf['joints_rad_mean']:.3f}", _mm(tf.get("contact_position_mm_median")),
                tf_held, _floor(tf, sm), _mm(sm.get("nearest_translation_mm_median")),
                _mm(sm.get("nearest_rotation_deg_median")), raw, _refined(sm),
            ]))  # fmt: skip
    return "\n".join(lines) + "\n"


def write_table(doc: Path, table: str, keep: bool = False) -> None:
    """Replace the ablation block of ``doc`` (between the two markers). With ``keep``, the
    block's rows of other probes stay, before the new ones (a probe's rows are replaced when it
    is tabulated again): probes whose JSON is gone keep their rows."""
    doc = Path(doc)
    text = check_markers(doc, TABLE_BEGIN, TABLE_END, "--docs", "ablation")
    if keep:
        old = text.split(TABLE_BEGIN, 1)[1].split(TABLE_END, 1)[0].splitlines()
        head, new_rows = table.splitlines()[:2], table.splitlines()[2:]
        names = {_probe_name(row) for row in new_rows}
        rows = [row for row in old if row.startswith("| ")]
        header = _cells(rows[0]) if rows and _probe_name(rows[0]) == "probe" else COLUMNS
        # the old header and its separator row are written anew from COLUMNS
        kept = [
            _recolumn(row, header)
            for row in rows
            if _probe_name(row) not in names | {"probe"} and not _is_separator(row)
        ]
        table = "\n".join(head + kept + new_rows) + "\n"
    replace_marked_block(doc, TABLE_BEGIN, TABLE_END, table)


def _row(cells) -> str:
    return "| " + " | ".join(str(c) for c in cells) + " |"


def _cells(row: str) -> list[str]:
    return [c.strip() for c in row.strip().strip("|").split("|")]


def _recolumn(row: str, header: list[str]) -> str:
    """A kept row, written under a table of ``header``'s columns, in today's columns: a column
    it was written without gets "–" (a figure its probe did not measure)."""
    got = {RENAMED.get(h, h): c for h, c in zip(header, _cells(row))}
    return _row([got.get(c, "–") for c in COLUMNS])


def _is_separator(row: str) -> bool:
    """A markdown table's header separator row (``| --- | --- |``)."""
    return all(re.fullmatch(r":?-{3,}:?", c) for c in _cells(row))


def _probe_name(row: str) -> str:
    """The probe column of a table row."""
    return row.split("|")[1].strip()
