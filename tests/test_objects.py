"""Objects: procedural families, mesh import, convex pieces, point clouds, the object store."""

from __future__ import annotations

import argparse
import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from data_prep import cli_objects
from data_prep.objects import convex as convex_mod
from data_prep.objects.convex import (
    FAST_COACD,
    CoacdParams,
    cache_path,
    convex_pieces,
    default_cache_dir,
    load_convex_pieces,
)
from data_prep.objects.mesh_import import category_from_path, import_folder, import_mesh
from data_prep.objects.pipeline import make_record
from data_prep.objects.pointcloud import sample_surface
from data_prep.objects.procedural import (
    FAMILIES,
    ORIGINAL_FAMILIES,
    ProceduralObject,
    family_of,
    generate_object,
)
from data_prep.objects.store import ObjectStore, read_object, write_object
from data_prep.recipe import Recipe

DECLARED_PARTS = {
    "bottle": {"body", "neck", "cap"},
    "mug": {"body", "handle"},
    "bowl": {"rim", "body"},
    "can": {"body", "top", "bottom"},
    "cylinder": {"body"},
    "box": {"top", "side", "bottom"},
    "ball": {"body"},
    "knife": {"handle", "blade"},
    "hammer": {"handle", "head"},
    "spatula": {"handle", "blade"},
    "ring": {"ring"},
    "spray_bottle": {"body", "head", "nozzle", "trigger"},
    "flashlight": {"body", "head", "switch"},
    "screwdriver": {"handle", "shaft"},
    "composite": None,  # its parts are its primitives (test_composite_...)
    "superquadric": {"body"},
    "blob": {"body"},
    "plate": {"top", "edge", "bottom"},
    "cuboid": {"top", "side", "bottom"},
    "wrench": {"ring", "handle", "jaw"},
    "mallet": {"handle", "head"},
    "brush": {"handle", "head", "bristles"},
    "spoon": {"handle", "bowl"},
    "cup": {"body"},
    "jar": {"body", "lid", "knob"},
    "toy_car": {"body", "cabin", "wheel"},
    "toy_brick": {"block", "stud"},
    "dumbbell": {"bar", "weight"},
}
SECOND_SET = [f for f in FAMILIES if f not in ORIGINAL_FAMILIES]

# digest of the meshes (vertices to 1e-7 m, faces, face parts) of each original family at the
# seeds the default recipe uses: new families must not change the objects of the old ones
ORIGINAL_DIGESTS = {
    "bottle": "70616c52be8578f8",
    "mug": "c1a7ebc50a3b66bd",
    "bowl": "9e5e30efce8b99f9",
    "can": "51cc18e890b0edbf",
    "cylinder": "6baebe2253e04141",
    "box": "58447fe379018faa",
    "ball": "cb6428f1b9cce6ef",
    "knife": "1800c366f1ce7dff",
    "hammer": "fe502bb3705df7f7",
    "spatula": "e3d5aee161c745b2",
    "ring": "347639fe216f382d",
    "spray_bottle": "78b8f1a0b44b2a58",
    "flashlight": "6815785ad01c4605",
    "screwdriver": "fadeb63714a10688",
}


# --------------------------------------------------------------------------- procedural


def test_every_required_family_is_registered():
    assert set(DECLARED_PARTS) == set(FAMILIES)


@pytest.mark.parametrize("family", sorted(FAMILIES))
@pytest.mark.parametrize("seed", [0, 7])
def test_family_generates_valid_object(family, seed):
    obj = generate_object(family, seed)
    assert isinstance(obj, ProceduralObject)
    mesh = obj.mesh
    assert np.isfinite(mesh.vertices).all()
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume > 0  # outward normals
    np.testing.assert_allclose((mesh.bounds[0] + mesh.bounds[1]) / 2, 0, atol=1e-9)
    ext = np.sort(mesh.extents)
    assert 0.001 <= ext[0] and ext[0] <= 0.09, ext  # something thin enough to close a hand on
    assert 0.04 <= ext[2] <= 0.26, ext  # hand-sized: 4 to 26 cm long
    if DECLARED_PARTS[family] is not None:
        assert set(obj.part_names) == DECLARED_PARTS[family]
    counts = np.bincount(obj.face_parts, minlength=len(obj.part_names))
    assert (counts > 0).all(), dict(zip(obj.part_names, counts, strict=True))
    assert (np.diff(obj.face_parts) >= 0).all()  # faces sorted by part
    assert obj.object_id == f"{family}-{seed:05d}"
    assert obj.category and obj.params["family"] == family


