"""Dataset build on a tiny synthetic table: splits, objects once, save → load equality."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest
import trimesh

from data_prep.dataset import (
    SPLITS,
    BuildConfig,
    assign_splits,
    build_dataset,
    example_inputs,
    instance_id,
    load_grasp_dataset,
)
from dexter_lm.geometry.convex_obj import save_convex_pieces
from dexter_lm.grasp.grasp import Grasp
from dexter_lm.grasp.table import GraspTable, write_grasp_table

TYPES = ("Medium Wrap", "Tip Pinch", "Tripod")
OBJECTS = [(f"box{i}", "box" if i % 2 else "can") for i in range(6)]


def _table(tmp_path, n_per_object: int = 9) -> GraspTable:
    rng = np.random.default_rng(0)
    ids, paths, scales, cats, types, contacts, instr = [], [], [], [], [], [], []
    for k, (oid, cat) in enumerate(OBJECTS):
        box = trimesh.creation.box(extents=(0.04 + 0.01 * k, 0.05, 0.08))
        path = tmp_path / "meshes" / oid / "convex.obj"
        path.parent.mkdir(parents=True)
        save_convex_pieces(path, [(np.asarray(box.vertices), np.asarray(box.faces))])
        for j in range(n_per_object):
            ids.append(oid)
            paths.append(str(path))
            scales.append(1.0 if k != 0 else (1.0, 1.5)[j % 2])  # box0 at two scales
            cats.append(cat)
            types.append(TYPES[j % 3])
            if j == 0:
                contacts.append(None)  # annotated by the build
            else:
                contacts.append([("rh_ffdistal", rng.uniform(-0.02, 0.02, 3)),
                                 ("rh_thdistal", rng.uniform(-0.02, 0.02, 3))])  # fmt: skip
            instr.append("Hand me the box." if j == 1 else None)
    n = len(ids)
    q = np.zeros((n, 29))
    q[:, 3] = 1.0
    q[:, 2] = 0.2  # hand well away: annotation finds no contact, which must be fine too
    q[:, 7:] = rng.uniform(0, 0.5, (n, 22))
    return GraspTable(
        grasps=Grasp(q, q + 0.01, q - 0.01), object_id=ids, object_path=paths,
        object_scale=np.array(scales), category=cats, contacts=contacts, instruction=instr,
        grasp_type=types, source="synth", grasp_id=[f"g{i:04d}" for i in range(n)],
    )  # fmt: skip


CFG = dict(unseen_objects=0.34, unseen_grasp_types=("Tip Pinch",), val_fraction=0.2, seed=3,
           num_points=300, instructions_per_grasp=3)  # fmt: skip


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ds")
    table = _table(tmp)
    path = write_grasp_table(tmp / "t.parquet", table)
    info = build_dataset([path], tmp / "data", config=BuildConfig(**CFG))
    return table, tmp / "data", info


def test_splits_hold_out_objects_and_grasp_types(built):
    table, out, info = built
    dd, objects = load_grasp_dataset(out)
    assert list(dd) == list(SPLITS)
    assert sum(len(dd[s]) for s in SPLITS) == len(table) == info["num_grasps"]
    held = set(info["held_out_objects"])
    assert len(held) == 2
    # the seeded split of the fixture's rows
    sizes = {"train": 19, "seen_val": 5, "unseen_obj": 12, "unseen_grasp": 12, "unseen_both": 6,
             "unseen_family": 0}  # fmt: skip
    assert {s: len(dd[s]) for s in SPLITS} == info["splits"] == sizes
    for s in SPLITS:
        bases = set(dd[s]["base_object_id"])
        types = set(dd[s]["grasp_type"])
        if s in ("unseen_obj", "unseen_both"):
            assert bases <= held
        else:
            assert not bases & held
        if s in ("unseen_grasp", "unseen_both"):
            assert types == {"Tip Pinch"}
        else:
            assert "Tip Pinch" not in types


def test_objects_are_stored_once_per_instance(built):
    table, out, info = built
    dd, objects = load_grasp_dataset(out)
    expected = {instance_id(o, s) for o, s in zip(table.object_id, table.object_scale)}
    assert set(objects) == expected and len(objects) == info["num_object_instances"] == 7
    from datasets import load_from_disk

    raw = load_from_disk(str(out / "objects"))
    assert len(raw) == len(expected)
    assert "points" not in dd["train"].column_names
    big, small = objects["box0@1.5"], objects["box0"]
    assert big.points.shape == (300, 3)
    # the 1.5x instance is the same mesh scaled, sampled with its own seed
    np.testing.assert_allclose(np.abs(big.points).max(0), 1.5 * np.abs(small.points).max(0),
                               rtol=1e-2)  # fmt: skip


def test_save_load_equality(built):
    table, out, _ = built
    dd, objects = load_grasp_dataset(out)
    rows = {r["grasp_id"]: r for s in SPLITS for r in dd[s]}
    for i, gid in enumerate(table.grasp_id):
        r = rows[gid]
        np.testing.assert_array_equal(r["grasp"], table.grasps.qpos[i])
        np.testing.assert_array_equal(r["pregrasp"], table.grasps.pregrasp_qpos[i])
        assert r["scale"] == table.object_scale[i] and r["grasp_type"] == table.grasp_type[i]
        if table.contacts[i] is not None:
            assert [c["link"] for c in r["contacts"]] == [k for k, _ in table.contacts[i]]
            for c, (_, p) in zip(r["contacts"], table.contacts[i]):
                np.testing.assert_array_equal(c["point"], p)
            assert [c["points"][0] for c in r["contact_points"]] == [
                c["point"] for c in r["contacts"]
            ]
        else:
            assert r["contacts"] == []  # hand far away: no link within 5 mm
        if table.instruction[i]:
            assert r["instructions"] == [table.instruction[i]] and r["instruction_levels"] == [0]
        else:
            assert len(r["instructions"]) == 3 and r["instruction"] == r["instructions"][0]
            assert set(r["instruction_levels"]) <= {1, 2}
        ex = example_inputs(r, objects)
        assert ex["points"].shape == (300, 3) and ex["action"].shape == (29,)


def test_drawn_rows_and_their_grasp_table(built):
    from dexter_lm.dataset.rows import draw_rows, rows_table

    table, out, _ = built
    dd, objects = load_grasp_dataset(out)
    train = dd["train"]
    rows = draw_rows(train, 5, seed=7)
    ids = [r["grasp_id"] for r in rows]
    assert ids == [r["grasp_id"] for r in draw_rows(train, 5, seed=7)]  # seeded
    assert ids != [r["grasp_id"] for r in draw_rows(train, 5, seed=8)]
    order = list(train["grasp_id"])
    assert [order.index(g) for g in ids] == sorted(order.index(g) for g in ids)  # split order
    assert len(draw_rows(train, 10_000, seed=7)) == len(train)  # all when it has fewer
    q = np.asarray([r["grasp"] for r in rows])
    t = rows_table(rows, q, objects, "dataset")
    np.testing.assert_array_equal(t.grasps.qpos, q)
    assert t.grasp_id == ids and t.grasp_type == [r["grasp_type"] for r in rows]
    assert t.object_path == [objects[r["object_id"]].mesh_path for r in rows]
    t2 = rows_table(rows, q, objects, "x", grasp_types=[None] * 5, grasp_ids=list("abcde"))
    assert t2.grasp_type == [None] * 5 and t2.grasp_id == list("abcde")
    with pytest.raises(ValueError, match="objects/ does not hold"):
        rows_table([{**rows[0], "object_id": "nope"}], q[:1], objects, "x")


def test_a_table_of_dataset_rows_written_elsewhere_finds_its_meshes(built, tmp_path, monkeypatch):
    # a dataset read from a relative path (or built before its mesh paths were stored
    # absolute) has relative mesh paths; a written table resolves them against its own folder
    import dataclasses
    import os

    from dexter_lm.dataset.rows import draw_rows, rows_table
    from dexter_lm.grasp.table import read_grasp_table

    _, out, _ = built
    dd, objects = load_grasp_dataset(out)
    assert all(os.path.isabs(c.mesh_path) for c in objects.values())  # stored absolute
    monkeypatch.chdir(out.parent)
    rel = {k: dataclasses.replace(c, mesh_path=os.path.relpath(c.mesh_path)) for k, c in
           objects.items()}  # fmt: skip
    rows = draw_rows(dd["train"], 3, seed=0)
    t = rows_table(rows, np.asarray([r["grasp"] for r in rows]), rel, "dataset")
    back = read_grasp_table(write_grasp_table(tmp_path / "deep" / "er" / "t.parquet", t))
    assert [os.path.realpath(p) for p in back.object_path] == [
        os.path.realpath(objects[r["object_id"]].mesh_path) for r in rows
    ]
    assert all(os.path.isfile(p) for p in back.object_path)


def test_meta_stats_and_card(built):
    _, out, info = built
    meta = json.loads((out / "meta" / "info.json").read_text())
    assert meta == info
    assert not (out / "info.json").exists()  # one copy: meta/info.json
    assert meta["layout"] == "dexter29" and meta["schema_version"] == "1"
    stats = json.loads((out / "meta" / "stats.json").read_text())
    assert stats["num_grasps"] == info["splits"]["train"]
    assert len(stats["action"]["q01"]) == 29
    assert all(a <= b for a, b in zip(stats["action"]["q01"], stats["action"]["q99"]))
    card = (out / "README.md").read_text()
    for s in SPLITS:
        assert f"| {s} | {info['splits'][s]} |" in card
    assert "Tip Pinch" in card and "q01" in card
    if stats["tokenizer"]:
        from dexter_lm.tokenizer import GraspTokenizer

        tok = GraspTokenizer.from_pretrained(out / "tokenizer")
        assert tok.stats.num_actions == info["splits"]["train"]


def test_trainer_reads_the_dataset(built):
    pytest.importorskip("torch")
    data = pytest.importorskip("dexter_lm.training.data")
    _, out, info = built
    records = data.load_grasps(out, "train")
    clouds = data.load_objects(out)
    assert len(records) == info["splits"]["train"] and records.actions.shape[1] == 29
    assert set(records.object_ids) <= set(clouds.points)
    assert all(isinstance(t, str) for ins in records.instructions for t in ins)


def test_splits_are_deterministic_and_seeded():
    ids = [f"o{i % 20}" for i in range(400)]
    types = [TYPES[i % 3] for i in range(400)]
    keys = [f"g{i}" for i in range(400)]
    a, ha = assign_splits(ids, types, keys, 0.15, ("Tripod",), 0.1, seed=0)
    b, hb = assign_splits(ids[::-1], types[::-1], keys[::-1], 0.15, ("Tripod",), 0.1, seed=0)
    assert a == b[::-1] and ha == hb and len(ha) == 3
    _, hc = assign_splits(ids, types, keys, 0.15, ("Tripod",), 0.1, seed=1)
    assert hc != ha
    with pytest.raises(ValueError, match="unseen_grasp_types"):
        assign_splits(ids, types, keys, 0.15, ("Hook",), 0.1, seed=0)
    with pytest.raises(ValueError, match="unseen_objects"):
        assign_splits(ids, types, keys, 1.5, (), 0.1, seed=0)


def test_named_hold_out_keeps_the_test_rows_of_a_grown_dataset():
    ids = [f"o{i % 20}" for i in range(400)]
    types = [TYPES[i % 3] for i in range(400)]
    keys = [f"g{i}" for i in range(400)]
    a, held = assign_splits(ids, types, keys, 0.15, ("Tripod",), 0.1, seed=0)
    # ten new objects: a seeded fraction would pick other objects, the named ones stay out
    more = ids + [f"n{i % 10}" for i in range(200)]
    more_types = types + [TYPES[i % 3] for i in range(200)]
    more_keys = keys + [f"h{i}" for i in range(200)]
    _, drifted = assign_splits(more, more_types, more_keys, 0.15, ("Tripod",), 0.1, seed=0)
    assert drifted != held
    b, kept = assign_splits(
        more, more_types, more_keys, 0.15, ("Tripod",), 0.1, seed=0, held_out=sorted(held)
    )
    assert kept == held and b[:400] == a
    assert not {o for o, s in zip(more[400:], b[400:]) if s.startswith("unseen_obj")}
    with pytest.raises(ValueError, match="'o99' is not an object"):
        assign_splits(ids, types, keys, held_out=["o99"])
    with pytest.raises(ValueError, match="nothing would be left"):
        assign_splits(ids, types, keys, held_out=sorted(set(ids)))


def test_unseen_family_split_holds_out_whole_families():
    fams = ["mug", "cup", "wrench", "box"]
    ids = [f"{fams[i % 4]}-{i % 12:05d}" for i in range(480)]  # 3 objects of each family
    types = [TYPES[i % 3] for i in range(480)]
    keys = [f"g{i}" for i in range(480)]
    held = ["mug-00000", "box-00003"]
    base, _ = assign_splits(ids, types, keys, 0.15, ("Tripod",), 0.1, seed=0, held_out=held)
    assert "unseen_family" not in base
    split, objs = assign_splits(ids, types, keys, 0.15, ("Tripod",), 0.1, seed=0, held_out=held,
                                held_out_families=("wrench",))  # fmt: skip
    assert objs == set(held)
    for oid, a, b in zip(ids, base, split):
        if oid.startswith("wrench-"):
            assert b == "unseen_family"  # every grasp type of the family
        else:
            assert a == b  # the other rows keep their splits
    assert split.count("unseen_family") == 120
    # a seeded unseen_obj fraction is drawn from the other families' objects only
    _, drawn = assign_splits(ids, types, keys, 0.25, (), 0.1, seed=0,
                             held_out_families=("wrench", "cup"))  # fmt: skip
    assert len(drawn) == 2 and not any(o.startswith(("wrench", "cup")) for o in drawn)
    with pytest.raises(ValueError, match="held_out_families: 'spoon' is not a family"):
        assign_splits(ids, types, keys, held_out_families=("spoon",))
    with pytest.raises(ValueError, match="held_out: 'wrench-00002' belongs to a held-out"):
        assign_splits(ids, types, keys, held_out=["wrench-00002"], held_out_families=("wrench",))
    with pytest.raises(ValueError, match="names every family"):
        assign_splits(ids, types, keys, held_out_families=tuple(fams))


def test_cli_build_and_rebuild(tmp_path):
    from data_prep import cli_build

    path = write_grasp_table(tmp_path / "t.parquet", _table(tmp_path, n_per_object=3))
    args = argparse.Namespace(
        tables=[path], objects="none", out=tmp_path / "data", unseen_objects=0.2,
        unseen_grasp_types="Tripod", val_fraction=0.0, seed=0, layout="dexgys28",
        num_points=100, instructions=2, threshold=0.005, workers=1, no_progress=True,
        hold_out="", unseen_families="",
    )  # fmt: skip
    assert cli_build.run(args) == 0
    dd, _ = load_grasp_dataset(tmp_path / "data")
    assert len(dd["train"][0]["grasp"]) == 28 and dd["train"][0]["layout"] == "dexgys28"
    assert cli_build.run(args) == 0  # an existing dataset is replaced
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "keep.txt").write_text("x")
    args.out = tmp_path / "other"
    with pytest.raises(ValueError, match="not a dexter-lm dataset"):
        cli_build.run(args)
    assert (tmp_path / "other" / "keep.txt").is_file()
