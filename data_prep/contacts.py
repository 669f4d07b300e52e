"""Contact annotation: which hand links touch the object, and where (DextER's MuJoCo extraction).

For each grasp the hand and the object's convex pieces sit in one compiled MuJoCo scene (the
object at the origin, so the grasp's object frame is the scene's world frame). ``mj_kinematics``
+ ``mj_collision`` with a margin of ``threshold`` on the object geoms return every pair of a
hand collision geom and an object piece whose **signed distance is at most the threshold**
(negative = penetration). That distance is the one the simulator itself sees.

Per contacting link we keep:

- ``points[link]``: every such pair's witness point on the object surface (object frame),
  closest first — the supplement's Figure 5 format ``{link: [[x, y, z], …]}``. A link with one
  collision geom near ``k`` pieces yields ``k`` points, so curved or decomposed surfaces give
  several points per link;
- ``contacts``: one representative point per link for tokenization, the closest one, in
  :data:`~dexter_lm.hand.names.CONTACT_LINKS` order (the tokenizer's link order).

``DEFAULT_THRESHOLD`` is the project's contact threshold
(:data:`~dexter_lm.grasp.constants.CONTACT_THRESHOLD`, 5 mm): the contact criterion of
DexGraspNet-style checks, within which every validated DexGraspNet grasp has at least two links.

Scenes are compiled once per (object mesh, scale); tables are annotated scene by scene, in
worker processes with ``workers > 1``.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np
from tqdm import tqdm

from dexter_lm.geometry.convex_obj import load_convex_pieces
from dexter_lm.grasp.constants import CONTACT_THRESHOLD
from dexter_lm.grasp.grasp import POSE_DIM, Grasp, check_array
from dexter_lm.grasp.table import GraspTable, read_grasp_table
from dexter_lm.hand.contact import HandObjectProximity
from dexter_lm.hand.names import CONTACT_LINKS
from dexter_lm.parallel import raise_lost, run_tasks

DEFAULT_THRESHOLD = CONTACT_THRESHOLD  # m, signed distance link geom ↔ object convex piece
CHUNK = 2048  # grasps per worker task: large enough to amortise a scene compile

Pieces = list[tuple[np.ndarray, np.ndarray]]


@dataclass
class GraspContacts:
    """Contacts of one grasp, object frame.

    ``contacts``: ``[(link, point (3,))]``, one per contacting link (closest point), in
    ``CONTACT_LINKS`` order; ``points``: ``{link: (K, 3)}`` all witness points within the
    threshold, closest first; ``distance``: ``{link: signed distance of the closest}``.
    """

    contacts: list[tuple[str, np.ndarray]]
    points: dict[str, np.ndarray] = field(default_factory=dict)
    distance: dict[str, float] = field(default_factory=dict)

    @property
    def links(self) -> list[str]:
        return [link for link, _ in self.contacts]

    def to_figure5(self) -> dict[str, list[list[float]]]:
        """``{link: [[x, y, z], …]}`` (the DextER supplement's Figure 5 format)."""
        return {link: self.points[link].tolist() for link in self.links}


def _check_threshold(threshold: float) -> float:
    threshold = float(threshold)
    if not np.isfinite(threshold) or threshold <= 0 or threshold > 0.05:
        raise ValueError(f"threshold: must be a distance in (0, 0.05] m, got {threshold}")
    return threshold


class ContactAnnotator:
    """One compiled hand + object scene; :meth:`annotate` labels a batch of grasps on it."""

    def __init__(self, pieces: Pieces, threshold: float = DEFAULT_THRESHOLD) -> None:
        self.threshold = _check_threshold(threshold)
        # A margin slightly above the threshold so a pair exactly at it is still generated.
        self._proximity = HandObjectProximity(pieces, margin=self.threshold * 1.01)
        m = self._proximity.model
        self.model, self.data = m, self._proximity.data
        object_geoms = set(self._proximity.object_geom_names)
        link_index = {link: i for i, link in enumerate(CONTACT_LINKS)}
        # geom id → contact-link index, -2 for object pieces, -1 for anything else
        role = np.full(m.ngeom, -1, dtype=np.int64)
        for g in range(m.ngeom):
            if m.geom(g).name in object_geoms:
                role[g] = -2
            else:
                body = m.body(m.geom_bodyid[g]).name
                if body in link_index and (m.geom_contype[g] or m.geom_conaffinity[g]):
                    role[g] = link_index[body]
        self._role = role

    def annotate(self, qpos: np.ndarray) -> list[GraspContacts]:
        """Contacts of each grasp in ``qpos`` (N, 29) (dexter29, object frame)."""
        qpos = check_array("qpos", np.atleast_2d(qpos), (None, POSE_DIM))
        m, d, role, thr = self.model, self.data, self._role, self.threshold
        out = []
        for q in qpos:
            d.qpos[:] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_collision(m, d)
            out.append(self._read_contacts(d, role, thr))
        return out

    @staticmethod
    def _read_contacts(d: mujoco.MjData, role: np.ndarray, thr: float) -> GraspContacts:
        n = d.ncon
        if n == 0:
            return GraspContacts([])
        con = d.contact
        geom = np.asarray(con.geom[:n])  # (n, 2)
        dist = np.asarray(con.dist[:n])
        r1, r2 = role[geom[:, 0]], role[geom[:, 1]]
        obj_first = (r1 == -2) & (r2 >= 0)
        hand_first = (r2 == -2) & (r1 >= 0)
        keep = (obj_first | hand_first) & (dist <= thr)
        if not keep.any():
            return GraspContacts([])
        link = np.where(obj_first, r2, r1)[keep]
        dist = dist[keep]
        # frame[:3] points geom1 → geom2; flip it to point from the hand to the object
        sign = np.where(obj_first, -1.0, 1.0)[keep]
        normal = np.asarray(con.frame[:n, :3])[keep] * sign[:, None]
        # pos is the midpoint of the two witness points; the object's lies dist/2 along normal
        point = np.asarray(con.pos[:n])[keep] + normal * (dist / 2.0)[:, None]
        order = np.lexsort((dist, link))  # by link, then closest first
        link, dist, point = link[order], dist[order], point[order]
        starts = np.flatnonzero(np.r_[True, link[1:] != link[:-1]])
        ends = np.r_[starts[1:], len(link)]
        contacts, points, distance = [], {}, {}
        for s, e in zip(starts, ends):
            name = CONTACT_LINKS[link[s]]
            contacts.append((name, point[s].copy()))
            points[name] = point[s:e].copy()
            distance[name] = float(dist[s])
        return GraspContacts(contacts, points, distance)


def annotate_grasps(
    grasps: Grasp | np.ndarray, pieces: Pieces, threshold: float = DEFAULT_THRESHOLD
) -> list[GraspContacts]:
    """Contacts of grasps on one object given as convex pieces (object frame, scaled)."""
    qpos = grasps.qpos if isinstance(grasps, Grasp) else grasps
    return ContactAnnotator(pieces, threshold).annotate(qpos)


# -- tables: scene by scene, optionally in worker processes ----------------------------------

_SCENE_CACHE: dict[tuple[str, float, float], ContactAnnotator] = {}
_PIECE_CACHE: dict[str, Pieces] = {}


def _scene(path: str, scale: float, threshold: float) -> ContactAnnotator:
    key = (path, scale, threshold)
    if key not in _SCENE_CACHE:
        _SCENE_CACHE.clear()  # tasks arrive grouped by scene: keep only the current one
        if path not in _PIECE_CACHE:
            # one object comes at several scales in a row: parse its OBJ once
            _PIECE_CACHE.clear()
            _PIECE_CACHE[path] = load_convex_pieces(path)
        pieces = [(v * scale, f) for v, f in _PIECE_CACHE[path]]
        _SCENE_CACHE[key] = ContactAnnotator(pieces, threshold)
    return _SCENE_CACHE[key]


def _task(args: tuple[str, float, float, np.ndarray, np.ndarray]):
    path, scale, threshold, rows, qpos = args
    return rows, _scene(path, scale, threshold).annotate(qpos)


def _tasks(table: GraspTable, threshold: float, chunk: int) -> Iterator[tuple]:
    for (_, path, scale), rows in table.groups().items():
        for s in range(0, len(rows), chunk):
            r = rows[s : s + chunk]
            yield path, scale, threshold, r, table.grasps.qpos[r]


def _context() -> mp.context.BaseContext:
    # fork shares the already-imported MuJoCo and hand model; spawn elsewhere
    if sys.platform.startswith("linux"):
        return mp.get_context("fork")
    return mp.get_context("spawn")


def annotate_table(
    table: GraspTable,
    threshold: float = DEFAULT_THRESHOLD,
    workers: int = 1,
    progress: bool = False,
    chunk: int | None = None,
) -> tuple[GraspTable, list[GraspContacts]]:
    """A copy of ``table`` with ``contacts`` filled (closest point per link), and per row the
    full :class:`GraspContacts`. ``object_path`` must be a convex-pieces OBJ (× ``object_scale``).
    """
    threshold = _check_threshold(threshold)
    if workers < 1:
        raise ValueError(f"workers: must be >= 1, got {workers}")
    missing = sorted({p for p in table.object_path if not Path(p).is_file()})
    if missing:
        raise FileNotFoundError(f"object_path: mesh not found: {missing[0]}")
    n = len(table)
    if chunk is None:
        # with several workers, split big scenes so each worker gets a share of them
        chunk = CHUNK if workers == 1 else max(256, min(CHUNK, -(-n // (2 * workers))))
    tasks = list(_tasks(table, threshold, chunk))
    results: list[GraspContacts | None] = [None] * n
    bar = _progress(n, progress)
    if workers == 1 or len(tasks) == 1:
        done = map(_task, tasks)
    else:
        # a worker that dies has its chunk run again; twice is an error naming the chunk
        done = (
            raise_lost(r, f"contacts of {len(tasks[i][3])} grasps of {tasks[i][0]}")
            for i, r in run_tasks(_task, tasks, workers=min(workers, len(tasks)),
                                  start_method=_context().get_start_method())
        )  # fmt: skip
    try:
        for rows, res in done:
            for r, c in zip(rows, res):
                results[r] = c
            if bar is not None:
                bar.update(len(rows))
    finally:
        if hasattr(done, "close"):
            done.close()  # ends the workers when the loop stops early
        if bar is not None:
            bar.close()
    out = table.select(slice(None))
    out.extra = dict(table.extra)
    out.contacts = [c.contacts for c in results]
    return out, results


def _progress(total: int, enabled: bool):
    if not enabled:
        return None
    return tqdm(total=total, unit="grasp", desc="contacts")


def annotate_contacts(
    table_or_grasps: GraspTable | Grasp | np.ndarray,
    pieces: Pieces | None = None,
    threshold: float = DEFAULT_THRESHOLD,
    workers: int = 1,
) -> list[GraspContacts]:
    """Contacts of a grasp table (objects from its ``object_path``) or of grasps on ``pieces``."""
    if isinstance(table_or_grasps, GraspTable):
        if pieces is not None:
            raise ValueError("pieces: not used with a grasp table (objects come from the table)")
        return annotate_table(table_or_grasps, threshold, workers)[1]
    if pieces is None:
        raise ValueError("pieces: required when annotating grasps without a table")
    return annotate_grasps(table_or_grasps, pieces, threshold)


def contact_stats(results: Sequence[GraspContacts]) -> dict[str, float]:
    """Summary: fraction of grasps with ≥ 2 links in contact, mean links and points per grasp."""
    links = np.array([len(r.contacts) for r in results])
    pts = np.array([sum(len(p) for p in r.points.values()) for r in results])
    return {
        "grasps": len(results),
        "frac_ge2_links": float(np.mean(links >= 2)) if len(links) else 0.0,
        "mean_links": float(links.mean()) if len(links) else 0.0,
        "mean_points": float(pts.mean()) if len(pts) else 0.0,
    }


def benchmark(
    table_path: str | Path,
    workers: int = 2,
    threshold: float = DEFAULT_THRESHOLD,
    repeat: int = 1,
) -> dict[str, float]:
    """Annotate a grasp table ``repeat`` times over and print grasps/s (pool start included)."""
    table = read_grasp_table(table_path)
    if repeat > 1:
        table = GraspTable(
            grasps=Grasp(np.tile(table.grasps.qpos, (repeat, 1))),
            object_id=table.object_id * repeat,
            object_path=table.object_path * repeat,
            object_scale=np.tile(table.object_scale, repeat),
        )
    start = time.perf_counter()
    _, results = annotate_table(table, threshold, workers)
    seconds = time.perf_counter() - start
    stats = contact_stats(results)
    stats.update(seconds=seconds, grasps_per_s=len(table) / seconds, workers=workers)
    print(
        f"contacts: {len(table)} grasps in {seconds:.3f} s on {workers} worker(s) = "
        f"{stats['grasps_per_s']:.0f} grasps/s (cpus {os.cpu_count()}); "
        f"{100 * stats['frac_ge2_links']:.1f} % with >= 2 links, "
        f"{stats['mean_links']:.1f} links / {stats['mean_points']:.1f} points per grasp"
    )
    return stats
