"""The dataset card (README.md): what is in each split, and the normalization statistics."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

from data_prep.dataset.splits import SPLITS
from dexter_lm.io.atomic import atomic_write_text


def _table(header: list[str], rows: list[list]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return out


def _counts(by_split: dict[str, list[dict]], key: str) -> list[str]:
    per = {s: Counter(r[key] or "(none)" for r in by_split[s]) for s in SPLITS}
    names = sorted(set().union(*per.values()))
    rows = [[n, *(per[s].get(n, 0) for s in SPLITS), sum(per[s].get(n, 0) for s in SPLITS)]
            for n in names]  # fmt: skip
    return _table([key, *SPLITS, "total"], rows)


def _fmt(x: float) -> str:
    return f"{x:.4g}"


def write_card(path: Path, info: dict, stats: dict, by_split: dict[str, list[dict]]) -> Path:
    lines = [
        "---",
        "license: other",
        "task_categories: [robotics]",
        "tags: [dexterous-grasping, shadow-hand, dexter-lm]",
        "---",
        "",
        "# dexter-lm grasp dataset",
        "",
        f"{info['num_grasps']} Shadow Hand grasps of {info['num_objects']} objects "
        f"({info['num_object_instances']} object instances: object x scale), layout "
        f"`{info['layout']}` in the object frame, schema version {info['schema_version']}. "
        f"Sources: {', '.join(f'{k} ({v})' for k, v in sorted(info['sources'].items()))}.",
        "",
        "Load with `dexter_lm.dataset.load_grasp_dataset(DIR)` (splits as a `DatasetDict` and "
        "the object clouds), or `datasets.load_from_disk(DIR/grasps)`. Point clouds are stored "
        "once per object instance in `objects/` (keyed by the rows' `object_id`).",
        "",
        "Contacts: a link touches the object when the signed distance between its collision "
        f"geom and the object's convex pieces is at most {info['contact_threshold_m'] * 1000:g} "
        "mm (MuJoCo collision); `contacts` holds the closest object-surface point per link, "
        "`contact_points` all witness points per link.",
        "",
        "## Splits",
        "",
        f"Seed {info['seed']}. Held-out objects ({len(info['held_out_objects'])}): "
        f"{', '.join(f'`{o}`' for o in info['held_out_objects']) or 'none'}. Held-out grasp "
        f"types: {', '.join(info['held_out_grasp_types']) or 'none'}. Held-out families "
        f"(`unseen_family`): {', '.join(info.get('held_out_families', [])) or 'none'}. "
        f"`seen_val` is "
        f"{100 * info['val_fraction']:g} % of the seen-object, seen-type grasps.",
        "",
        *_table(
            ["split", "grasps", "objects"],
            [
                [s, len(by_split[s]), len({r["base_object_id"] for r in by_split[s]})]
                for s in SPLITS
            ],
        ),  # fmt: skip
        "",
        "### Per category",
        "",
        *_counts(by_split, "category"),
        "",
        "### Per grasp type",
        "",
        *_counts(by_split, "grasp_type"),
        "",
        "## Normalization statistics (train split)",
        "",
    ]
    if stats.get("num_grasps"):
        lines += [
            f"From {stats['num_grasps']} grasps and {stats['num_contacts']} contacts; full "
            "values in `meta/stats.json`"
            + (", fitted tokenizer in `tokenizer/`." if stats.get("tokenizer") else "."),
            "Actions: 1st-99th percentile per dimension (object frame; `centred`: translation "
            "minus the object's cloud mean, the frame the model sees).",
            "",
        ]
        a, c = stats["action"], stats["centred"]["action"]
        rows = [[f, _fmt(a["q01"][i]), _fmt(a["q99"][i]), _fmt(c["q01"][i]), _fmt(c["q99"][i])]
                for i, f in enumerate(stats["fields"])]  # fmt: skip
        lines += _table(["field", "q01", "q99", "q01 centred", "q99 centred"], rows)
        if stats["contact"]:
            k, kc = stats["contact"], stats["centred"]["contact"]
            lines += ["", "Contact positions (m): min / max per axis", ""]
            rows = [[ax, _fmt(k["min"][i]), _fmt(k["max"][i]), _fmt(kc["min"][i]),
                     _fmt(kc["max"][i])] for i, ax in enumerate("xyz")]  # fmt: skip
            lines += _table(["axis", "min", "max", "min centred", "max centred"], rows)
    else:
        lines.append("The train split is empty: no statistics.")
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path
