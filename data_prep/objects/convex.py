"""Convex pieces of an object for MuJoCo (which collides every mesh geom as its convex hull).

``convex_pieces`` splits the mesh into connected components (the procedural parts) and gives
each one either its convex hull or a CoACD decomposition:

- a component that is watertight with ``volume >= (1 - convex_tolerance) × hull volume`` is
  convex already (boxes, balls, cylinders, a bottle's neck and cap, a knife blade): its hull is
  exact and costs milliseconds, whereas CoACD would spend seconds to return the same shape;
- everything else (mug body, handle, torus, an open imported mesh) goes to CoACD.

``convex=True`` forces one hull for the whole mesh, ``convex=False`` forces CoACD.

Results are cached on disk as DexGraspNet's ``decomposed.obj`` format (``o convex_i`` groups),
keyed by a SHA-256 of the mesh's vertex and face bytes, the parameters and the mode, so the
same object is decomposed once per machine. Both a miss and a hit return what the cache file
holds, so the two are identical.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import trimesh

from dexter_lm.geometry.convex_obj import load_convex_pieces as _load_piece_arrays
from dexter_lm.geometry.convex_obj import save_convex_pieces
from dexter_lm.hand.mjcf import cache_dir as dexter_cache_dir
from dexter_lm.io.atomic import atomic_path

_CACHE_FORMAT = 1
Piece = tuple[np.ndarray, np.ndarray]  # vertices (V, 3) float64, faces (F, 3) int64


@dataclass(frozen=True)
class CoacdParams:
    """CoACD settings (its own defaults, threshold 0.05) plus the convexity test's tolerance."""

    threshold: float = 0.05
    max_convex_hull: int = -1
    preprocess_mode: str = "auto"
    preprocess_resolution: int = 50
    resolution: int = 2000
    mcts_nodes: int = 20
    mcts_iterations: int = 150
    mcts_max_depth: int = 3
    seed: int = 0
    convex_tolerance: float = 0.02

    def __post_init__(self) -> None:
        if not 0 < self.threshold <= 1:
            raise ValueError(f"threshold: must lie in (0, 1], got {self.threshold}")
        if self.max_convex_hull == 0 or self.max_convex_hull < -1:
            raise ValueError(f"max_convex_hull: -1 (no limit) or >= 1, got {self.max_convex_hull}")
        if self.preprocess_mode not in ("auto", "on", "off"):
            raise ValueError(f"preprocess_mode: auto, on or off, got {self.preprocess_mode!r}")
        if not 0 <= self.convex_tolerance < 1:
            raise ValueError(f"convex_tolerance: must lie in [0, 1), got {self.convex_tolerance}")

    def coacd_kwargs(self) -> dict:
        kw = asdict(self)
        kw.pop("convex_tolerance")
        return kw


# Cheap settings for tests and the tiny recipe: coarser pieces in about a second per part.
FAST_COACD = CoacdParams(
    max_convex_hull=8,
    preprocess_resolution=20,
    resolution=500,
    mcts_nodes=10,
    mcts_iterations=30,
    mcts_max_depth=2,
)


def default_cache_dir() -> Path:
    return dexter_cache_dir() / "coacd"


def cache_key(mesh: trimesh.Trimesh, params: CoacdParams, convex: bool | None = None) -> str:
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(mesh.vertices, dtype="<f8").tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype="<i8").tobytes())
    h.update(json.dumps([_CACHE_FORMAT, asdict(params), convex], sort_keys=True).encode())
    return h.hexdigest()


def cache_path(
    mesh: trimesh.Trimesh,
    params: CoacdParams = CoacdParams(),
    cache_dir: str | Path | None = None,
    convex: bool | None = None,
) -> Path:
    root = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    return root / f"{cache_key(mesh, params, convex)}.obj"


def is_convex(mesh: trimesh.Trimesh, tolerance: float = 0.02) -> bool:
    """Watertight and filling its convex hull up to ``tolerance`` (relative volume)."""
    if not mesh.is_watertight or len(mesh.vertices) < 4:
        return False
    try:
        hull = mesh.convex_hull.volume
    except Exception:  # qhull: flat component
        return False
    return hull > 0 and abs(mesh.volume) >= (1 - tolerance) * hull


