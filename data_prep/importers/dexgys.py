"""Import DexGYS ("Grasp as You Say", Wei et al. 2024) grasps into a grasp table.

The public release (Hugging Face dataset ``wyl2077/DexGYS``, read by the official code's
``datasets/task_dex_datasets.py``) is two JSON files, ``train_with_guide_v2.1.json`` and
``test_with_guide_v2.1.json``, each a list of records::

    {"guidance": "...", "dex_grasp": [28 floats], "obj_id": "C26001", "cate_id": "mug",
     "action_id": "0002"}

``dex_grasp`` is the ``dexgys28`` layout (:mod:`dexter_lm.grasp.layouts`): palm translation +
axis-angle + 22 joints in the ``robot0:`` order, in the frame of the OakInk object mesh
(metres) re-centred at its bounding-box centre. ``action_id`` is OakInk's intent (0001 use,
0002 hold, 0003 lift, 0004 hand over).

The meshes come from OakInk's ``shape`` folder, found the way DexGYS finds them::

    shape/metaV2/object_id.json            {obj_id: {"name": ..., ...}}  real objects
    shape/metaV2/virtual_object_id.json    the same for virtual objects
    shape/OakInkObjectsV2/<name>/align_ds/<file>.obj|.ply          (virtual objects:
    shape/OakInkVirtualObjectsV2/<name>/align_ds/<file>.obj|.ply    …VirtualObjectsV2)

OakInk ships each object as ``align`` (full) and ``align_ds`` (downsampled); DexGYS's own
evaluator (penetration, Q1) and its training point clouds use ``align_ds``, so the importer
does too (of several files there, the one with ``align`` in its name, as DexGYS picks). The
centre is taken, like DexGYS, over all of the file's vertices. ``--meshes`` may name the
``shape`` folder or the folder above it (DexGYS's ``data/oakink``). A folder without
``metaV2`` is searched for ``{obj_id}.obj|.ply`` instead (meshes gathered by hand).

Each object is decomposed into convex pieces and written to an object store in ``out_dir``
(``objects/<obj_id>/`` with ``convex.obj`` and 10k surface points), so the table's
``object_path`` and ``dexter prep build --objects OUT_DIR`` both work. ``guidance`` becomes
the grasp's ``instruction``; DexGYS has no Feix grasp type, so ``grasp_type`` stays empty.
``action_id``, its intent and each row's source file are kept in the table's ``extra``
metadata (``dexgys_action_id``, ``dexgys_intent``, ``dexgys_file``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import trimesh

from data_prep.importers.common import path_ref
from data_prep.objects.convex import CoacdParams
from data_prep.objects.mesh_import import import_mesh
from data_prep.objects.pipeline import make_record
from data_prep.objects.store import ObjectStore
from dexter_lm.grasp.grasp import Grasp
from dexter_lm.grasp.layouts import from_layout
from dexter_lm.grasp.table import GraspTable

MESH_SUFFIXES = (".obj", ".ply")
RELEASE_FILES = ("train_with_guide_v2.1.json", "test_with_guide_v2.1.json")
META_FILES = {
    "object_id.json": "OakInkObjectsV2",
    "virtual_object_id.json": "OakInkVirtualObjectsV2",
}
MESH_VARIANT = "align_ds"  # the downsampled mesh DexGYS's evaluator uses
INTENTS = {1: "use", 2: "hold", 3: "lift", 4: "hand over"}


def _json_files(src: Path) -> list[Path]:
    if src.is_file():
        return [src]
    if src.is_dir():
        files = sorted(src.glob("*.json"))
        if files:
            return files
    raise FileNotFoundError(
        f"no DexGYS JSON files at {src} (a .json file or a folder of them, as DexGYS ships "
        f"{' and '.join(RELEASE_FILES)})"
    )


def _records(path: Path) -> list[dict]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"{path}: not a readable DexGYS JSON file ({err})") from err
    if not isinstance(data, list) or not all(isinstance(r, dict) for r in data):
        raise ValueError(f"{path}: expected a list of records (JSON objects), as DexGYS ships")
    return data


def _field(rec: dict, i: int, path: Path, name: str):
    if name not in rec:
        raise ValueError(f"{path}: record {i} lacks {name!r}")
    return rec[name]


def oakink_shape_dir(meshes: Path) -> Path | None:
    """OakInk's ``shape`` folder at or directly below ``meshes`` (holding ``metaV2``)."""
    for candidate in (meshes, meshes / "shape"):
        if (candidate / "metaV2").is_dir():
            return candidate
    return None


class MeshFinder:
    """obj_id → mesh file, by OakInk's metadata when present, else by file name."""

    def __init__(self, meshes: Path) -> None:
        if not meshes.is_dir():
            raise FileNotFoundError(f"meshes: folder not found: {meshes}")
        self.meshes = meshes
        self.shape = oakink_shape_dir(meshes)
        self.meta: dict[str, tuple[str, Path]] = {}  # obj_id → (name, objects folder)
        if self.shape is not None:
            for file, folder in META_FILES.items():
                path = self.shape / "metaV2" / file
                if not path.is_file():
                    continue
                try:
                    entries = json.loads(path.read_text(encoding="utf-8"))
                except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
                    raise ValueError(
                        f"{path}: not a readable OakInk metadata file ({err})"
                    ) from err
                if not isinstance(entries, dict):
                    raise ValueError(f"{path}: expected {{obj_id: {{'name': ...}}}}")
                for oid, entry in entries.items():
                    if not isinstance(entry, dict) or not isinstance(entry.get("name"), str):
                        raise ValueError(f"{path}: entry {oid!r} lacks a 'name'")
                    self.meta.setdefault(oid, (entry["name"], self.shape / folder))

    def __call__(self, obj_id: str) -> Path:
        if self.shape is not None:
            return self._oakink(obj_id)
        return find_mesh(self.meshes, obj_id)

    def _oakink(self, obj_id: str) -> Path:
        if obj_id not in self.meta:
            raise FileNotFoundError(
                f"obj_id {obj_id!r}: not in {self.shape}/metaV2/{' or '.join(META_FILES)}"
            )
        name, folder = self.meta[obj_id]
        variant = folder / name / MESH_VARIANT
        found = sorted(
            p for p in variant.glob("*") if p.is_file() and p.suffix.lower() in MESH_SUFFIXES
        )
        if len(found) > 1:
            found = [p for p in found if "align" in p.name]
        if len(found) != 1:
            raise FileNotFoundError(
                f"obj_id {obj_id!r}: expected one .obj/.ply in {variant}, found {len(found)}"
            )
        return found[0]