def test_family_count_and_order():
    assert len(FAMILIES) == 28
    # the first 14 are the original families, in their order (the default recipe names them)
    assert list(FAMILIES)[:14] == list(ORIGINAL_FAMILIES) == list(ORIGINAL_DIGESTS)


@pytest.mark.parametrize("family", ORIGINAL_FAMILIES)
def test_original_families_are_unchanged(family):
    h = hashlib.sha256()
    for seed in (0, 1, 2):
        obj = generate_object(family, seed)
        h.update(np.round(obj.mesh.vertices, 7).tobytes())
        h.update(obj.mesh.faces.astype(np.int64).tobytes())
        h.update(np.asarray(obj.face_parts, np.int64).tobytes())
    assert h.hexdigest()[:16] == ORIGINAL_DIGESTS[family]


@pytest.mark.parametrize("family", SECOND_SET)
def test_second_set_is_graspable_size(family):
    # 6-15 cm across (the DexGraspNet sample's scales), nothing thinner than 3 mm
    for seed in range(5):
        ext = np.sort(generate_object(family, seed).mesh.extents)
        assert 0.06 - 1e-9 <= ext[2] <= 0.15 + 1e-9, (seed, ext)
        assert ext[0] >= 0.003, (seed, ext)


def test_composite_parts_joints_and_holes():
    primitives = {"box", "cylinder", "sphere", "superquadric", "capsule", "cone", "torus", "tube"}
    counts = []
    for seed in range(10):
        obj = generate_object("composite", seed)
        assert set(obj.part_names) <= primitives
        counts.append(len(obj.params["parts"]))
    assert counts == [4, 4, 3, 3, 2, 2, 2, 4, 4, 1]  # one to four primitives at these seeds
    # seed 5: a torus and a tube, two closed surfaces with a hole each (Euler number 0 each);
    # seed 0: capsule, cylinder, tube, cone (2 + 2 + 0 + 2)
    assert generate_object("composite", 5).params["parts"] == ["torus", "tube"]
    assert generate_object("composite", 5).mesh.euler_number == 0
    assert generate_object("composite", 0).mesh.euler_number == 6
    # the parts are joined: each part's surface passes inside another part, or another's
    # inside it
    for seed in (0, 7):
        pieces = generate_object("composite", seed).mesh.split(only_watertight=True)
        assert len(pieces) == 4
        samples = [trimesh.sample.sample_surface(p, 3000, seed=0)[0] for p in pieces]
        for k in range(len(pieces)):
            assert any(
                pieces[j].contains(samples[k]).any() or pieces[k].contains(samples[j]).any()
                for j in range(len(pieces))
                if j != k
            ), (seed, k)


def test_default_recipe_names_the_original_families():
    recipe = Recipe.load(Path(__file__).parents[1] / "configs" / "data_default.yaml")
    assert tuple(recipe.objects.families.split(",")) == ORIGINAL_FAMILIES
    assert not (recipe.synth.fast or recipe.synth.screen or recipe.synth.fallback)


def test_large_recipe_holds_out_named_objects_and_whole_families():
    from data_prep.cli_recipe import slice_hold_out

    recipe = Recipe.load(Path(__file__).parents[1] / "configs" / "data_large.yaml")
    o, b = recipe.objects, recipe.build
    assert o.families == "all" and recipe.synth.fast and not recipe.synth.audit
    ids = {f"{f}-{k:05d}" for f in FAMILIES for k in range(o.seed, o.seed + o.per_family)}
    held = [x.strip() for x in b.hold_out.split(",")]
    unseen = b.unseen_families.split(",")
    assert set(held) <= ids and set(unseen) <= set(FAMILIES)
    train_families = [f for f in FAMILIES if f not in unseen]
    assert len(train_families) >= 25
    assert {family_of(x) for x in held} == set(train_families)  # one or more per family
    train_objects = [x for x in ids if family_of(x) in train_families and x not in held]
    assert len(train_objects) == 300
    # a slice keeps the held-out objects it still makes
    o.per_family = 1
    assert slice_hold_out(recipe) == "box-00000,knife-00000"


