"""Grasp tables + objects → an HF dataset on disk (schema in :mod:`dexter_lm.dataset.schema`).

Steps: read and merge the tables; annotate contacts where a row has none
(:mod:`data_prep.contacts`); one point cloud per object instance; the object parts each contact
touches; instructions (``data_prep.instructions``) for rows without one; seeded splits
(:mod:`data_prep.dataset.splits`); statistics of the train split; write everything into a
temporary folder that replaces ``out`` only when complete.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import zlib
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import datasets
import numpy as np
from datasets import Dataset, DatasetDict
from tqdm.auto import tqdm

from data_prep.contacts import DEFAULT_THRESHOLD, annotate_table
from data_prep.dataset.card import write_card
from data_prep.dataset.objects import cloud_from_mesh, cloud_from_store
from data_prep.dataset.splits import SPLITS, assign_splits
from data_prep.instructions import generate_instructions
from data_prep.instructions.vocab import grasp_type_words
from data_prep.objects.store import ObjectStore
from dexter_lm.dataset.load import SCHEMA_VERSION
from dexter_lm.dataset.objects import ObjectCloud, instance_id
from dexter_lm.dataset.schema import GRASP_FEATURES, OBJECT_FEATURES
from dexter_lm.grasp.grasp import Grasp
from dexter_lm.grasp.layouts import get_layout
from dexter_lm.grasp.table import GraspTable, read_grasp_table
from dexter_lm.hand.names import CONTACT_LINKS
from dexter_lm.io.atomic import atomic_write_text
from dexter_lm.io.dexgraspnet import category_from_object_id
from dexter_lm.tokenizer.grasp_tokenizer import GraspTokenizer
from dexter_lm.tokenizer.spec import load_spec

SOURCE_LEVEL = 0  # an instruction that came with the grasp (e.g. DexGYS guidance)


@dataclass
class BuildConfig:
    unseen_objects: float = 0.15
    unseen_grasp_types: tuple[str, ...] = ()
    held_out_objects: tuple[str, ...] = ()  # replaces the unseen_objects fraction when given
    held_out_families: tuple[str, ...] = ()  # whole families, into the unseen_family split
    val_fraction: float = 0.05
    seed: int = 0
    layout: str = "dexter29"
    num_points: int = 10_000
    threshold: float = DEFAULT_THRESHOLD
    workers: int = 1
    instructions_per_grasp: int = 4
    progress: bool = False
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        get_layout(self.layout)
        self.unseen_grasp_types = tuple(self.unseen_grasp_types)
        self.held_out_objects = tuple(self.held_out_objects)
        self.held_out_families = tuple(self.held_out_families)
        if self.num_points < 1:
            raise ValueError(f"num_points: must be >= 1, got {self.num_points}")
        if self.instructions_per_grasp < 1:
            raise ValueError(
                f"instructions_per_grasp: must be >= 1, got {self.instructions_per_grasp}"
            )


def guess_grasp_type(links: Sequence[str]) -> str:
    """A Feix name consistent with the contacting links, for instruction wording only when a
    grasp carries no type (imported DexGraspNet grasps). Never stored as the grasp's type."""
    fingers = {link[3:5] for link in links if link[3:5] in ("ff", "mf", "rf", "lf")}
    thumb = any(link.startswith("rh_th") for link in links)
    palm = "rh_palm" in links
    if palm:
        return "Medium Wrap" if len(fingers) >= 3 else "Small Diameter"
    if thumb and fingers == {"ff"}:
        return "Tip Pinch"
    if thumb and fingers == {"ff", "mf"}:
        return "Tripod"
    if thumb and len(fingers) >= 3:
        return "Prismatic 4 Finger" if len(fingers) == 4 else "Prismatic 3 Finger"
    return "Medium Wrap"


def _instruction_type(grasp_type: str | None, links: Sequence[str]) -> str:
    if grasp_type:
        try:
            return grasp_type_words(grasp_type).name
        except ValueError:
            pass
    return guess_grasp_type(links)


