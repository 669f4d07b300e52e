"""Dexonomy / BODex / DexGraspBench grasp files ↔ grasp tables.

The layout is DexGraspBench's (public repository JYChen18/DexGraspBench): the format its
evaluator reads, and the one BODex and Dexonomy grasps are converted to (its
``src/main.py task=format``) before they are judged. An experiment folder holds::

    graspdata/<object>/scale006_pose000/<i>.npy     one grasp per file (evaluation/ and
                                                    succgrasp/ hold copies and links)

and each file a pickled dict::

    obj_path       str      the object FOLDER (below), relative to the DexGraspBench
                            repository root (its working directory) or absolute
    obj_scale      float64  the object's meshes are multiplied by this
    obj_pose       (7,)     float64, the object in the world: xyz + wxyz
    pregrasp_qpos  (29,)    float32 in the example output; approach pose
    grasp_qpos     (29,)    the grasp
    squeeze_qpos   (29,)    the squeeze target

Files holding several grasps as ``(K, 29)`` stages (and ``(K, 7)`` poses) are read too. The
poses are the MuJoCo free joint of the Shadow Hand XML's root in the world plus 22 joints in
Menagerie's numbering (layout ``dexonomy29``, :mod:`dexter_lm.grasp.layouts`); the importer
brings them into the object frame and converts them to ``dexter29``.

An object folder (MeshProcess layout) holds several meshes of one object::

    mesh/normalized.obj, mesh/simplified.obj      visual meshes (DexGraspBench draws simplified)
    mesh/coacd.obj                                CoACD pieces as ``o`` groups
    urdf/coacd.urdf, urdf/coacd.xml               robot / MJCF descriptions of those pieces
    urdf/meshes/convex_piece_XXX.obj              one convex piece per file
    info/simplified.json                          mass, density, scale, gravity_center, obb

DexGraspBench's simulator collides every file in ``urdf/meshes`` (its ``MjHO._add_object``),
so the importer uses exactly those pieces: they are merged into one convex-pieces OBJ in
``out_dir/dexonomy_objects/<object>/`` (named by a hash of its content, so re-imports reuse it
and two different folders of the same name never overwrite each other), which the table's
``object_path`` points to. ``info/simplified.json`` gives the object's volume at unit scale
(``mass / (density × scale³)``); DexGraspBench sets the density so that this volume weighs its
``obj_mass`` (0.1 kg), and MuJoCo then weighs the pieces, so the mass it simulates is
``0.1 × (pieces' volume / info volume)``. That mass, and the folder, are recorded per object in
the table's ``extra["dexonomy_objects"]``; a folder whose info disagrees with its pieces by more
than a factor of 1.5 gets a warning (DexGraspBench would simulate an object of that odd mass).

``obj_path`` may also name a mesh file (older files and other tools): an OBJ is read as convex
pieces directly (``o`` groups, or one piece); another format is decomposed into
``out_dir/objects/<object>/convex.obj``. Raw BODex / Dexonomy output (``scene_path`` instead of
``obj_path``) is refused with the command that converts it.

:func:`export_dexonomy` writes a grasp table back in this layout, with a MeshProcess-style
object folder per object, so DexGraspBench itself can judge the grasps.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import ConvexHull

from data_prep.importers.common import path_ref
from data_prep.objects.convex import convex_pieces
from dexter_lm.geometry.convex_obj import load_convex_pieces, save_convex_pieces
from dexter_lm.grasp.grasp import Grasp
from dexter_lm.grasp.layouts import dexonomy_world_to_object, from_layout, to_layout
from dexter_lm.grasp.rotation import quat_multiply, quat_to_matrix
from dexter_lm.grasp.table import GraspTable
from dexter_lm.hand.contact import HandObjectProximity
from dexter_lm.io.atomic import atomic_write_json, atomic_write_text
from dexter_lm.io.safe_pickle import load_npy
from eval.derive import DeriveRule, derive_stages

STAGES = ("pregrasp_qpos", "grasp_qpos", "squeeze_qpos")
PIECES_DIR = Path("urdf") / "meshes"
INFO_FILE = Path("info") / "simplified.json"
DGB_OBJECT_MASS = 0.1  # kg: DexGraspBench's task.obj_mass, the mass every object is given
MASS_RATIO_WARN = 1.5  # info volume vs pieces' volume beyond which the folder looks wrong
# optional per-grasp string keys our export adds (DexGraspBench reads only the keys it knows)
TEXT_KEYS = ("grasp_id", "object_id", "category", "grasp_type", "instruction")
_GENERIC = {"mesh", "meshes", "coacd", "decomposed", "simplified", "convex", "textured",
            "model", "urdf", "processed_data", "raw"}  # fmt: skip

Piece = tuple[np.ndarray, np.ndarray]


# -- reading ----------------------------------------------------------------------------------


def _records(path: Path) -> list[dict]:
    data = load_npy(path)  # Dexonomy's own format is a pickled dict: read it as data only
    if data.dtype == object:
        data = data.item() if data.shape == () else list(data.reshape(-1))
    recs = data if isinstance(data, list) else [data]
    if not recs or not all(isinstance(r, dict) for r in recs):
        raise ValueError(f"{path}: expected a dict with obj_path, obj_pose, grasp_qpos, ...")
    return recs


def object_id_from_path(path: str | Path) -> str:
    """``…/core_bottle_1a7b/mesh/coacd.obj`` → ``core_bottle_1a7b``: the nearest name that is
    not a generic mesh file or folder name."""
    p = Path(path)
    for name in [p.stem, *(q.name for q in p.parents)]:
        if name and name.lower() not in _GENERIC:
            return name
    return p.stem


def _category(object_id: str) -> str:
    parts = re.split(r"[-_]", object_id)
    if len(parts) >= 2 and parts[0].lower() in ("core", "sem", "ddg", "mujoco", "oakink"):
        name = parts[2] if parts[1].lower() in ("gd", "kit", "ycb") and len(parts) > 2 else parts[1]
        return name.lower()
    return parts[0].lower()


def _resolve(obj_path: str, npy: Path, mesh_root: Path | None) -> Path:
    p = Path(obj_path)
    if p.is_absolute():
        candidates = [p]
    else:  # DexGraspBench stores paths relative to its repository root: try every folder above
        bases = ([mesh_root] if mesh_root is not None else []) + [npy.parent, *npy.parents]
        candidates = [b / p for b in bases]
    for c in candidates:
        if c.is_file() or c.is_dir():
            return c
    hint = "" if mesh_root is not None else " (pass --mesh-root: the folder it is relative to)"
    raise FileNotFoundError(f"{npy}: obj_path {obj_path!r} not found, tried {candidates[0]}{hint}")


def _hull_volume(vertices: np.ndarray) -> float:
    try:
        return float(ConvexHull(vertices).volume)
    except Exception:  # noqa: BLE001 - a flat scrap weighs nothing
        return 0.0


@dataclass
class ObjectFolder:
    """One MeshProcess object folder as DexGraspBench's simulator sees it."""

    folder: Path
    pieces: list[Piece]  # unit scale, object frame
    mass: float
    density: float
    scale: float

    @property
    def info_volume(self) -> float:
        """The object's volume at scale 1, as DexGraspBench derives it from the info file."""
        return self.mass / (self.density * self.scale**3)

    @property
    def pieces_volume(self) -> float:
        return float(sum(_hull_volume(v) for v, _ in self.pieces))

    @property
    def simulated_mass(self) -> float:
        """The mass DexGraspBench simulates (kg): ``obj_mass`` rescaled by the pieces' volume."""
        return DGB_OBJECT_MASS * self.pieces_volume / self.info_volume