def test_family_of():
    assert family_of("toy_car-00012") == "toy_car"
    assert family_of("mesh-soup-1a2b") == "mesh-soup-1a2b"
    assert family_of("dgn-mug") == "dgn-mug"


def test_generation_is_deterministic_and_seed_dependent():
    a, b, c = generate_object("mug", 3), generate_object("mug", 3), generate_object("mug", 4)
    np.testing.assert_array_equal(a.mesh.vertices, b.mesh.vertices)
    assert a.params == b.params
    assert a.params != c.params


def test_wrap_sizes_fit_the_hand():
    for seed in range(20):
        assert 0.03 <= 2 * generate_object("bottle", seed).params["radius"] <= 0.09
        assert 0.03 <= 2 * generate_object("can", seed).params["radius"] <= 0.09
        assert 0.08 <= generate_object("knife", seed).mesh.extents.max() <= 0.25


def test_unknown_family_and_bad_seed():
    with pytest.raises(ValueError, match="unknown object family 'teapot'"):
        generate_object("teapot", 0)
    with pytest.raises(ValueError, match="seed"):
        generate_object("mug", -1)


# --------------------------------------------------------------------------- mesh import


def test_import_detects_millimetres_and_centres(tmp_path):
    box = trimesh.creation.box(extents=[40, 50, 60])
    box.apply_translation([100, 0, 0])
    box.export(tmp_path / "box.stl")
    obj = import_mesh(tmp_path / "box.stl")
    assert obj.scale == 0.001
    np.testing.assert_allclose(np.sort(obj.mesh.extents), [0.04, 0.05, 0.06], atol=1e-9)
    np.testing.assert_allclose(obj.mesh.bounds.mean(0), 0, atol=1e-9)
    assert obj.mesh.is_watertight and obj.face_parts is None


def test_import_keeps_metres_and_repairs_split_vertices(tmp_path):
    box = trimesh.creation.box(extents=[0.04, 0.05, 0.06])
    # every face with its own three vertices: no edge shared until vertices are merged
    soup = trimesh.Trimesh(
        box.triangles.reshape(-1, 3), np.arange(36).reshape(12, 3), process=False
    )
    assert not soup.is_watertight
    soup.export(tmp_path / "soup.obj")
    obj = import_mesh(tmp_path / "soup.obj")
    assert obj.scale == 1.0 and obj.mesh.is_watertight
    assert len(obj.mesh.vertices) == 8
    assert obj.object_id.startswith("mesh-soup-")


def _write(path, text):
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    "name, text, problem",
    [
        ("empty.obj", "# nothing here\n", "empty mesh"),
        (
            "nan.obj",
            "v 0 0 0\nv 1 0 0\nv 0 nan 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n",
            "non-finite",
        ),
        ("flat.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\nf 2 4 3\n", "degenerate"),
        ("tri.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "fewer than 4"),
    ],
)
def test_import_refuses_bad_meshes(tmp_path, name, text, problem):
    path = _write(tmp_path / name, text)
    with pytest.raises(ValueError, match=problem) as err:
        import_mesh(path)
    assert name in str(err.value)


def test_import_refuses_badly_open_mesh(tmp_path):
    sphere = trimesh.creation.icosphere(2, radius=0.05)
    sphere.update_faces(np.arange(len(sphere.faces) - 40))  # a large hole fill_holes cannot close
    sphere.remove_unreferenced_vertices()
    sphere.export(tmp_path / "open.obj")
    with pytest.raises(ValueError, match="non-watertight") as err:
        import_mesh(tmp_path / "open.obj")
    assert "open.obj" in str(err.value)


def test_import_folder_categories_and_refusals(tmp_path):
    (tmp_path / "mug").mkdir()
    trimesh.creation.cylinder(0.04, 0.1).export(tmp_path / "mug" / "a.obj")
    _write(tmp_path / "broken.obj", "# empty\n")
    objects, refused = import_folder(tmp_path)
    assert [o.category for o in objects] == ["mug"]
    assert len(refused) == 1 and "broken.obj" in refused[0]
    assert category_from_path(tmp_path / "core-mug-8570d9a8/x.obj", tmp_path) == "mug"
    assert category_from_path(tmp_path / "ddg-gd_banana_poisson_002.obj") == "banana"


# --------------------------------------------------------------------------- convex pieces


