"""On-disk object store: one folder per object plus an index.

Layout::

    STORE/
      objects.jsonl            one meta.json per line, sorted by object id (rebuilt atomically)
      objects/<object_id>/
        mesh.obj               the mesh in metres; its parts as ``o <part name>`` groups
        convex.obj             convex pieces as ``o convex_i`` groups (DexGraspNet format)
        points.npz             points (N, 3) float32, normals (N, 3) float32, parts (N,) int16
        meta.json              id, category, part names, params, scale, source, counts

Every file is written to a temporary name and moved into place, and ``meta.json`` is written
last: an object folder is complete exactly when its ``meta.json`` exists, so a killed run
leaves no half object that a restarted one would trust.
"""

from __future__ import annotations

import io
import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from data_prep.objects.convex import load_convex_pieces, write_convex_obj
from dexter_lm.io.atomic import atomic_write_bytes

FORMAT_VERSION = 1
INDEX_NAME = "objects.jsonl"


@dataclass
class ObjectRecord:
    """Everything stored for one object (mesh in metres, in the object frame)."""

    object_id: str
    category: str
    mesh: trimesh.Trimesh
    convex: list[trimesh.Trimesh]
    points: np.ndarray  # (N, 3) float32
    normals: np.ndarray  # (N, 3) float32, unit
    parts: np.ndarray  # (N,) int16, index into part_names or -1
    part_names: list[str] = field(default_factory=list)
    face_parts: np.ndarray | None = None  # (F,) part id per face, sorted; None if unknown
    params: dict[str, Any] = field(default_factory=dict)
    scale: float = 1.0
    source: str = "procedural"

    def meta(self) -> dict[str, Any]:
        return {
            "format_version": FORMAT_VERSION,
            "object_id": self.object_id,
            "category": self.category,
            "part_names": list(self.part_names),
            "params": self.params,
            "scale": self.scale,
            "source": self.source,
            "num_vertices": int(len(self.mesh.vertices)),
            "num_faces": int(len(self.mesh.faces)),
            "num_convex_pieces": len(self.convex),
            "num_points": int(len(self.points)),
            "extents": [round(float(x), 6) for x in self.mesh.extents],
        }


def _mesh_obj_text(mesh: trimesh.Trimesh, face_parts: np.ndarray | None, names: list[str]) -> str:
    lines = [f"v {x:.10g} {y:.10g} {z:.10g}" for x, y, z in mesh.vertices]
    faces = np.asarray(mesh.faces) + 1
    if face_parts is None:
        groups = [("body", np.arange(len(faces)))]
    else:
        groups = [(names[i], np.flatnonzero(face_parts == i)) for i in range(len(names))]
    for name, idx in groups:
        lines.append(f"o {name}")
        lines.extend(f"f {a} {b} {c}" for a, b, c in faces[idx])
    return "\n".join(lines) + "\n"


def _read_mesh_obj(path: Path) -> tuple[trimesh.Trimesh, list[str], np.ndarray]:
    verts, faces, labels, names = [], [], [], []
    for line in path.read_text().splitlines():
        if line.startswith("v "):
            verts.append([float(t) for t in line.split()[1:4]])
        elif line.startswith("o "):
            names.append(line[2:].strip())
        elif line.startswith("f "):
            faces.append([int(t.split("/")[0]) - 1 for t in line.split()[1:4]])
            labels.append(len(names) - 1)
    if not verts or not faces:
        raise ValueError(f"{path}: no vertices or faces")
    mesh = trimesh.Trimesh(np.array(verts), np.array(faces), process=False, validate=False)
    return mesh, names, np.array(labels, dtype=np.int64)


def write_object(obj_dir: str | Path, record: ObjectRecord) -> Path:
    """Write ``record`` into ``obj_dir`` (meta.json last); returns the folder."""
    obj_dir = Path(obj_dir)
    obj_dir.mkdir(parents=True, exist_ok=True)
    text = _mesh_obj_text(record.mesh, record.face_parts, record.part_names)
    atomic_write_bytes(obj_dir / "mesh.obj", text.encode())
    pieces = [(np.asarray(m.vertices), np.asarray(m.faces)) for m in record.convex]
    write_convex_obj(obj_dir / "convex.obj", pieces)
    buf = io.BytesIO()
    np.savez_compressed(
        buf,
        points=np.asarray(record.points, dtype=np.float32),
        normals=np.asarray(record.normals, dtype=np.float32),
        parts=np.asarray(record.parts, dtype=np.int16),
    )
    atomic_write_bytes(obj_dir / "points.npz", buf.getvalue())
    meta = json.dumps(record.meta(), indent=2, sort_keys=True) + "\n"
    atomic_write_bytes(obj_dir / "meta.json", meta.encode())
    return obj_dir


def read_meta(obj_dir: str | Path) -> dict[str, Any]:
    path = Path(obj_dir) / "meta.json"
    if not path.is_file():
        raise FileNotFoundError(f"object not complete or missing: no {path}")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: invalid JSON ({err})") from err


def read_object(obj_dir: str | Path) -> ObjectRecord:
    """Load an object folder written by :func:`write_object`."""
    obj_dir = Path(obj_dir)
    meta = read_meta(obj_dir)
    mesh, names, labels = _read_mesh_obj(obj_dir / "mesh.obj")
    known = bool(meta["part_names"])
    if known and names != meta["part_names"]:
        raise ValueError(
            f"{obj_dir}: mesh.obj groups {names} differ from meta {meta['part_names']}"
        )
    with np.load(obj_dir / "points.npz") as data:
        points, normals, parts = data["points"], data["normals"], data["parts"]
    return ObjectRecord(
        object_id=meta["object_id"],
        category=meta["category"],
        mesh=mesh,
        convex=load_convex_pieces(obj_dir / "convex.obj"),
        points=points,
        normals=normals,
        parts=parts,
        part_names=list(meta["part_names"]),
        face_parts=labels if known else None,
        params=meta["params"],
        scale=float(meta["scale"]),
        source=meta["source"],
    )


class ObjectStore:
    """A folder of objects (``objects/<id>/``) with an ``objects.jsonl`` index."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)

    def path(self, object_id: str) -> Path:
        if not object_id or "/" in object_id or object_id.startswith("."):
            raise ValueError(f"object_id: not a valid folder name: {object_id!r}")
        return self.root / "objects" / object_id

    def is_complete(self, object_id: str) -> bool:
        try:
            return read_meta(self.path(object_id)).get("object_id") == object_id
        except (FileNotFoundError, ValueError):
            return False

    def write(self, record: ObjectRecord) -> Path:
        return write_object(self.path(record.object_id), record)

    def read(self, object_id: str) -> ObjectRecord:
        return read_object(self.path(object_id))

    def ids(self) -> list[str]:
        """Ids of the complete objects, sorted."""
        folder = self.root / "objects"
        if not folder.is_dir():
            return []
        return sorted(p.name for p in folder.iterdir() if self.is_complete(p.name))

    def metas(self) -> Iterator[dict[str, Any]]:
        for object_id in self.ids():
            yield read_meta(self.path(object_id))

    def write_index(self) -> Path:
        """Rebuild ``objects.jsonl`` from the complete objects' meta.json (atomically)."""
        lines = [
            json.dumps({**m, "path": f"objects/{m['object_id']}"}, sort_keys=True)
            for m in self.metas()
        ]
        path = self.root / INDEX_NAME
        atomic_write_bytes(path, ("\n".join(lines) + "\n" if lines else "").encode())
        return path

    def index(self) -> list[dict[str, Any]]:
        path = self.root / INDEX_NAME
        if not path.is_file():
            return []
        return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
