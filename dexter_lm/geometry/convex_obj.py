"""Objects as convex pieces, the form MuJoCo collides (it takes a mesh geom's convex hull).

The on-disk format is DexGraspNet's ``coacd/decomposed.obj``: one OBJ whose convex pieces are
``o convex_i`` groups sharing one vertex list. An OBJ without groups is one piece.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dexter_lm.io.atomic import atomic_write_text


def load_convex_pieces(path: str | Path, scale: float = 1.0) -> list[tuple[np.ndarray, np.ndarray]]:
    """Read ``path`` into ``[(vertices (V, 3), faces (F, 3)), …]``, one entry per group.

    Vertices are multiplied by ``scale``; faces index each piece's own vertices.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"object mesh not found: {path}")
    if not np.isfinite(scale) or scale <= 0:
        raise ValueError(f"scale: must be a positive finite number, got {scale}")
    vertices: list[list[float]] = []
    groups: list[list[list[int]]] = [[]]
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as err:
        raise ValueError(
            f"{path}: not a text OBJ file ({err.reason} at byte {err.start})"
        ) from None
    for line_no, line in enumerate(text.splitlines(), 1):
        if line.startswith("v "):
            coords = line.split()[1:4]
            try:
                vertices.append([float(x) for x in coords])
            except ValueError as err:
                raise ValueError(f"{path}:{line_no}: bad vertex line {line!r}") from err
            if len(coords) != 3:
                raise ValueError(f"{path}:{line_no}: a vertex needs 3 coordinates: {line!r}")
        elif line.startswith("o ") or line.startswith("g "):
            if groups[-1]:
                groups.append([])
        elif line.startswith("f "):
            try:
                idx = [int(tok.split("/")[0]) for tok in line.split()[1:]]
            except ValueError:
                raise ValueError(f"{path}:{line_no}: bad face line {line!r}") from None
            idx = [i - 1 if i > 0 else len(vertices) + i for i in idx]
            if len(idx) < 3 or min(idx) < 0:
                raise ValueError(f"{path}:{line_no}: bad face line {line!r} (3 or more vertices)")
            for k in range(1, len(idx) - 1):  # fan-triangulate polygons
                groups[-1].append([idx[0], idx[k], idx[k + 1]])
    verts = np.asarray(vertices, dtype=np.float64) * scale
    if len(verts) == 0 or not any(groups):
        raise ValueError(f"{path}: no vertices or faces")
    top = max(max(max(f) for f in g) for g in groups if g)
    if top >= len(verts):
        raise ValueError(f"{path}: a face refers to vertex {top + 1}; the file has {len(verts)}")
    if not np.isfinite(verts).all():
        raise ValueError(f"{path}: non-finite vertex coordinates")
    pieces = []
    for faces in groups:
        if not faces:
            continue
        f = np.asarray(faces, dtype=np.int64)
        used, inverse = np.unique(f, return_inverse=True)
        if len(used) < 4:
            continue  # a flat scrap cannot form a hull
        pieces.append((verts[used], inverse.reshape(-1, 3)))
    if not pieces:
        raise ValueError(f"{path}: no piece with at least 4 vertices")
    return pieces


def save_convex_pieces(path: str | Path, pieces: list[tuple[np.ndarray, np.ndarray]]) -> None:
    """Write pieces as ``o convex_i`` groups (atomically)."""
    path = Path(path)
    lines, offset = [], 1
    for i, (v, f) in enumerate(pieces):
        lines.append(f"o convex_{i}")
        lines.extend(f"v {x:.8g} {y:.8g} {z:.8g}" for x, y, z in v)
        lines.extend(f"f {a + offset} {b + offset} {c + offset}" for a, b, c in f)
        offset += len(v)
    atomic_write_text(path, "\n".join(lines) + "\n")