def _coarse_torus():
    return trimesh.creation.torus(0.03, 0.01, major_sections=12, minor_sections=8)


def test_coacd_result_is_cached(tmp_path, monkeypatch):
    torus = _coarse_torus()
    pieces = convex_pieces(torus, FAST_COACD, tmp_path)
    assert len(pieces) >= 2  # a torus is not convex
    path = cache_path(torus, FAST_COACD, tmp_path)
    assert path.is_file() and path.read_text().startswith("o convex_0")
    hull_sum = sum(trimesh.Trimesh(v, f).convex_hull.volume for v, f in pieces)
    assert hull_sum > 0.8 * torus.volume

    def no_coacd(*args, **kwargs):
        raise AssertionError("CoACD ran although the result is cached")

    monkeypatch.setattr(convex_mod, "_coacd", no_coacd)
    again = convex_pieces(torus, FAST_COACD, tmp_path)
    assert len(again) == len(pieces)
    for (v1, f1), (v2, f2) in zip(pieces, again, strict=True):
        np.testing.assert_array_equal(v1, v2)
        np.testing.assert_array_equal(f1, f2)
    # other parameters are another cache entry
    assert cache_path(torus, CoacdParams(threshold=0.1), tmp_path) != path


def test_convex_primitives_skip_coacd(tmp_path, monkeypatch):
    def no_coacd(*args, **kwargs):
        raise AssertionError("CoACD called on a convex part")

    monkeypatch.setattr(convex_mod, "_coacd", no_coacd)
    for family in ("box", "ball", "cylinder", "can", "bottle", "knife"):
        obj = generate_object(family, 0)
        pieces = convex_pieces(obj.mesh, FAST_COACD, tmp_path)
        assert len(pieces) == len(obj.mesh.split(only_watertight=False))
    # a corrupt cache entry is recomputed, not trusted
    box = generate_object("box", 0).mesh
    cache_path(box, FAST_COACD, tmp_path).write_text("garbage\n")
    assert len(convex_pieces(box, FAST_COACD, tmp_path)) == 1


def test_default_cache_dir_follows_dexter_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("DEXTER_CACHE", str(tmp_path))
    assert default_cache_dir() == tmp_path / "coacd"


def test_coacd_params_validated():
    with pytest.raises(ValueError, match="threshold"):
        CoacdParams(threshold=0)


def test_load_dexgraspnet_decomposed_obj(dexgraspnet_dir):
    mug = next((dexgraspnet_dir / "meshdata").glob("core-mug-*/coacd/decomposed.obj"))
    pieces = load_convex_pieces(mug)
    assert len(pieces) == 27
    assert all(isinstance(p, trimesh.Trimesh) and len(p.vertices) >= 4 for p in pieces)
    total = sum(len(p.vertices) for p in pieces)
    assert total == sum(1 for line in mug.read_text().splitlines() if line.startswith("v "))


# --------------------------------------------------------------------------- point clouds


def test_sample_surface_shape_normals_determinism():
    ball = generate_object("ball", 1)
    r = ball.params["radius"]
    pts, nrm, parts = sample_surface(ball.mesh, 10_000, seed=5, face_parts=ball.face_parts)
    assert pts.shape == (10_000, 3) and nrm.shape == (10_000, 3) and parts.shape == (10_000,)
    assert pts.dtype == np.float32 and nrm.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1, atol=1e-5)
    radius = np.linalg.norm(pts, axis=1)
    assert radius.max() <= r * 1.0001 and radius.min() > 0.98 * r  # on the surface
    assert ((nrm * pts).sum(1) > 0).all()  # outward
    assert (parts == 0).all()
    again = sample_surface(ball.mesh, 10_000, seed=5, face_parts=ball.face_parts)
    np.testing.assert_array_equal(pts, again[0])
    other = sample_surface(ball.mesh, 10_000, seed=6)
    assert not np.array_equal(pts, other[0])
    assert (other[2] == -1).all()  # parts unknown without face_parts


def test_sampling_skips_faces_hidden_inside_other_parts():
    bottle = generate_object("bottle", 2)
    p = bottle.params
    pts, nrm, parts = sample_surface(bottle.mesh, 10_000, seed=0, face_parts=bottle.face_parts)
    assert set(np.unique(parts)) == {0, 1, 2}
    body = bottle.part_names.index("body")
    # the body's top disc under the neck lies inside the neck: no body point may face up there
    radial = np.linalg.norm(pts[:, :2], axis=1)
    up = (parts == body) & (nrm[:, 2] > 0.99)
    assert not (up & (radial < p["neck_radius"] * 0.5)).any()