def find_mesh(meshes: Path, obj_id: str) -> Path:
    """``{obj_id}.obj|.ply`` in ``meshes``, in ``meshes/{obj_id}/``, or anywhere below."""
    for suffix in MESH_SUFFIXES:
        if (meshes / f"{obj_id}{suffix}").is_file():
            return meshes / f"{obj_id}{suffix}"
    folder = meshes / obj_id
    if folder.is_dir():
        found = sorted(p for p in folder.rglob("*") if p.suffix.lower() in MESH_SUFFIXES)
        if found:
            return found[0]
    for suffix in MESH_SUFFIXES:
        found = sorted(meshes.rglob(f"{obj_id}{suffix}"))
        if found:
            return found[0]
    raise FileNotFoundError(
        f"obj_id {obj_id!r}: no mesh {obj_id}.obj/.ply under {meshes} (and no OakInk metaV2 there)"
    )


def dexgys_centre(path: Path) -> np.ndarray:
    """The bounding-box centre of every vertex in the file, as DexGYS computes it."""
    try:
        loaded = trimesh.load(path, process=False, force="mesh", skip_materials=True)
    except Exception as err:  # noqa: BLE001 - trimesh raises many types for unreadable files
        raise ValueError(f"{path}: cannot read mesh ({err})") from err
    v = np.asarray(getattr(loaded, "vertices", np.empty((0, 3))), dtype=np.float64)
    if len(v) == 0:
        raise ValueError(f"{path}: no vertices")
    return (v.min(axis=0) + v.max(axis=0)) / 2


def _intent(action_id) -> str | None:
    try:
        return INTENTS.get(int(action_id))
    except (TypeError, ValueError):
        return None


def import_dexgys(
    src: str | Path,
    meshes: str | Path,
    out_dir: str | Path,
    *,
    num_points: int = 10_000,
    coacd: CoacdParams | None = None,
    cache_dir: str | Path | None = None,
) -> GraspTable:
    """DexGYS JSON file(s) at ``src`` + OakInk meshes → a grasp table; objects go to an
    object store in ``out_dir`` (see the module docstring)."""
    src, meshes, out_dir = Path(src), Path(meshes), Path(out_dir)
    finder = MeshFinder(meshes)
    rows, ids, cats, texts, actions, files, gids = [], [], [], [], [], [], []
    for path in _json_files(src):
        for i, rec in enumerate(_records(path)):
            try:
                grasp = np.asarray(_field(rec, i, path, "dex_grasp"), dtype=np.float64).reshape(-1)
            except (TypeError, ValueError) as err:
                raise ValueError(f"{path}: record {i}: dex_grasp is not numeric ({err})") from err
            if grasp.shape != (28,) or not np.isfinite(grasp).all():
                raise ValueError(
                    f"{path}: record {i}: dex_grasp has {grasp.size} values, need 28 finite ones"
                )
            text = _field(rec, i, path, "guidance")
            if not isinstance(text, str):
                raise ValueError(f"{path}: record {i}: guidance must be a string")
            rows.append(grasp)
            ids.append(str(_field(rec, i, path, "obj_id")))
            cats.append(str(rec["cate_id"]) if rec.get("cate_id") is not None else None)
            texts.append(text)
            actions.append(None if rec.get("action_id") is None else str(rec["action_id"]))
            files.append(path.name)
            gids.append(f"dexgys/{path.stem}/{i:06d}")
    if not rows:
        raise ValueError(f"{src}: no DexGYS records")
    grasps: Grasp = from_layout(np.stack(rows), "dexgys28")
    store = ObjectStore(out_dir)
    params = coacd if coacd is not None else CoacdParams()
    object_path = {}
    for oid in sorted(set(ids)):
        if not store.is_complete(oid):
            mesh_path = finder(oid)
            category = next((c for o, c in zip(ids, cats) if o == oid and c), None)
            asset = import_mesh(mesh_path, scale=1.0, center="none", category=category or "object")
            asset.mesh.apply_translation(-dexgys_centre(mesh_path))
            asset.params["center"] = "dexgys_bbox"
            asset.object_id = oid
            record, _ = make_record(asset, n_points=num_points, coacd=params, cache_dir=cache_dir)
            store.write(record)
        object_path[oid] = path_ref(store.path(oid) / "convex.obj", out_dir)
    store.write_index()
    return GraspTable(
        grasps=grasps,
        object_id=ids,
        object_path=[object_path[o] for o in ids],
        object_scale=np.ones(len(ids)),
        grasp_id=gids,
        category=cats,
        instruction=texts,
        source="dexgys",
        extra={
            "dexgys_action_id": actions,
            "dexgys_intent": [_intent(a) for a in actions],
            "dexgys_file": files,
        },
    )
