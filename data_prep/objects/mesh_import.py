"""Import any mesh file or folder (OBJ, STL, GLB/GLTF, PLY) as an :class:`ObjectAsset`.

Rules, in the order they are applied:

1. **Load.** ``trimesh.load(force="mesh")`` flattens a scene (GLB) into one mesh.
2. **Refuse the hopeless** with a ``ValueError`` naming the file: no vertices or faces, any
   non-finite coordinate, fewer than 4 distinct vertices.
3. **Units.** A bounding-box diagonal above ``MM_DIAGONAL`` (3 units) cannot be a hand-held
   object in metres, so the mesh is taken to be in millimetres and scaled by 0.001. Meshes in
   centimetres are not detected (a 30 cm object is 30 units, i.e. 3 cm under this rule): pass
   ``scale`` explicitly for those, and for normalised meshes (DexGraspNet's unit-size meshes
   are metres × their dataset ``scale``).
4. **Centre.** ``center="bbox"`` (default) moves the bounding-box centre to the origin: it is
   defined for any mesh, open or not, and matches the procedural objects. ``"centroid"`` uses
   the area-weighted surface centroid; ``"none"`` keeps the file's origin.
5. **Repair.** Merge duplicate vertices, drop degenerate and duplicate faces and unused
   vertices, fill small holes, make winding consistent and normals point outwards.
6. **Refuse the degenerate and the open.** Zero surface area, or a convex hull of (almost)
   zero volume (``< DEGENERATE_VOLUME × diagonal³``: a flat or line-like mesh). A mesh whose
   fraction of open (boundary) edges after repair exceeds ``MAX_OPEN_EDGE_FRACTION`` (2 %) is
   badly non-watertight: its inside is undefined, so neither contact signs nor convex pieces
   can be trusted. Smaller defects are accepted (CoACD remeshes its input anyway).
"""

from __future__ import annotations

import hashlib
import re
import warnings
from pathlib import Path

import numpy as np
import trimesh

from data_prep.objects.asset import ObjectAsset
from dexter_lm.geometry import units

MESH_SUFFIXES = (".obj", ".stl", ".glb", ".gltf", ".ply")
MM_DIAGONAL = units.MM_DIAGONAL
DEGENERATE_VOLUME = 1e-6
MAX_OPEN_EDGE_FRACTION = 0.02
CENTERS = ("bbox", "centroid", "none")
# DexGraspNet object folders are named <source>-<category>-<id>; drop the source prefix
_SOURCE_PREFIX = re.compile(r"^(core|sem|ddg-gd|ddg-ycb|ddg-kit|ddg|mujoco)[-_]", re.IGNORECASE)


def open_edge_fraction(mesh: trimesh.Trimesh) -> float:
    """Fraction of unique edges used by exactly one face (0 for a watertight mesh)."""
    if len(mesh.faces) == 0:
        return 1.0
    edges = np.sort(mesh.edges, axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return float((counts == 1).sum() / len(counts))


def clean_mesh(mesh: trimesh.Trimesh, name: str) -> trimesh.Trimesh:
    """Check, repair and validate ``mesh`` in place of a file called ``name`` (see module doc)."""
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces)
    if len(v) == 0 or len(f) == 0:
        raise ValueError(f"{name}: empty mesh ({len(v)} vertices, {len(f)} faces)")
    if not np.isfinite(v).all():
        bad = int((~np.isfinite(v)).any(axis=1).sum())
        raise ValueError(f"{name}: {bad} vertices have non-finite (NaN/inf) coordinates")
    if len(np.unique(v, axis=0)) < 4:
        raise ValueError(f"{name}: degenerate mesh, fewer than 4 distinct vertices")
    mesh = trimesh.Trimesh(v, f, process=True)  # merges duplicate vertices
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.update_faces(mesh.unique_faces())
    mesh.remove_unreferenced_vertices()
    diag = float(np.linalg.norm(mesh.extents)) if len(mesh.vertices) else 0.0
    if len(mesh.faces) == 0 or mesh.area <= 1e-12 * max(diag, 1e-9) ** 2:
        raise ValueError(f"{name}: degenerate mesh, zero surface area")
    try:
        with warnings.catch_warnings():  # a flat hull warns while computing its centre of mass
            warnings.simplefilter("ignore", RuntimeWarning)
            hull_volume = float(mesh.convex_hull.volume)
    except Exception:  # qhull refuses flat input outright
        hull_volume = 0.0
    if hull_volume < DEGENERATE_VOLUME * diag**3:
        raise ValueError(f"{name}: degenerate mesh, zero volume (flat or line-like)")
    trimesh.repair.fill_holes(mesh)
    trimesh.repair.fix_normals(mesh)
    open_frac = open_edge_fraction(mesh)
    if open_frac > MAX_OPEN_EDGE_FRACTION:
        raise ValueError(
            f"{name}: badly non-watertight mesh, {100 * open_frac:.1f} % of edges are open "
            f"after repair (limit {100 * MAX_OPEN_EDGE_FRACTION:.0f} %)"
        )
    return mesh


