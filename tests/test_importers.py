"""Importers and the DexGraspBench export, on fixtures written in each dataset's real layout.

The fixtures copy the published layouts (key names, dtypes, nesting, folder structure) of
DexGraspBench's example output and object folders, DexGYS's release JSON with OakInk's
``shape`` folder, and DexGraspNet's release. Tests marked by a ``real_*`` fixture run on the
real files when an environment variable points at them and are skipped (with the reason)
otherwise.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import mujoco
import numpy as np
import pytest
import trimesh

from data_prep.importers import import_dexgraspnet, import_dexgys, import_dexonomy
from data_prep.importers.dexonomy import (
    export_dexonomy,
    object_id_from_path,
    object_to_world,
    read_object_folder,
    scale_folder,
)
from data_prep.objects.convex import FAST_COACD
from dexter_lm.cli import main
from dexter_lm.geometry.convex_obj import load_convex_pieces, save_convex_pieces
from dexter_lm.grasp.grasp import Grasp
from dexter_lm.grasp.layouts import to_dexgraspnet, to_layout
from dexter_lm.grasp.summary import summarize_table
from dexter_lm.grasp.table import GraspTable, read_grasp_table, write_grasp_table
from dexter_lm.hand.contact import HandObjectProximity
from dexter_lm.hand.model import ShadowHand
from eval.derive import derive_stages

DGB_OBJECT = "core_box_0123456789abcdef"


def _grasps(n: int, seed: int = 0, stages: bool = True) -> Grasp:
    rng = np.random.default_rng(seed)

    def poses():
        t = rng.uniform(-0.1, 0.1, (n, 3))
        q = rng.normal(size=(n, 4))
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        return np.concatenate([t, q, rng.uniform(0.0, 0.8, (n, 22))], axis=1)

    return Grasp(poses(), poses() if stages else None, poses() if stages else None)


def _same_poses(a: np.ndarray, b: np.ndarray, atol: float = 1e-9) -> None:
    # quaternions q and -q are one rotation: Grasp stores a canonical sign, compare that way
    np.testing.assert_allclose(Grasp(a).qpos, Grasp(b).qpos, atol=atol)


def _box(extents, centre) -> tuple[np.ndarray, np.ndarray]:
    box = trimesh.creation.box(extents=extents)
    box.apply_translation(centre)
    return np.asarray(box.vertices), np.asarray(box.faces)


# an L-shaped object of two convex boxes, normalised to about one unit like MeshProcess's
PIECES = [_box((0.6, 0.6, 1.6), (0.0, 0.0, 0.0)), _box((0.6, 0.6, 0.5), (0.6, 0.0, -0.55))]
PIECES_VOLUME = 0.6 * 0.6 * 1.6 + 0.6 * 0.6 * 0.5


def _write_object_folder(folder: Path, info_volume_factor: float = 1.25) -> Path:
    """A MeshProcess object folder as DexGraspBench ships them (example_object/<id>/)."""
    for i, piece in enumerate(PIECES):
        save_convex_pieces(folder / "urdf" / "meshes" / f"convex_piece_{i:03d}.obj", [piece])
    save_convex_pieces(folder / "mesh" / "coacd.obj", PIECES)
    whole = trimesh.util.concatenate([trimesh.Trimesh(v, f) for v, f in PIECES])
    whole.export(folder / "mesh" / "simplified.obj")
    whole.export(folder / "mesh" / "normalized.obj")
    (folder / "urdf" / "coacd.urdf").write_text("<robot name='root'/>\n")
    (folder / "urdf" / "coacd.xml").write_text("<mujoco model='scene'/>\n")
    info = {
        "gravity_center": [0.1, 0.0, -0.1],
        "obb": [1.2, 0.6, 1.6],
        "scale": 1.0,
        "density": 1.0,
        "mass": PIECES_VOLUME * info_volume_factor,  # mass/density/scale³ = the info volume
    }
    (folder / "info").mkdir(parents=True, exist_ok=True)
    (folder / "info" / "simplified.json").write_text(json.dumps(info, indent=1))
    (folder / "info" / "tabletop_pose.json").write_text("[[0.0, 0.0, 0.5, 1.0, 0.0, 0.0, 0.0]]")
    return folder


def _to_world_f32(grasps_qpos: np.ndarray, pose: np.ndarray) -> np.ndarray:
    world = object_to_world(to_layout(Grasp(grasps_qpos), "dexonomy29"), pose)
    return world.astype(np.float32)


def _write_dgb_repo(root: Path, grasps: Grasp, pose: np.ndarray, scale: float = 0.06) -> Path:
    """DexGraspBench's repository subset: assets/example_object/<obj>/ and
    output/example_shadow/graspdata/<obj>/scale006_pose000/<i>.npy, one grasp per file."""
    _write_object_folder(root / "assets" / "example_object" / DGB_OBJECT)
    exp = root / "output" / "example_shadow"
    folder = exp / "graspdata" / DGB_OBJECT / scale_folder(scale, 0)
    folder.mkdir(parents=True)
    for i in range(len(grasps)):
        rec = {
            "obj_pose": pose.astype(np.float64),
            "obj_scale": np.float64(scale),
            "obj_path": f"assets/example_object/{DGB_OBJECT}",
            "pregrasp_qpos": _to_world_f32(grasps.pregrasp_qpos[i : i + 1], pose)[0],
            "grasp_qpos": _to_world_f32(grasps.qpos[i : i + 1], pose)[0],
            "squeeze_qpos": _to_world_f32(grasps.squeeze_qpos[i : i + 1], pose)[0],
        }
        np.save(folder / f"{i}.npy", rec)
    # DexGraspBench's evaluation/ repeats every grasp with its metrics: not to be imported
    ev = exp / "evaluation" / DGB_OBJECT / scale_folder(scale, 0)
    ev.mkdir(parents=True)
    np.save(
        ev / "0.npy", {**np.load(folder / "0.npy", allow_pickle=True).item(), "succ_flag": True}
    )
    return exp


ROTATED = np.array([0.4, -0.1, 0.75, np.cos(0.6), *(np.sin(0.6) * np.array([0.3, -0.5, 0.8]) /
                    np.linalg.norm([0.3, -0.5, 0.8]))])  # fmt: skip
IDENTITY = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])


# -- Dexonomy / DexGraspBench import ------------------------------------------------------


@pytest.mark.parametrize("pose", [IDENTITY, ROTATED], ids=["identity", "rotated"])
def test_dexgraspbench_layout_imports_object_folders(tmp_path, pose):
    g = _grasps(5)
    exp = _write_dgb_repo(tmp_path / "DexGraspBench", g, pose)
    out = tmp_path / "tables"
    table = import_dexonomy(exp, out_dir=out)  # the experiment folder: graspdata/ only
    assert len(table) == 5
    # float32 in the files: the poses come back to float32 precision, in the object frame
    _same_poses(table.grasps.qpos, g.qpos, atol=2e-6)
    _same_poses(table.grasps.pregrasp_qpos, g.pregrasp_qpos, atol=2e-6)
    _same_poses(table.grasps.squeeze_qpos, g.squeeze_qpos, atol=2e-6)
    assert table.object_id == [DGB_OBJECT] * 5
    assert table.category == ["box"] * 5
    np.testing.assert_allclose(table.object_scale, 0.06)
    np.testing.assert_allclose(table.object_pose, np.tile(pose, (5, 1)))
    assert table.grasp_id[0] == f"dexonomy/{DGB_OBJECT}/scale006_pose000/0/0.0"
    # the table's object is exactly the pieces DexGraspBench collides (urdf/meshes), merged
    path = Path(out / table.object_path[0])
    assert path.parent == out / "dexonomy_objects" / DGB_OBJECT
    pieces = load_convex_pieces(path)
    assert len(pieces) == 2
    for (v, _), (w, _) in zip(pieces, PIECES):
        np.testing.assert_allclose(v, w, atol=1e-7)
    # the mass DexGraspBench simulates: 0.1 kg × pieces' volume / info volume (1 / 1.25)
    info = table.extra["dexonomy_objects"][DGB_OBJECT]
    assert info["pieces"] == 2 and info["info_mass"] == pytest.approx(PIECES_VOLUME * 1.25)
    assert info["dexgraspbench_mass_kg"] == pytest.approx(0.08, abs=1e-6)
    # written and read back, the mesh path still resolves
    back = read_grasp_table(write_grasp_table(out / "dgb.parquet", table))
    assert len(load_convex_pieces(back.object_path[0], back.object_scale[0])) == 2


def test_dexgraspbench_relative_obj_path_and_mesh_root(tmp_path):
    g = _grasps(2)
    exp = _write_dgb_repo(tmp_path / "DexGraspBench", g, IDENTITY)
    # a copy of graspdata away from the repository needs --mesh-root (the repository root)
    moved = tmp_path / "elsewhere" / "graspdata"
    moved.parent.mkdir()
    os.rename(exp / "graspdata", moved)
    with pytest.raises(FileNotFoundError, match="obj_path 'assets/example_object/.*--mesh-root"):
        import_dexonomy(moved, out_dir=tmp_path / "t")
    table = import_dexonomy(moved, out_dir=tmp_path / "t", mesh_root=tmp_path / "DexGraspBench")
    assert len(table) == 2 and table.object_id == [DGB_OBJECT] * 2


def test_dexonomy_batched_file_and_per_axis_scale(tmp_path):
    g = _grasps(4)
    root = tmp_path / "repo"
    _write_object_folder(root / "objs" / DGB_OBJECT)
    pose = np.tile(ROTATED, (4, 1))
    rec = {
        "obj_path": str(root / "objs" / DGB_OBJECT),  # absolute, as Dexonomy writes them
        "obj_scale": np.full(3, 0.08, dtype=np.float32),
        "obj_pose": pose,
        "grasp_qpos": _to_world_f32(g.qpos, ROTATED),
        "pregrasp_qpos": _to_world_f32(g.pregrasp_qpos, ROTATED),
        "squeeze_qpos": _to_world_f32(g.squeeze_qpos, ROTATED),
        "grasp_type": "Medium Wrap",
    }
    np.save(tmp_path / "batch.npy", rec)
    table = import_dexonomy(tmp_path / "batch.npy", out_dir=tmp_path / "t")
    _same_poses(table.grasps.qpos, g.qpos, atol=2e-6)
    np.testing.assert_allclose(table.object_scale, 0.08, rtol=1e-6)
    assert table.grasp_type == ["Medium Wrap"] * 4
    assert table.grasp_id == [f"dexonomy/batch/0.{i}" for i in range(4)]
    rec["obj_scale"] = np.array([0.08, 0.08, 0.1])
    np.save(tmp_path / "batch.npy", rec)
    with pytest.raises(ValueError, match="obj_scale .* not uniform"):
        import_dexonomy(tmp_path / "batch.npy", out_dir=tmp_path / "t")


def test_dexonomy_obj_path_may_name_a_mesh_file(tmp_path):
    g = _grasps(2)
    folder = _write_object_folder(tmp_path / "objs" / DGB_OBJECT)
    rec = {"obj_path": str(folder / "mesh" / "coacd.obj"), "obj_scale": 1.0, "obj_pose": IDENTITY,
           "grasp_qpos": to_layout(g, "dexonomy29")}  # fmt: skip
    np.save(tmp_path / "g.npy", rec)
    table = import_dexonomy(tmp_path / "g.npy", out_dir=tmp_path)
    _same_poses(table.grasps.qpos, g.qpos)
    assert table.grasps.pregrasp_qpos is None and table.object_id == [DGB_OBJECT] * 2
    assert Path(tmp_path / table.object_path[0]) == folder / "mesh" / "coacd.obj"
    assert table.extra == {}


def test_dexonomy_bad_files(tmp_path):
    exp = _write_dgb_repo(tmp_path / "DGB", _grasps(1), IDENTITY)
    f = next((exp / "graspdata").rglob("*.npy"))
    good = np.load(f, allow_pickle=True).item()
    out = tmp_path / "t"

    def fails(rec, exc, match):
        np.save(f, rec)
        with pytest.raises(exc, match=match):
            import_dexonomy(exp, out_dir=out)

    fails({k: v for k, v in good.items() if k != "obj_pose"}, ValueError, "lacks 'obj_pose'")
    fails({**good, "grasp_qpos": np.zeros(28)}, ValueError, r"grasp_qpos has shape \(28,\)")
    fails({**good, "squeeze_qpos": np.full(29, np.nan)}, ValueError, "squeeze_qpos has non-finite")
    fails({**good, "obj_path": "nowhere/obj"}, FileNotFoundError, "obj_path 'nowhere/obj'")
    fails({**good, "obj_scale": -1.0}, ValueError, "obj_scale")
    raw = {"scene_path": "x.npy", "grasp_qpos": good["grasp_qpos"][None]}
    fails(raw, ValueError, "raw BODex / Dexonomy file .* task=format")
    np.save(f, good)
    folder = tmp_path / "DGB" / "assets" / "example_object" / DGB_OBJECT
    info = folder / "info" / "simplified.json"
    info.write_text(json.dumps({"mass": 1.0, "density": 0.0, "scale": 1.0}))
    with pytest.raises(ValueError, match="simplified.json: 'density' must be positive"):
        import_dexonomy(exp, out_dir=out)
    info.unlink()
    with pytest.raises(ValueError, match=r"lacks info/simplified.json"):
        import_dexonomy(exp, out_dir=out)
    for p in (folder / "urdf" / "meshes").iterdir():
        p.unlink()
    with pytest.raises(ValueError, match="not a DexGraspBench object folder: no convex pieces"):
        import_dexonomy(exp, out_dir=out)
    with pytest.raises(FileNotFoundError, match="no Dexonomy / DexGraspBench .npy files"):
        import_dexonomy(tmp_path / "missing")


def test_a_bad_file_leaves_no_pieces_behind(tmp_path):
    exp = _write_dgb_repo(tmp_path / "DGB", _grasps(2), IDENTITY)
    f = sorted((exp / "graspdata").rglob("*.npy"))[-1]
    np.save(f, {**np.load(f, allow_pickle=True).item(), "grasp_qpos": np.zeros(30)})
    with pytest.raises(ValueError, match=r"1.npy: grasp_qpos has shape \(30,\)"):
        import_dexonomy(exp, out_dir=tmp_path / "t")
    assert not (tmp_path / "t").exists()


def test_object_folder_whose_info_disagrees_is_flagged(tmp_path):
    folder = _write_object_folder(tmp_path / DGB_OBJECT, info_volume_factor=3.0)
    obj = read_object_folder(folder)
    assert obj.simulated_mass == pytest.approx(0.1 / 3.0)
    g = _grasps(1)
    rec = {"obj_path": str(folder), "obj_scale": 0.05, "obj_pose": IDENTITY,
           "grasp_qpos": to_layout(g, "dexonomy29")[0]}  # fmt: skip
    np.save(tmp_path / "g.npy", rec)
    with pytest.warns(UserWarning, match="DexGraspBench simulates this object at 0.0333 kg"):
        import_dexonomy(tmp_path / "g.npy", out_dir=tmp_path / "t")


def test_object_id_from_dexonomy_paths():
    assert (
        object_id_from_path("a/DGN_2k/processed_data/core_mug_8f/mesh/coacd.obj") == "core_mug_8f"
    )
    assert object_id_from_path("objs/banana.obj") == "banana"
    assert scale_folder(0.06, 0) == "scale006_pose000"
    assert scale_folder(1.0, 2) == "scale100_pose002"
    assert scale_folder(0.0615, 0) == "scale6p15_pose000"


# -- export to DexGraspBench and back ---------------------------------------------------------


def _store_table(tmp_path: Path, grasps: Grasp, pose: np.ndarray | None = None) -> GraspTable:
    """A table like ours: an object store folder (convex.obj + mesh.obj) and metadata."""
    obj = tmp_path / "store" / "objects" / "mug-0001"
    save_convex_pieces(obj / "convex.obj", [(v * 0.05, f) for v, f in PIECES])
    whole = trimesh.util.concatenate([trimesh.Trimesh(v * 0.05, f) for v, f in PIECES])
    whole.export(obj / "mesh.obj")
    n = len(grasps)
    return GraspTable(
        grasps=grasps,
        object_id=["mug-0001"] * n,
        object_path=[str(obj / "convex.obj")] * n,
        object_scale=np.array([1.0, 1.0, 0.8][:n] if n <= 3 else np.ones(n)),
        object_pose=None if pose is None else np.tile(pose, (n, 1)),
        grasp_id=[f"gen/{i:03d}" for i in range(n)],
        category=["mug"] * n,
        grasp_type=["Power Sphere", None, "Tripod"][:n],
        instruction=["Hold the mug.", "Use it.", None][:n],
        source="dexter-lm",
    )


@pytest.mark.parametrize("pose", [None, ROTATED], ids=["object-frame", "rotated"])
def test_export_to_dexgraspbench_layout_and_back(tmp_path, pose):
    g = _grasps(3)
    table = _store_table(tmp_path, g, pose)
    out = tmp_path / "DexGraspBench" / "output" / "dexter_shadow"
    report = export_dexonomy(table, out)
    assert (report.grasps, report.objects_written, report.stages_derived) == (3, 1, 0)
    files = sorted(p.relative_to(out).as_posix() for p in out.rglob("*.npy"))
    assert files == ["graspdata/mug-0001/scale080_pose000/0.npy",
                     "graspdata/mug-0001/scale100_pose000/0.npy",
                     "graspdata/mug-0001/scale100_pose000/1.npy"]  # fmt: skip
    rec = np.load(out / files[1], allow_pickle=True).item()
    assert list(rec)[:6] == ["obj_pose", "obj_scale", "obj_path", "pregrasp_qpos",
                             "grasp_qpos", "squeeze_qpos"]  # fmt: skip
    assert rec["obj_pose"].shape == (7,) and isinstance(rec["obj_scale"], np.float64)
    assert rec["grasp_qpos"].shape == (29,) and rec["grasp_qpos"].dtype == np.float64
    assert rec["obj_path"] == str((out / "objects" / "mug-0001").resolve())
    expected = object_to_world(to_layout(g[0], "dexonomy29"), table.object_pose[0])[0]
    np.testing.assert_allclose(rec["grasp_qpos"], expected, atol=1e-12)
    # the object folder in MeshProcess's layout, its mass info giving exactly 0.1 kg
    folder = out / "objects" / "mug-0001"
    names = sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file())
    assert names == ["info/simplified.json", "mesh/coacd.obj", "mesh/simplified.obj",
                     "urdf/coacd.urdf", "urdf/coacd.xml", "urdf/meshes/convex_piece_000.obj",
                     "urdf/meshes/convex_piece_001.obj"]  # fmt: skip
    obj = read_object_folder(folder)
    assert obj.density == 1.0 and obj.scale == 1.0
    assert obj.mass == pytest.approx(PIECES_VOLUME * 0.05**3, rel=1e-6)
    assert obj.simulated_mass == pytest.approx(0.1, rel=1e-6)
    model = mujoco.MjModel.from_xml_path(str(folder / "urdf" / "coacd.xml"))
    assert model.ngeom == 2
    assert not list(out.glob(".dexter-export-*"))  # no temporary folder left behind
    # re-imported: the same grasps, ids, objects, scales, poses and annotations
    back = import_dexonomy(out, out_dir=tmp_path / "again")
    info = back.extra["dexonomy_objects"]["mug-0001"]  # a re-export reuses the folder
    assert Path(info["folder"]) == folder.resolve() and info["dexgraspbench_mass_kg"] == 0.1
    order = [back.grasp_id.index(i) for i in table.grasp_id]
    back = back.select(order)
    np.testing.assert_allclose(back.grasps.qpos, table.grasps.qpos, atol=1e-12)
    np.testing.assert_allclose(back.grasps.pregrasp_qpos, table.grasps.pregrasp_qpos, atol=1e-12)
    np.testing.assert_allclose(back.grasps.squeeze_qpos, table.grasps.squeeze_qpos, atol=1e-12)
    assert back.object_id == table.object_id and back.category == table.category
    assert back.grasp_type == table.grasp_type and back.instruction == table.instruction
    np.testing.assert_allclose(back.object_scale, table.object_scale)
    np.testing.assert_allclose(back.object_pose, table.object_pose)
    for (v, _), (w, _) in zip(load_convex_pieces(tmp_path / "again" / back.object_path[0]),
                              load_convex_pieces(table.object_path[0])):  # fmt: skip
        np.testing.assert_allclose(v, w, atol=1e-9)


def test_export_derives_missing_stages_with_the_eval_rule(tmp_path):
    g = _grasps(2, stages=False)
    table = _store_table(tmp_path, g)
    report = export_dexonomy(table, tmp_path / "out")
    assert report.stages_derived == 2
    rec = np.load(tmp_path / "out/graspdata/mug-0001/scale100_pose000/0.npy", allow_pickle=True)
    prox = HandObjectProximity(load_convex_pieces(table.object_path[0]))
    lower, upper = prox.model.jnt_range[1:, 0], prox.model.jnt_range[1:, 1]
    pre, sq = derive_stages(g.qpos[0], prox, lower, upper)
    np.testing.assert_allclose(rec.item()["pregrasp_qpos"], to_layout(Grasp(pre), "dexonomy29")[0])
    np.testing.assert_allclose(rec.item()["squeeze_qpos"], to_layout(Grasp(sq), "dexonomy29")[0])


def test_export_reuses_dexgraspbench_folders_and_refuses_a_used_folder(tmp_path):
    exp = _write_dgb_repo(tmp_path / "DGB", _grasps(2), IDENTITY)
    table = import_dexonomy(exp, out_dir=tmp_path / "t")
    report = export_dexonomy(table, tmp_path / "out", relative_to=tmp_path / "DGB")
    assert (report.objects_written, report.objects_reused) == (0, 1)
    assert not (tmp_path / "out" / "objects").exists()
    f = tmp_path / "out" / "graspdata" / DGB_OBJECT / "scale006_pose000" / "1.npy"
    rec = np.load(f, allow_pickle=True).item()
    assert rec["obj_path"] == f"assets/example_object/{DGB_OBJECT}"  # as DexGraspBench wrote it
    orig = np.load(next((exp / "graspdata").rglob("1.npy")), allow_pickle=True).item()
    np.testing.assert_allclose(rec["grasp_qpos"], orig["grasp_qpos"], atol=1e-6)
    with pytest.raises(ValueError, match="already exists; export to a new folder"):
        export_dexonomy(table, tmp_path / "out")


def test_failed_export_leaves_nothing(tmp_path, monkeypatch):
    table = _store_table(tmp_path, _grasps(3))
    calls = []

    def save(path, rec, **kw):
        calls.append(path)
        if len(calls) == 2:
            raise OSError(28, "No space left on device")
        with open(path, "wb") as fh:
            np.lib.format.write_array(fh, np.array(rec, dtype=object))

    monkeypatch.setattr(np, "save", save)
    with pytest.raises(OSError, match="No space left"):
        export_dexonomy(table, tmp_path / "out")
    assert list((tmp_path / "out").iterdir()) == []


def test_cli_export_and_import(tmp_path, capsys):
    table = _store_table(tmp_path, _grasps(3))
    src = write_grasp_table(tmp_path / "gen.parquet", table)
    out = tmp_path / "dgb"
    assert main(["export", str(src), "--format", "dexonomy", "--out", str(out)]) == 0
    assert "wrote 3 grasps of 1 objects" in capsys.readouterr().out
    back = tmp_path / "back.parquet"
    assert main(["import", "--format", "dexgraspbench", "--src", str(out), "--out", str(back)]) == 0
    printed = capsys.readouterr().out
    assert "1 DexGraspBench object folders" in printed and "simulates them at 0.1 kg" in printed
    np.testing.assert_allclose(
        np.sort(read_grasp_table(back).grasps.qpos, axis=0), np.sort(table.grasps.qpos, axis=0),
        atol=1e-12,
    )  # fmt: skip
    assert main(["export", str(src), "--format", "dexonomy", "--out", str(out)]) == 2
    assert "already exists" in capsys.readouterr().err


# -- DexGYS ----------------------------------------------------------------------------------


def _dexgys_release(tmp_path: Path, g: Grasp) -> tuple[Path, Path]:
    """DexGYS's data/dexgys JSONs and OakInk's data/oakink/shape, as the official code reads."""
    shape = tmp_path / "oakink" / "shape"
    meta = shape / "metaV2"
    meta.mkdir(parents=True)
    (meta / "object_id.json").write_text(json.dumps(
        {"C26001": {"name": "contactpose_mug", "attr": ["mug", "ceramic"]}}))  # fmt: skip
    (meta / "virtual_object_id.json").write_text(json.dumps(
        {"s20101": {"name": "bottle_s20101", "attr": ["bottle"]}}))  # fmt: skip
    centre = np.array([0.1, -0.05, 0.2])  # OakInk's own origin is off-centre
    mug = trimesh.creation.box(extents=(0.05, 0.03, 0.12))
    mug.apply_translation(centre)
    for variant, mesh in (("align", trimesh.creation.box(extents=(0.3, 0.3, 0.3))),
                          ("align_ds", mug)):  # fmt: skip
        d = shape / "OakInkObjectsV2" / "contactpose_mug" / variant
        d.mkdir(parents=True)
        mesh.export(d / f"contactpose_mug_{variant}.obj")
    d = shape / "OakInkVirtualObjectsV2" / "bottle_s20101" / "align_ds"
    d.mkdir(parents=True)
    trimesh.creation.box(extents=(0.04, 0.04, 0.04)).export(d / "bottle_s20101_align.ply")
    (d / "notes.ply").write_bytes(b"")  # a second file: DexGYS picks the one named *align*
    vec = to_layout(g, "dexgys28")
    rec = [{"guidance": f"Hold the mug by its side, grasp {i}.", "dex_grasp": vec[i].tolist(),
            "obj_id": "C26001", "cate_id": "mug", "action_id": "0002"}
           for i in range(3)]  # fmt: skip
    rec.append({"guidance": "Use the bottle.", "dex_grasp": vec[3].tolist(), "obj_id": "s20101",
                "cate_id": "bottle", "action_id": "0001"})  # fmt: skip
    data = tmp_path / "dexgys"
    data.mkdir()
    (data / "train_with_guide_v2.1.json").write_text(json.dumps(rec))
    (data / "test_with_guide_v2.1.json").write_text(
        json.dumps([{**rec[0], "dex_grasp": vec[4].tolist(), "action_id": "0004"}])
    )
    return data, tmp_path / "oakink"


def test_dexgys_release_with_oakink_shape_folder(tmp_path):
    g = _grasps(5, stages=False)
    data, oakink = _dexgys_release(tmp_path, g)
    out = tmp_path / "tables"
    table = import_dexgys(data, oakink, out, num_points=500, coacd=FAST_COACD,
                          cache_dir=tmp_path / "cache")  # fmt: skip
    assert len(table) == 5
    order = [4, 0, 1, 2, 3]  # test_with_guide sorts first
    _same_poses(table.grasps.qpos, g.qpos[order])
    assert table.instruction[0] == "Hold the mug by its side, grasp 0."
    assert table.instruction[-1] == "Use the bottle."
    assert table.object_id == ["C26001"] * 4 + ["s20101"]
    assert table.category == ["mug"] * 4 + ["bottle"]
    assert table.grasp_id[0] == "dexgys/test_with_guide_v2.1/000000"
    assert table.extra["dexgys_action_id"] == ["0004", "0002", "0002", "0002", "0001"]
    assert table.extra["dexgys_intent"] == ["hand over", "hold", "hold", "hold", "use"]
    # the align_ds mesh (not align), re-centred at its bounding-box centre, in metres
    v = np.concatenate([p[0] for p in load_convex_pieces(out / table.object_path[1])])
    np.testing.assert_allclose((v.min(0) + v.max(0)) / 2, 0.0, atol=1e-9)
    np.testing.assert_allclose(v.max(0) - v.min(0), [0.05, 0.03, 0.12], atol=1e-9)
    v = np.concatenate([p[0] for p in load_convex_pieces(out / table.object_path[4])])
    np.testing.assert_allclose(v.max(0) - v.min(0), [0.04, 0.04, 0.04], atol=1e-9)
    assert (out / "objects" / "C26001" / "points.npz").is_file()
    assert (out / "objects.jsonl").is_file()
    # --meshes may also name the shape folder itself
    again = import_dexgys(data / "train_with_guide_v2.1.json", oakink / "shape", out)
    assert len(again) == 4


def test_dexgys_errors(tmp_path):
    g = _grasps(5, stages=False)
    data, oakink = _dexgys_release(tmp_path, g)
    f = tmp_path / "one.json"
    vec = to_layout(g, "dexgys28")[0].tolist()
    f.write_text(json.dumps([{"guidance": "x", "dex_grasp": vec[:27], "obj_id": "C26001"}]))
    with pytest.raises(ValueError, match="record 0: dex_grasp has 27 values"):
        import_dexgys(f, oakink, tmp_path / "o")
    f.write_text(json.dumps([{"guidance": "x", "dex_grasp": vec, "obj_id": "X99999"}]))
    with pytest.raises(FileNotFoundError, match="'X99999': not in .*metaV2"):
        import_dexgys(f, oakink, tmp_path / "o")
    f.write_text(json.dumps([{"dex_grasp": vec, "obj_id": "C26001"}]))
    with pytest.raises(ValueError, match="record 0 lacks 'guidance'"):
        import_dexgys(f, oakink, tmp_path / "o")
    f.write_text(json.dumps({"data": []}))
    with pytest.raises(ValueError, match="expected a list of records"):
        import_dexgys(f, oakink, tmp_path / "o")
    extra = oakink / "shape" / "OakInkObjectsV2" / "contactpose_mug" / "align_ds" / "x_align.obj"
    extra.write_text("v 0 0 0\n")
    f.write_text(json.dumps([{"guidance": "x", "dex_grasp": vec, "obj_id": "C26001"}]))
    with pytest.raises(FileNotFoundError, match="expected one .obj/.ply in .*align_ds, found 2"):
        import_dexgys(f, oakink, tmp_path / "o")


def test_dexgys_folder_without_oakink_metadata(tmp_path):
    meshes = tmp_path / "meshes"
    (meshes / "C12001").mkdir(parents=True)
    trimesh.creation.box(extents=(0.04, 0.04, 0.04)).export(meshes / "C12001" / "model.ply")
    vec = to_layout(_grasps(1, stages=False), "dexgys28")[0].tolist()
    f = tmp_path / "train.json"
    f.write_text(json.dumps([{"guidance": "x", "dex_grasp": vec, "obj_id": "C12001"}]))
    table = import_dexgys(f, meshes, tmp_path / "o", num_points=200, coacd=FAST_COACD)
    assert table.object_id == ["C12001"] and table.category == [None]


# -- DexGraspNet -----------------------------------------------------------------------------


def test_dexgraspnet_fixture_round_trip(tmp_path):
    g = _grasps(3, stages=False)
    hand = ShadowHand()
    mix = np.random.default_rng(1).uniform(0.1, 0.9, (3, 22))  # inside every joint's limits
    g.qpos[:, 7:] = hand.joint_lower + mix * (hand.joint_upper - hand.joint_lower)
    g = Grasp(g.qpos)
    (tmp_path / "dataset").mkdir()
    np.save(tmp_path / "dataset" / "core-box-0001.npy",
            np.array(to_dexgraspnet(g, 0.08), dtype=object), allow_pickle=True)  # fmt: skip
    save_convex_pieces(tmp_path / "meshdata" / "core-box-0001" / "coacd" / "decomposed.obj",
                       PIECES)  # fmt: skip
    table = import_dexgraspnet(tmp_path, out_dir=tmp_path)
    _same_poses(table.grasps.qpos, g.qpos)
    assert table.category == ["box"] * 3
    np.testing.assert_allclose(table.object_scale, 0.08)


def test_dexgraspnet_refuses_a_file_that_is_not_a_grasp_list(tmp_path):
    (tmp_path / "dataset").mkdir()
    np.save(tmp_path / "dataset" / "x.npy", np.zeros((3, 28)))
    with pytest.raises(ValueError, match="x.npy: not a DexGraspNet grasp file"):
        import_dexgraspnet(tmp_path)
    np.save(tmp_path / "dataset" / "x.npy", np.array([{"scale": 0.1}], dtype=object))
    with pytest.raises(ValueError, match="x.npy: record 0: expected a dict with 'qpos'"):
        import_dexgraspnet(tmp_path)


def test_dexgraspnet_real_release(dexgraspnet_dir, tmp_path):
    table = import_dexgraspnet(dexgraspnet_dir, out_dir=tmp_path)
    assert len(table) == 699 and len(set(table.object_id)) == 3
    back = read_grasp_table(write_grasp_table(tmp_path / "dgn.parquet", table))
    np.testing.assert_array_equal(back.grasps.qpos, table.grasps.qpos)


# -- real samples, when present ---------------------------------------------------------------


def _env_dir(name: str, needs: str, what: str) -> Path:
    value = os.environ.get(name)
    if not value:
        pytest.skip(f"{name} not set: point it at {what} to run this check on the real files")
    path = Path(value)
    if not (path / needs).exists():
        pytest.skip(f"{name}={path} lacks {needs} ({what})")
    return path


@pytest.fixture
def real_dexgraspbench() -> Path:
    return _env_dir(
        "DEXTER_DEXGRASPBENCH",
        "output/example_shadow/graspdata",
        "a DexGraspBench checkout (output/example_shadow and assets/example_object)",
    )


def test_real_dexgraspbench_example_output(real_dexgraspbench, tmp_path):
    """DexGraspBench's own example output imported unmodified (issue 21's acceptance figures)."""
    table = import_dexonomy(real_dexgraspbench / "output" / "example_shadow", out_dir=tmp_path)
    table = read_grasp_table(write_grasp_table(tmp_path / "dgb.parquet", table))
    assert len(table) == 400 and len(set(table.object_id)) == 5
    summary = summarize_table(table, progress=False)
    for object_id, o in summary["objects"].items():
        assert o["n"] == 80, object_id
        assert o["frac_two_links_within_5mm"] >= 0.99, object_id
        assert o["max_penetration_m"]["median"] < 0.002, object_id
    for info in table.extra["dexonomy_objects"].values():
        assert 0.09 < info["dexgraspbench_mass_kg"] <= 0.1
    out = tmp_path / "export"
    export_dexonomy(table, out)
    back = import_dexonomy(out, out_dir=tmp_path / "back")
    back = back.select([back.grasp_id.index(i) for i in table.grasp_id])
    np.testing.assert_allclose(back.grasps.qpos, table.grasps.qpos, atol=1e-12)
    np.testing.assert_allclose(back.grasps.squeeze_qpos, table.grasps.squeeze_qpos, atol=1e-12)


@pytest.fixture
def real_dexgys() -> tuple[Path, Path]:
    data = _env_dir("DEXTER_DEXGYS", "test_with_guide_v2.1.json", "DexGYS's data/dexgys folder")
    oakink = _env_dir("DEXTER_OAKINK", "shape/metaV2", "OakInk's data/oakink folder")
    return data, oakink


def test_real_dexgys_release(real_dexgys, tmp_path):
    """The first 100 test records of the real release, with their OakInk align_ds meshes."""
    data, oakink = real_dexgys
    records = json.loads((data / "test_with_guide_v2.1.json").read_text())[:100]
    subset = tmp_path / "test_with_guide_v2.1.json"
    subset.write_text(json.dumps(records))
    table = import_dexgys(subset, oakink, tmp_path / "out")
    table = read_grasp_table(write_grasp_table(tmp_path / "out" / "gys.parquet", table))
    assert len(table) == 100
    summary = summarize_table(table, progress=False)
    assert summary["frac_two_links_within_5mm"] >= 0.5  # wrong frames give ~0