def _make_instructions(
    category: str,
    parts: list[str],
    links: list[str],
    grasp_type: str | None,
    object_id: str,
    n: int,
    seed: int,
    key: str,
) -> list[tuple[str, int]]:
    # seeded per row, so a row's sentences do not depend on the other rows or their order
    rng = np.random.default_rng([seed, 3, zlib.crc32(f"{object_id}|{key}".encode())])
    gt = _instruction_type(grasp_type, links)
    return [(i.text, i.level) for i in generate_instructions(category, parts, links, gt, rng, n)]


def _read_tables(tables: Sequence[GraspTable | str | Path]) -> list[GraspTable]:
    out = []
    for t in tables:
        out.append(t if isinstance(t, GraspTable) else read_grasp_table(t))
    if not out:
        raise ValueError("tables: at least one grasp table is needed")
    return out


def _ensure_contacts(table: GraspTable, cfg: BuildConfig) -> tuple[list, list]:
    """(contacts per row, {link: points} per row); annotate the rows that have none."""
    missing = np.array([c is None for c in table.contacts])
    contacts = list(table.contacts)
    points: list[dict[str, np.ndarray] | None] = [None] * len(table)
    if missing.any():
        idx = np.flatnonzero(missing)
        _, results = annotate_table(table.select(idx), cfg.threshold, cfg.workers, cfg.progress)
        for i, r in zip(idx, results):
            contacts[i], points[i] = r.contacts, r.points
    for i, c in enumerate(contacts):
        if points[i] is None:
            points[i] = {link: np.asarray(p, np.float64)[None] for link, p in c}
    return contacts, points


def _layout_rows(values: np.ndarray | None, layout: str, n: int) -> list:
    if values is None:
        return [None] * n
    return get_layout(layout).encode(Grasp(values)).tolist()


def _unique_ids(rows: list[dict]) -> None:
    seen: set[str] = set()
    for r in rows:
        gid = r["grasp_id"]
        if gid in seen:
            gid = f"{r['source']}/{r['grasp_id']}"
        if gid in seen:
            raise ValueError(f"grasp_id: {r['grasp_id']!r} occurs more than once across the tables")
        seen.add(gid)
        r["grasp_id"] = gid


def _collect_rows(
    tables: list[GraspTable], clouds: dict[str, ObjectCloud], cfg: BuildConfig, store
) -> list[dict]:
    rows = []
    for table in tables:
        contacts, points = _ensure_contacts(table, cfg)
        n = len(table)
        grasp = _layout_rows(table.grasps.qpos, cfg.layout, n)
        pre = _layout_rows(table.grasps.pregrasp_qpos, cfg.layout, n)
        squeeze = _layout_rows(table.grasps.squeeze_qpos, cfg.layout, n)
        # a row's cloud (the first of each object) and its instructions are the slow part
        for i in tqdm(range(n), desc="rows", unit="grasp", disable=not cfg.progress):
            oid, scale = table.object_id[i], float(table.object_scale[i])
            category = table.category[i] or _category(oid)
            iid = instance_id(oid, scale)
            if iid not in clouds:
                clouds[iid] = _cloud(store, oid, category, table.object_path[i], scale, cfg)
            cloud = clouds[iid]
            links = [link for link, _ in contacts[i]]
            parts = cloud.parts_at(np.array([p for _, p in contacts[i]]).reshape(-1, 3))
            touched = sorted({p for p in parts if p is not None})
            if table.instruction[i]:
                instructions = [(table.instruction[i], SOURCE_LEVEL)]
            else:
                instructions = _make_instructions(
                    category, touched, links, table.grasp_type[i], oid,
                    cfg.instructions_per_grasp, cfg.seed, table.grasp_id[i],
                )  # fmt: skip
            rows.append(
                {
                    "grasp_id": table.grasp_id[i],
                    "object_id": iid,
                    "base_object_id": oid,
                    "category": category,
                    "scale": scale,
                    "layout": cfg.layout,
                    "grasp": grasp[i],
                    "pregrasp": pre[i],
                    "squeeze": squeeze[i],
                    "contacts": [{"link": k, "point": list(map(float, p))} for k, p in contacts[i]],
                    "contact_points": [
                        {"link": k, "points": points[i][k].tolist()}
                        for k in CONTACT_LINKS
                        if k in points[i]
                    ],
                    "parts_touched": touched,
                    "grasp_type": table.grasp_type[i],
                    "instruction": instructions[0][0] if instructions else None,
                    "instructions": [t for t, _ in instructions],
                    "instruction_levels": [lvl for _, lvl in instructions],
                    "source": table.source[i],
                }
            )
    _unique_ids(rows)
    return rows