# faces x hull facets the exact test of :func:`faces_on_hull` may compute: it is a dense
# product, so a scanned mesh of hundreds of thousands of faces would need hours and, unblocked,
# hundreds of GiB; such a piece is taken as not convex (decomposing it is always correct)
FACES_ON_HULL_BUDGET = 400_000_000
_BLOCK = 4_000_000  # entries per block of the product (32 MB of float64)


def faces_on_hull(vertices: np.ndarray, faces: np.ndarray, tolerance: float = 1e-3) -> bool:
    """Every face lies on the piece's convex hull (its centroid within ``tolerance`` of the
    hull's surface): true of a hull, false of a cup's inside or an L's inner corner. Unlike
    :func:`is_convex` it needs no watertight mesh, so it judges pieces read back from an OBJ.

    Memory stays bounded (the test runs in blocks and stops at the first face off the hull),
    and a piece too large to test within :data:`FACES_ON_HULL_BUDGET` is reported as not on
    its hull, which sends it to the decomposition: slower, never wrong."""
    from scipy.spatial import ConvexHull, QhullError

    if len(vertices) < 4 or len(faces) == 0:
        return False
    try:
        hull = ConvexHull(vertices)
    except QhullError:  # flat or degenerate
        return False
    normals, offsets = hull.equations[:, :3], hull.equations[:, 3]
    if len(faces) * len(offsets) > FACES_ON_HULL_BUDGET:
        return False
    rows = max(1, _BLOCK // len(offsets))
    for start in range(0, len(faces), rows):
        centroids = vertices[faces[start : start + rows]].mean(1)
        # facet planes: normal · x + offset <= 0 inside; the max is minus the depth below them
        depth = (centroids @ normals.T + offsets).max(1)
        if not (depth > -tolerance).all():
            return False
    return True


def _hull_piece(mesh: trimesh.Trimesh) -> Piece:
    hull = mesh.convex_hull
    return np.asarray(hull.vertices, dtype=np.float64), np.asarray(hull.faces, dtype=np.int64)


def _coacd(mesh: trimesh.Trimesh, params: CoacdParams) -> list[Piece]:
    import coacd

    coacd.set_log_level("error")
    parts = coacd.run_coacd(coacd.Mesh(mesh.vertices, mesh.faces), **params.coacd_kwargs())
    return [(np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int64)) for v, f in parts]


def decompose(
    mesh: trimesh.Trimesh, params: CoacdParams = CoacdParams(), convex: bool | None = None
) -> list[Piece]:
    """Convex pieces without the cache (see the module docstring for the rule)."""
    if len(mesh.faces) == 0:
        raise ValueError("mesh: no faces to decompose")
    if convex is True:
        return [_hull_piece(mesh)]
    components = mesh.split(only_watertight=False) if mesh.body_count > 1 else [mesh]
    pieces: list[Piece] = []
    for comp in components:
        if len(comp.vertices) < 4:
            continue
        if convex is None and is_convex(comp, params.convex_tolerance):
            pieces.append(_hull_piece(comp))
        else:
            pieces.extend(_coacd(comp, params))
    if not pieces:
        raise ValueError("mesh: no component with at least 4 vertices")
    return pieces


def convex_pieces(
    mesh: trimesh.Trimesh,
    params: CoacdParams = CoacdParams(),
    cache_dir: str | Path | None = None,
    convex: bool | None = None,
) -> list[Piece]:
    """Convex pieces ``[(vertices, faces), …]`` of ``mesh``, from the on-disk cache if present."""
    path = cache_path(mesh, params, cache_dir, convex)
    if path.is_file():
        try:
            return _load_piece_arrays(path)
        except ValueError:
            pass  # a corrupt cache entry is recomputed and replaced
    pieces = decompose(mesh, params, convex)
    # a unique temporary name: two workers may decompose the same mesh at once
    with atomic_path(path, suffix=".part.obj") as tmp:
        save_convex_pieces(tmp, pieces)
    return _load_piece_arrays(path)


def write_convex_obj(path: str | Path, pieces: list[Piece]) -> None:
    """Write pieces as one OBJ of ``o convex_i`` groups (atomically)."""
    save_convex_pieces(path, pieces)


def load_convex_pieces(path: str | Path, scale: float = 1.0) -> list[trimesh.Trimesh]:
    """Read a ``decomposed.obj`` (``o convex_N`` groups) as one Trimesh per piece."""
    return [
        trimesh.Trimesh(v, f, process=False, validate=False)
        for v, f in _load_piece_arrays(path, scale=scale)
    ]