def test_sample_surface_rejects_bad_input():
    mesh = generate_object("box", 0).mesh
    with pytest.raises(ValueError, match="n:"):
        sample_surface(mesh, 0)
    with pytest.raises(ValueError, match="face_parts"):
        sample_surface(mesh, 10, face_parts=np.zeros(3, dtype=int))


# --------------------------------------------------------------------------- store and CLI


def test_store_round_trip_procedural(tmp_path):
    obj = generate_object("spray_bottle", 1)
    record, _ = make_record(obj, n_points=2000, coacd=FAST_COACD, cache_dir=tmp_path / "cache")
    write_object(tmp_path / "o", record)
    back = read_object(tmp_path / "o")
    np.testing.assert_allclose(back.mesh.vertices, record.mesh.vertices, atol=1e-9)
    np.testing.assert_array_equal(back.mesh.faces, record.mesh.faces)
    np.testing.assert_array_equal(back.face_parts, record.face_parts)
    assert back.part_names == record.part_names == obj.part_names
    np.testing.assert_array_equal(back.points, record.points)
    np.testing.assert_array_equal(back.normals, record.normals)
    np.testing.assert_array_equal(back.parts, record.parts)
    assert len(back.convex) == len(record.convex)
    for a, b in zip(back.convex, record.convex, strict=True):
        np.testing.assert_allclose(a.vertices, b.vertices, atol=1e-7)
    assert (back.object_id, back.category, back.params) == (obj.object_id, obj.category, obj.params)
    meta = json.loads((tmp_path / "o" / "meta.json").read_text())
    assert meta["num_points"] == 2000 and meta["source"] == "procedural" and meta["scale"] == 1.0


def test_store_round_trip_imported_mesh_without_parts(tmp_path):
    trimesh.creation.box(extents=[30, 40, 50]).export(tmp_path / "b.ply")
    obj = import_mesh(tmp_path / "b.ply")
    record, _ = make_record(obj, n_points=500, coacd=FAST_COACD, cache_dir=tmp_path / "cache")
    store = ObjectStore(tmp_path / "store")
    store.write(record)
    back = store.read(obj.object_id)
    assert back.face_parts is None and back.part_names == []
    assert (back.parts == -1).all() and back.scale == 0.001
    assert back.source.endswith("b.ply")


def _cli(*argv):
    parser = argparse.ArgumentParser()
    cli_objects.add_arguments(parser)
    return cli_objects.run(parser.parse_args(list(argv)))


def test_cli_builds_store_and_resumes(tmp_path, capsys):
    out, cache = tmp_path / "store", tmp_path / "cache"
    args = ["--out", str(out), "--families", "box,ball,knife", "--per-family", "2", "--points",
            "500", "--fast-coacd", "--cache-dir", str(cache)]  # fmt: skip
    assert _cli(*args, "--workers", "2", "--max-convex-hull", "4") == 0  # worker processes
    store = ObjectStore(out)
    ids = store.ids()
    assert ids == sorted(f"{f}-{s:05d}" for f in ("box", "ball", "knife") for s in (0, 1))
    assert [row["object_id"] for row in store.index()] == ids
    stamps = {i: (store.path(i) / "meta.json").stat().st_mtime_ns for i in ids}
    capsys.readouterr()
    # a second run skips everything complete
    assert _cli(*args) == 0
    assert "0 objects written, 6 already complete" in capsys.readouterr().out
    assert stamps == {i: (store.path(i) / "meta.json").stat().st_mtime_ns for i in ids}
    # a half-written object (no meta.json) is redone
    (store.path("knife-00001") / "meta.json").unlink()
    assert not store.is_complete("knife-00001")
    assert _cli(*args) == 0
    assert "1 objects written, 5 already complete" in capsys.readouterr().out
    assert store.ids() == ids and len(store.index()) == 6


def test_cli_rejects_unknown_family(tmp_path):
    with pytest.raises(ValueError, match="--families: unknown teapot"):
        _cli("--out", str(tmp_path), "--families", "mug,teapot")