def _category(object_id: str) -> str:
    return category_from_object_id(object_id) or "object"


def _cloud(store, oid: str, category: str, mesh_path: str, scale: float, cfg: BuildConfig):
    if store is not None and store.is_complete(oid):
        return cloud_from_store(store, oid, scale, category)
    if not Path(mesh_path).is_file():
        raise FileNotFoundError(
            f"object {oid!r}: not in the object store and its mesh {mesh_path} is missing"
        )
    return cloud_from_mesh(oid, category, mesh_path, scale, cfg.num_points, cfg.seed)


# -- statistics ----------------------------------------------------------------------------


def compute_stats(rows: list[dict], clouds: dict[str, ObjectCloud], layout: str) -> dict:
    """Per-dim 1st/99th percentiles (object frame and centred at the cloud mean, the frame
    the model's processor uses), contact min/max, of ``rows`` (the train split)."""
    fields = _layout_fields(layout)
    if not rows:
        return {"layout": layout, "fields": fields, "num_grasps": 0, "num_contacts": 0}
    actions = np.asarray([r["grasp"] for r in rows], dtype=np.float64)
    centres = np.stack([clouds[r["object_id"]].points.mean(0) for r in rows]).astype(np.float64)
    pts, pcs = [], []
    for r, c in zip(rows, centres):
        for e in r["contacts"]:
            pts.append(e["point"])
            pcs.append(c)
    pts = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
    pcs = np.asarray(pcs, dtype=np.float64).reshape(-1, 3)
    centred = actions.copy()
    centred[:, :3] -= centres

    def summary(a: np.ndarray) -> dict:
        if len(a) == 0:
            return {}
        q01, q99 = np.quantile(a, [0.01, 0.99], axis=0)
        return {
            "q01": q01.tolist(), "q99": q99.tolist(), "min": a.min(0).tolist(),
            "max": a.max(0).tolist(), "mean": a.mean(0).tolist(), "std": a.std(0).tolist(),
        }  # fmt: skip

    return {
        "layout": layout,
        "fields": fields,
        "num_grasps": len(rows),
        "num_contacts": len(pts),
        "action": summary(actions),
        "contact": summary(pts),
        "centred": {
            "about": "translation and contacts minus the object's cloud mean (DexterProcessor)",
            "action": summary(centred),
            "contact": summary(pts - pcs),
        },
    }


def _layout_fields(layout: str) -> list[str]:
    try:
        return list(load_spec().layout(layout).fields)
    except Exception:  # noqa: BLE001 - the names are decoration; the stats stand without them
        return [f"d{i}" for i in range(get_layout(layout).dim)]


def _fit_tokenizer(rows: list[dict], clouds: dict[str, ObjectCloud], layout: str, out: Path):
    """Fit and save the grasp tokenizer on the train split, in the processor's centred frame;
    returns None when the data has no contacts."""
    contacts = [(e["point"], r["object_id"]) for r in rows for e in r["contacts"]]
    if not rows or not contacts:
        return None
    actions = np.asarray([r["grasp"] for r in rows], dtype=np.float64)
    actions[:, :3] -= np.stack([clouds[r["object_id"]].points.mean(0) for r in rows])
    pts = np.asarray([p for p, _ in contacts], dtype=np.float64)
    pts -= np.stack([clouds[o].points.mean(0) for _, o in contacts])
    tok = GraspTokenizer.fit(actions, pts, layout)
    tok.save_pretrained(out)
    return tok


# -- writing -------------------------------------------------------------------------------


def _write_json(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(data, indent=2, sort_keys=True) + "\n")


def _object_rows(clouds: dict[str, ObjectCloud]) -> dict[str, list]:
    cols: dict[str, list] = {k: [] for k in OBJECT_FEATURES}
    for iid in sorted(clouds):
        c = clouds[iid]
        cols["object_id"].append(c.instance_id)
        cols["base_object_id"].append(c.object_id)
        cols["category"].append(c.category)
        cols["scale"].append(c.scale)
        cols["mesh_path"].append(c.mesh_path)
        cols["cloud_source"].append(c.cloud_source)
        cols["points"].append(c.points)
        cols["normals"].append(c.normals)
        cols["part_ids"].append(c.part_ids)
        cols["part_names"].append(c.part_names)
    return cols