def read_object_folder(folder: str | Path) -> ObjectFolder:
    """The collision pieces (``urdf/meshes/*.obj``) and mass info of an object folder."""
    folder = Path(folder)
    piece_dir = folder / PIECES_DIR
    files = sorted(piece_dir.glob("*.obj")) if piece_dir.is_dir() else []
    if not files:
        raise ValueError(
            f"{folder}: not a DexGraspBench object folder: no convex pieces in {PIECES_DIR}/ "
            "(expected urdf/meshes/convex_piece_*.obj, info/simplified.json, mesh/)"
        )
    pieces = [piece for f in files for piece in load_convex_pieces(f)]
    info_path = folder / INFO_FILE
    try:
        info = json.loads(info_path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ValueError(f"{folder}: lacks {INFO_FILE} (mass, density, scale)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"{info_path}: not a readable JSON file ({err})") from err
    values = {}
    for key in ("mass", "density", "scale"):
        value = info.get(key) if isinstance(info, dict) else None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{info_path}: {key!r} must be a number, got {value!r}")
        if not np.isfinite(value) or value <= 0:
            raise ValueError(f"{info_path}: {key!r} must be positive and finite, got {value}")
        values[key] = float(value)
    return ObjectFolder(folder, pieces, **values)


def _stage(rec: dict, key: str, path: Path, k: int | None) -> np.ndarray | None:
    if key not in rec:
        if key == "grasp_qpos":
            raise ValueError(f"{path}: lacks 'grasp_qpos'")
        return None
    try:
        arr = np.asarray(rec[key], dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{path}: {key} is not numeric ({err})") from err
    arr = arr.reshape(-1, 29) if arr.size % 29 == 0 and arr.size else arr
    if arr.ndim != 2 or arr.shape[1] != 29 or (k is not None and len(arr) != k):
        raise ValueError(f"{path}: {key} has shape {np.shape(rec[key])}, expected (29,) or (K, 29)")
    if not np.isfinite(arr).all():
        raise ValueError(f"{path}: {key} has non-finite values")
    return arr


def _scale(rec: dict, path: Path, k: int) -> np.ndarray:
    try:
        s = np.asarray(rec["obj_scale"], dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{path}: obj_scale is not numeric ({err})") from err
    if s.size == 3 and k != 3:  # Dexonomy writes a per-axis scale; only a uniform one is a scale
        if not np.allclose(s, s[0]):
            raise ValueError(f"{path}: obj_scale {s.tolist()} is not uniform")
        s = s[:1]
    if s.size not in (1, k) or not np.isfinite(s).all() or np.any(s <= 0):
        raise ValueError(f"{path}: obj_scale {s.tolist()} must be 1 or {k} positive numbers")
    return np.broadcast_to(s, (k,)).copy()


def _texts(rec: dict, key: str, k: int, path: Path) -> list[str | None] | None:
    if key not in rec or rec[key] is None:
        return None
    value = rec[key]
    values = [value] if isinstance(value, str) else list(np.asarray(value, dtype=object).ravel())
    if len(values) == 1 and k > 1:
        values = values * k
    if len(values) != k or not all(v is None or isinstance(v, str) for v in values):
        raise ValueError(f"{path}: {key} must be a string or {k} strings")
    return values


def _content_name(pieces: list[Piece]) -> str:
    h = hashlib.sha256()
    for v, f in pieces:
        h.update(np.ascontiguousarray(v, np.float64).tobytes())
        h.update(np.ascontiguousarray(f, np.int64).tobytes())
    return h.hexdigest()[:10]


class _ObjectResolver:
    """obj_path → (object id, table object_path, extra info), each folder read once. The
    pieces it must write wait in ``pending`` until every grasp file has been read, so a bad
    file leaves nothing behind."""

    def __init__(self, out_dir: Path | None) -> None:
        self.out_dir = out_dir
        self.cache: dict[Path, tuple[str, str]] = {}
        self.info: dict[str, dict] = {}
        self.pending: dict[Path, list[Piece]] = {}

    def write_pending(self) -> None:
        for target, pieces in self.pending.items():
            if not target.is_file():
                save_convex_pieces(target, pieces)
        self.pending.clear()

    def __call__(self, obj_path: str, resolved: Path) -> tuple[str, str]:
        key = resolved.resolve()
        if key not in self.cache:
            self.cache[key] = self._load(obj_path, key)
        return self.cache[key]

    def _load(self, obj_path: str, path: Path) -> tuple[str, str]:
        if path.is_dir():
            oid = path.name
            obj = read_object_folder(path)
            if self.out_dir is None:
                raise ValueError(f"obj_path {path}: an object folder needs out_dir for its pieces")
            name = f"convex-{_content_name(obj.pieces)}.obj"
            target = self.out_dir / "dexonomy_objects" / oid / name
            self.pending[target] = obj.pieces
            ratio = obj.pieces_volume / obj.info_volume
            if not 1 / MASS_RATIO_WARN <= ratio <= MASS_RATIO_WARN:
                warnings.warn(
                    f"{path / INFO_FILE}: its volume {obj.info_volume:.4g} disagrees with the "
                    f"pieces' {obj.pieces_volume:.4g}: DexGraspBench simulates this object at "
                    f"{obj.simulated_mass:.3g} kg instead of {DGB_OBJECT_MASS} kg",
                    stacklevel=3,
                )
            self.info[oid] = {
                "obj_path": obj_path,
                "folder": str(path),
                "pieces": len(obj.pieces),
                "info_mass": obj.mass,
                "info_density": obj.density,
                "info_scale": obj.scale,
                "dexgraspbench_mass_kg": round(obj.simulated_mass, 6),
            }
            return oid, path_ref(target, self.out_dir)
        oid = object_id_from_path(path)
        if path.suffix.lower() == ".obj":
            return oid, path_ref(path, self.out_dir)
        if self.out_dir is None:
            raise ValueError(f"obj_path {path}: not an OBJ; pass out_dir to decompose it")
        target = self.out_dir / "objects" / oid / "convex.obj"
        if not target.is_file():
            loaded = trimesh.load(path, force="mesh", process=False)
            self.pending[target] = convex_pieces(loaded)
        return oid, path_ref(target, self.out_dir)


def grasp_files(src: str | Path) -> list[Path]:
    """The grasp ``.npy`` files at ``src``: one file, or every one below a folder. A
    DexGraspBench experiment folder contributes its ``graspdata/`` only (its ``evaluation/``
    and ``succgrasp/`` repeat the same grasps)."""
    src = Path(src)
    if src.is_file():
        return [src]
    if src.is_dir() and (src / "graspdata").is_dir():
        src = src / "graspdata"
    files = sorted(src.rglob("*.npy")) if src.is_dir() else []
    if not files:
        raise FileNotFoundError(f"no Dexonomy / DexGraspBench .npy files at {src}")
    return files


def import_dexonomy(
    src: str | Path,
    out_dir: str | Path | None = None,
    *,
    mesh_root: str | Path | None = None,
    grasp_type: str | None = None,
) -> GraspTable:
    """Every grasp file at ``src`` (see :func:`grasp_files`) → one grasp table (object frame).

    ``out_dir``: where the table will live (object paths are relative to it, merged pieces are
    written below it). ``mesh_root``: the folder relative ``obj_path`` values start from (the
    DexGraspBench repository root); by default every folder above each file is tried.
    ``grasp_type`` names the grasp type of files without a ``grasp_type`` key.
    """
    files = grasp_files(src)
    base = Path(src) if Path(src).is_dir() else None
    if base is not None and (base / "graspdata").is_dir():
        base = base / "graspdata"
    out = Path(out_dir) if out_dir is not None else None
    root = Path(mesh_root) if mesh_root is not None else None
    if root is not None and not root.is_dir():
        raise FileNotFoundError(f"mesh_root: folder not found: {root}")
    objects = _ObjectResolver(out)
    stages: dict[str, list] = {s: [] for s in STAGES}
    ids, paths, scales, poses, gids = [], [], [], [], []
    texts: dict[str, list] = {k: [] for k in ("category", "grasp_type", "instruction")}
    for f in files:
        for j, rec in enumerate(_records(f)):
            if "obj_path" not in rec and "scene_path" in rec:
                raise ValueError(
                    f"{f}: a raw BODex / Dexonomy file (scene_path, no obj_path); convert it "
                    "to DexGraspBench's layout first: in DexGraspBench, python src/main.py "
                    "task=format task.data_name=BODex|Batched task.data_path=<its folder>"
                )
            for key in ("obj_path", "obj_scale", "obj_pose"):
                if key not in rec:
                    raise ValueError(f"{f}: lacks {key!r}")
            if not isinstance(rec["obj_path"], str):
                raise ValueError(f"{f}: obj_path must be a string, got {type(rec['obj_path'])}")
            grasp = _stage(rec, "grasp_qpos", f, None)
            k = len(grasp)
            pose = np.asarray(rec["obj_pose"], dtype=np.float64)
            if pose.size not in (7, 7 * k) or not np.isfinite(pose).all():
                raise ValueError(f"{f}: obj_pose has shape {pose.shape}, expected (7,) or ({k}, 7)")
            pose = np.broadcast_to(pose.reshape(-1, 7), (k, 7))
            oid, mesh_ref = objects(rec["obj_path"], _resolve(rec["obj_path"], f, root))
            for s in STAGES:
                q = grasp if s == "grasp_qpos" else _stage(rec, s, f, k)
                stages[s].append(None if q is None else dexonomy_world_to_object(q, pose))
            rel = f.relative_to(base).with_suffix("") if base is not None else Path(f.stem)
            given_ids = _texts(rec, "grasp_id", k, f)
            given_oid = _texts(rec, "object_id", k, f)
            ids += given_oid if given_oid is not None else [oid] * k
            for given in set(given_oid or []) - {oid}:  # our export's id: its folder's info too
                if oid in objects.info:
                    objects.info.setdefault(given, objects.info[oid])
            gids += given_ids or [f"dexonomy/{rel.as_posix()}/{j}.{i}" for i in range(k)]
            paths += [mesh_ref] * k
            scales.append(_scale(rec, f, k))
            poses.append(pose)
            cats = _texts(rec, "category", k, f)
            texts["category"] += cats or [_category(o) for o in ids[-k:]]
            texts["grasp_type"] += _texts(rec, "grasp_type", k, f) or [grasp_type] * k
            texts["instruction"] += _texts(rec, "instruction", k, f) or [None] * k

    def cat(s: str):
        if any(v is None for v in stages[s]):
            return None  # a stage missing in some file is dropped as a whole
        return from_layout(np.concatenate(stages[s]), "dexonomy29").qpos

    grasps = Grasp(cat("grasp_qpos"), cat("pregrasp_qpos"), cat("squeeze_qpos"))
    objects.write_pending()
    return GraspTable(
        grasps=grasps,
        object_id=ids,
        object_path=paths,
        object_scale=np.concatenate(scales),
        object_pose=np.concatenate(poses),
        grasp_id=gids,
        category=texts["category"],
        grasp_type=texts["grasp_type"],
        instruction=texts["instruction"],
        source="dexonomy",
        extra={"dexonomy_objects": objects.info} if objects.info else {},
    )


# -- writing ----------------------------------------------------------------------------------


def object_to_world(qpos: np.ndarray, obj_pose: np.ndarray) -> np.ndarray:
    """Inverse of :func:`dexter_lm.grasp.layouts.dexonomy_world_to_object`: (N, 29) poses in
    the object frame → the world, the object standing at ``obj_pose`` (N, 7) xyz + wxyz."""
    qpos = np.array(qpos, dtype=np.float64, ndmin=2)
    obj_pose = np.broadcast_to(np.asarray(obj_pose, dtype=np.float64), (len(qpos), 7))
    r_obj = quat_to_matrix(obj_pose[:, 3:])
    out = qpos.copy()
    out[:, :3] = np.einsum("nij,nj->ni", r_obj, qpos[:, :3]) + obj_pose[:, :3]
    out[:, 3:7] = quat_multiply(obj_pose[:, 3:], qpos[:, 3:7])
    return out


def _safe_name(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("._") or "object"


def scale_folder(scale: float, pose_index: int) -> str:
    """DexGraspBench's ``scale006_pose000`` naming (scale × 100); a scale that is not a whole
    number of hundredths keeps its digits (``scale6p15``) so two scales never share a folder."""
    hundredths = scale * 100
    if abs(hundredths - round(hundredths)) < 1e-9:
        tag = f"{round(hundredths):03d}"
    else:
        tag = f"{hundredths:.6g}".replace(".", "p")
    return f"scale{tag}_pose{pose_index:03d}"


def _mjcf(name: str, files: list[str]) -> str:
    assets = "\n".join(f'    <mesh name="{Path(f).stem}" file="meshes/{f}"/>' for f in files)
    geoms = "\n".join(f'      <geom type="mesh" mesh="{Path(f).stem}" condim="4"/>' for f in files)
    return (
        f'<mujoco model="{name}">\n  <compiler meshdir="."/>\n  <asset>\n{assets}\n  </asset>\n'
        f'  <worldbody>\n    <body name="object">\n{geoms}\n    </body>\n  </worldbody>\n'
        "</mujoco>\n"
    )


def _urdf(name: str, files: list[str]) -> str:
    links = []
    for f in files:
        mesh = f'<geometry><mesh filename="meshes/{f}" scale="1.0 1.0 1.0"/></geometry>'
        links.append(
            f'  <link name="link_{f}">\n    <visual>{mesh}</visual>\n'
            f"    <collision>{mesh}</collision>\n  </link>"
        )
    joints = [
        f'  <joint name="joint_{f}" type="fixed"><parent link="link_{files[0]}"/>'
        f'<child link="link_{f}"/></joint>'
        for f in files[1:]
    ]
    return f'<robot name="{name}">\n' + "\n".join(links + joints) + "\n</robot>\n"


def write_object_folder(folder: Path, pieces: list[Piece], visual: trimesh.Trimesh | None) -> None:
    """A MeshProcess-style object folder (unit scale) that DexGraspBench can load.

    ``info/simplified.json`` gets density 1 and mass = the pieces' volume, so DexGraspBench's
    density rule gives the object exactly its ``obj_mass`` (our protocol's 0.1 kg too)."""
    files = [f"convex_piece_{i:03d}.obj" for i in range(len(pieces))]
    for name, piece in zip(files, pieces):
        save_convex_pieces(folder / PIECES_DIR / name, [piece])
    save_convex_pieces(folder / "mesh" / "coacd.obj", pieces)
    if visual is None:
        visual = trimesh.util.concatenate([trimesh.Trimesh(v, f, process=False) for v, f in pieces])
    text = "\n".join(f"v {x:.8g} {y:.8g} {z:.8g}" for x, y, z in visual.vertices)
    text += "\n" + "\n".join(f"f {a + 1} {b + 1} {c + 1}" for a, b, c in visual.faces) + "\n"
    atomic_write_text(folder / "mesh" / "simplified.obj", text)
    volumes = np.array([_hull_volume(v) for v, _ in pieces])
    centres = np.array([v.mean(axis=0) for v, _ in pieces])
    weights = volumes if volumes.sum() > 0 else np.ones(len(pieces))
    allv = np.concatenate([v for v, _ in pieces])
    try:
        obb = trimesh.Trimesh(allv, process=False).bounding_box_oriented.primitive.extents
    except Exception:  # noqa: BLE001 - a degenerate cloud: the axis-aligned box will do
        obb = allv.max(axis=0) - allv.min(axis=0)
    atomic_write_json(
        folder / INFO_FILE,
        {
            "gravity_center": [float(x) for x in np.average(centres, axis=0, weights=weights)],
            "obb": [float(x) for x in obb],
            "scale": 1.0,
            "density": 1.0,
            "mass": float(max(volumes.sum(), 1e-12)),
        },
        indent=1,
    )
    atomic_write_text(folder / "urdf" / "coacd.xml", _mjcf(folder.name, files))
    atomic_write_text(folder / "urdf" / "coacd.urdf", _urdf(folder.name, files))


@dataclass
class ExportReport:
    grasps: int
    files: int
    objects_written: int
    objects_reused: int
    stages_derived: int
    grasp_dir: Path
    object_dir: Path


def _visual_mesh(object_path: Path) -> trimesh.Trimesh | None:
    # our object store keeps the object's own mesh (metres, object frame) beside convex.obj
    mesh = object_path.parent / "mesh.obj"
    if object_path.name != "convex.obj" or not mesh.is_file():
        return None
    try:
        loaded = trimesh.load(mesh, force="mesh", process=False)
    except Exception:  # noqa: BLE001 - unreadable visual mesh: fall back to the pieces
        return None
    return loaded if isinstance(loaded, trimesh.Trimesh) and len(loaded.faces) else None


def _reusable_folder(table: GraspTable, object_id: str) -> Path | None:
    info = table.extra.get("dexonomy_objects", {}).get(object_id) if table.extra else None
    folder = Path(info["folder"]) if info and info.get("folder") else None
    return folder if folder is not None and (folder / PIECES_DIR).is_dir() else None


def export_dexonomy(
    table: GraspTable,
    out_dir: str | Path,
    *,
    relative_to: str | Path | None = None,
    copy_objects: bool = False,
    rule: DeriveRule = DeriveRule(),
) -> ExportReport:
    """Write ``table`` in DexGraspBench's layout: ``out_dir/graspdata/<object>/<scale>_pose<j>/
    <i>.npy`` (one grasp per file, float64) and ``out_dir/objects/<object>/`` object folders.

    Grasps go to the world with the table's ``object_pose``. Grasps without pregrasp/squeeze get
    them from the evaluator's derive rule (``eval.derive``), so DexGraspBench replays the same
    stages our force protocol would. An object imported from a DexGraspBench folder points back
    to that folder unless ``copy_objects``. ``obj_path`` is absolute, or relative to
    ``relative_to`` (DexGraspBench resolves it against its repository root). Everything is
    written to a temporary folder first: ``out_dir`` gets the whole export or nothing.
    """
    out_dir = Path(out_dir)
    grasp_dir, object_dir = out_dir / "graspdata", out_dir / "objects"
    for d in (grasp_dir, object_dir):
        if d.exists() and (not d.is_dir() or any(d.iterdir())):
            raise ValueError(f"--out: {d} already exists; export to a new folder")
    if relative_to is not None and not Path(relative_to).is_dir():
        raise FileNotFoundError(f"relative_to: folder not found: {relative_to}")
    n = len(table)
    g = table.grasps
    pre = None if g.pregrasp_qpos is None else g.pregrasp_qpos.copy()
    sq = None if g.squeeze_qpos is None else g.squeeze_qpos.copy()
    derive = pre is None or sq is None
    out_dir.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".dexter-export-", dir=out_dir))
    try:
        names: dict[tuple[str, str], str] = {}
        used: set[str] = set()
        obj_ref: dict[str, str] = {}
        written = reused = 0
        d_pre, d_sq = np.empty((n, 29)), np.empty((n, 29))
        for (oid, opath, scale), rows in table.groups().items():
            if (oid, opath) not in names:
                name = base = _safe_name(oid)
                k = 1
                while name in used:
                    k += 1
                    name = f"{base}-{k}"
                used.add(name)
                names[(oid, opath)] = name
                reuse = None if copy_objects else _reusable_folder(table, oid)
                if reuse is not None:
                    folder, final = reuse, reuse
                    reused += 1
                else:
                    folder, final = tmp / "objects" / name, object_dir / name
                    write_object_folder(
                        folder, load_convex_pieces(opath), _visual_mesh(Path(opath))
                    )
                    written += 1
                ref = final.resolve()
                obj_ref[name] = str(
                    ref if relative_to is None else os.path.relpath(ref, relative_to)
                )
            if derive:
                prox = HandObjectProximity(load_convex_pieces(opath, scale))
                lower, upper = prox.model.jnt_range[1:, 0], prox.model.jnt_range[1:, 1]
                for i in rows:
                    d_pre[i], d_sq[i] = derive_stages(g.qpos[i], prox, lower, upper, rule)
        if derive:
            pre = d_pre if pre is None else pre
            sq = d_sq if sq is None else sq
        stage_arrays = {
            "pregrasp_qpos": to_layout(Grasp(pre), "dexonomy29"),
            "grasp_qpos": to_layout(Grasp(g.qpos), "dexonomy29"),
            "squeeze_qpos": to_layout(Grasp(sq), "dexonomy29"),
        }
        poses = np.asarray(table.object_pose, dtype=np.float64)
        world = {k: object_to_world(v, poses) for k, v in stage_arrays.items()}
        counters: dict[str, int] = {}
        pose_index: dict[tuple[str, float], list[np.ndarray]] = {}
        for i in range(n):
            name = names[(table.object_id[i], table.object_path[i])]
            scale = float(table.object_scale[i])
            seen = pose_index.setdefault((name, scale), [])
            j = next((m for m, p in enumerate(seen) if np.array_equal(p, poses[i])), None)
            if j is None:
                seen.append(poses[i])
                j = len(seen) - 1
            sub = f"{name}/{scale_folder(scale, j)}"
            idx = counters.get(sub, 0)
            counters[sub] = idx + 1
            rec = {
                "obj_pose": poses[i].copy(),
                "obj_scale": np.float64(scale),
                "obj_path": obj_ref[name],
                **{k: world[k][i].copy() for k in STAGES},
                "grasp_id": str(table.grasp_id[i]),
                "object_id": str(table.object_id[i]),
            }
            for key in ("category", "grasp_type", "instruction"):
                value = getattr(table, key)[i]
                if value is not None:
                    rec[key] = str(value)
            path = tmp / "graspdata" / sub / f"{idx}.npy"
            path.parent.mkdir(parents=True, exist_ok=True)
            np.save(path, rec, allow_pickle=True)
        if (tmp / "objects").is_dir():
            object_dir.mkdir(exist_ok=True)
            for folder in sorted((tmp / "objects").iterdir()):
                os.replace(folder, object_dir / folder.name)
        if grasp_dir.is_dir():
            grasp_dir.rmdir()  # empty (checked above); the rename needs it gone
        os.replace(tmp / "graspdata", grasp_dir)  # last: graspdata exists only when complete
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return ExportReport(
        grasps=n,
        files=n,
        objects_written=written,
        objects_reused=reused,
        stages_derived=n if derive else 0,
        grasp_dir=grasp_dir,
        object_dir=object_dir,
    )