def detect_scale(mesh: trimesh.Trimesh) -> float:
    """1.0 for metres, 0.001 for millimetres (bounding-box diagonal > ``MM_DIAGONAL``; the
    rule of :mod:`dexter_lm.geometry.units`, which ``dexter generate`` applies too)."""
    return units.detect_scale(float(np.linalg.norm(mesh.extents)))


def category_from_path(path: Path, root: Path | None = None) -> str:
    """Category guess: the first folder below ``root`` if nested, else the file stem.

    DexGraspNet names (``core-mug-8570…``, ``sem-Bottle-4376…``, ``ddg-gd_banana_poisson_002``)
    give their category (mug, bottle, banana).
    """
    name = path.stem
    if root is not None:
        rel = path.relative_to(root)
        if len(rel.parts) > 1:
            name = rel.parts[0]
    name = _SOURCE_PREFIX.sub("", name)
    words = [w for w in re.split(r"[-_ .]+", name) if w.isalpha()]
    return words[0].lower() if words else "object"


def mesh_object_id(
    path: str | Path, root: str | Path | None = None, data: bytes | None = None
) -> str:
    """``mesh-<name>-<sha256[:10] of the file>``; name = first folder below ``root`` or stem."""
    path = Path(path)
    data = path.read_bytes() if data is None else data
    name = path.stem
    if root is not None and len(path.relative_to(root).parts) > 1:
        name = path.relative_to(root).parts[0]
    name = re.sub(r"[^A-Za-z0-9]+", "_", name).strip("_")[:40] or "mesh"
    return f"mesh-{name}-{hashlib.sha256(data).hexdigest()[:10]}"


def import_mesh(
    path: str | Path,
    *,
    scale: float | None = None,
    center: str = "bbox",
    category: str | None = None,
    root: str | Path | None = None,
) -> ObjectAsset:
    """Load, normalise and validate one mesh file; ``scale=None`` detects mm vs m."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"mesh file not found: {path}")
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise ValueError(f"{path}: unsupported mesh format {path.suffix!r}; use {MESH_SUFFIXES}")
    if center not in CENTERS:
        raise ValueError(f"center: must be one of {CENTERS}, got {center!r}")
    if scale is not None and (not np.isfinite(scale) or scale <= 0):
        raise ValueError(f"scale: must be a positive finite number, got {scale!r}")
    data = path.read_bytes()
    try:
        with warnings.catch_warnings():  # trimesh warns (NaN mass) on the files refused below
            warnings.simplefilter("ignore", RuntimeWarning)
            loaded = trimesh.load(path, force="mesh", process=False)
    except Exception as err:  # trimesh raises many types for unreadable files
        raise ValueError(f"{path}: cannot read mesh ({err})") from err
    if not isinstance(loaded, trimesh.Trimesh):
        raise ValueError(f"{path}: empty mesh (no triangles)")
    mesh = clean_mesh(loaded, str(path))
    applied = detect_scale(mesh) if scale is None else float(scale)
    if applied != 1.0:
        mesh.apply_scale(applied)
    if center == "bbox":
        mesh.apply_translation(-(mesh.bounds[0] + mesh.bounds[1]) / 2)
    elif center == "centroid":
        mesh.apply_translation(-mesh.centroid)
    cat = category or category_from_path(path, Path(root) if root is not None else None)
    return ObjectAsset(
        mesh=mesh,
        category=cat,
        object_id=mesh_object_id(path, root, data),
        params={"file": path.name, "center": center, "sha256": hashlib.sha256(data).hexdigest()},
        source=str(path),
        scale=applied,
    )


def find_meshes(folder: str | Path) -> list[Path]:
    """Mesh files below ``folder`` (recursive, sorted)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"mesh folder not found: {folder}")
    return sorted(p for p in folder.rglob("*") if p.is_file() and p.suffix.lower() in MESH_SUFFIXES)


def import_folder(folder: str | Path, **kwargs) -> tuple[list[ObjectAsset], list[str]]:
    """Import every mesh below ``folder``; returns (objects, refusal messages)."""
    objects, refused = [], []
    for path in find_meshes(folder):
        try:
            objects.append(import_mesh(path, root=folder, **kwargs))
        except ValueError as err:
            refused.append(str(err))
    return objects, refused