def replace_dir(tmp: Path, out: Path) -> None:
    """Move the finished ``tmp`` to ``out``; an existing dataset there is replaced."""
    if out.exists():
        if not (out / "meta" / "info.json").is_file() and any(out.iterdir()):
            shutil.rmtree(tmp)
            raise ValueError(f"out: {out} exists and is not a dexter-lm dataset; not replacing it")
        old = out.with_name(f".{out.name}.old{os.getpid()}")
        os.replace(out, old)
        os.replace(tmp, out)
        shutil.rmtree(old)
    else:
        os.replace(tmp, out)


def build_dataset(
    tables: Sequence[GraspTable | str | Path],
    out: str | Path,
    objects: str | Path | None = None,
    config: BuildConfig | None = None,
) -> dict:
    """Build the dataset at ``out`` from grasp tables (and an object store, optional).

    Returns ``meta/info.json``'s content.
    """
    cfg = config or BuildConfig()
    out = Path(out)
    if not cfg.progress:
        datasets.disable_progress_bars()
    store = None
    if objects is not None:
        if not Path(objects).is_dir():
            raise FileNotFoundError(f"objects: object store not found: {objects}")
        store = ObjectStore(objects)
    clouds: dict[str, ObjectCloud] = {}
    rows = _collect_rows(_read_tables(tables), clouds, cfg, store)
    split_of, held_objs = assign_splits(
        [r["base_object_id"] for r in rows],
        [r["grasp_type"] for r in rows],
        [r["grasp_id"] for r in rows],
        cfg.unseen_objects,
        cfg.unseen_grasp_types,
        cfg.val_fraction,
        cfg.seed,
        cfg.held_out_objects,
        cfg.held_out_families,
    )
    by_split = {s: [r for r, k in zip(rows, split_of) if k == s] for s in SPLITS}
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    try:
        dd = DatasetDict(
            {
                s: Dataset.from_list(by_split[s], features=GRASP_FEATURES)
                if by_split[s]
                else Dataset.from_dict({k: [] for k in GRASP_FEATURES}, features=GRASP_FEATURES)
                for s in SPLITS
            }
        )
        # one shard per split: datasets writes an empty split as zero shards, which it then
        # cannot load back
        dd.save_to_disk(str(tmp / "grasps"), num_shards={s: 1 for s in SPLITS})
        objects_ds = Dataset.from_dict(_object_rows(clouds), features=OBJECT_FEATURES)
        objects_ds.save_to_disk(str(tmp / "objects"), num_shards=1)
        stats = compute_stats(by_split["train"], clouds, cfg.layout)
        tok = _fit_tokenizer(by_split["train"], clouds, cfg.layout, tmp / "tokenizer")
        stats["tokenizer"] = "tokenizer/grasp_tokenizer.json" if tok is not None else None
        _write_json(tmp / "meta" / "stats.json", stats)
        info = {
            "schema_version": SCHEMA_VERSION,
            "layout": cfg.layout,
            "frame": "object (mesh x scale at the origin)",
            "num_grasps": len(rows),
            "num_objects": len({r["base_object_id"] for r in rows}),
            "num_object_instances": len(clouds),
            "num_points": cfg.num_points,
            "splits": {s: len(by_split[s]) for s in SPLITS},
            "held_out_objects": sorted(held_objs),
            "held_out_grasp_types": sorted(cfg.unseen_grasp_types),
            "held_out_families": sorted(cfg.held_out_families),
            "contact_threshold_m": cfg.threshold,
            "seed": cfg.seed,
            "val_fraction": cfg.val_fraction,
            "unseen_objects": None if cfg.held_out_objects else cfg.unseen_objects,
            "sources": dict(Counter(r["source"] for r in rows)),
            **cfg.extra,
        }
        _write_json(tmp / "meta" / "info.json", info)
        write_card(tmp / "README.md", info, stats, by_split)
        replace_dir(tmp, out)
    except BaseException:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
        raise
    return info
