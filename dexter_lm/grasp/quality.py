"""Grasp-quality scores from geometry alone: Ferrari–Canny Q1 and the ranking score.

Q1 is the radius of the largest origin-centred ball inside the convex hull of the contact
wrenches (each contact's friction cone linearised into ``edges`` forces). Two conventions:

- :func:`q1_metric` (``q1``): friction 0.6 (the simulator's), torques about the object frame's
  origin with lever arms in metres; a good grasp of a 10 cm object scores about 0.005;
- :func:`q1_bench_metric` (``q1_bench``): DexGraspBench's, friction halved, lever arms from the
  contacts' centroid divided by their mean length, so it does not depend on the object's size.

:func:`grasp_scores` is the score refinement and ranking read: Q1 of the links within
:data:`Q1_CONTACT_DISTANCE` of the object, minus 1 for a grasp the evaluation protocol would
reject for penetration. The evaluator (``eval.metrics``) reports the same functions.
"""

from __future__ import annotations

import contextlib
import functools
import os
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from scipy.optimize import linprog
from scipy.spatial import ConvexHull, QhullError

from dexter_lm.grasp.constants import FRICTION, PENETRATION_CAP, Q1_CONTACT_DISTANCE
from dexter_lm.threads import available_cores

Q1_EDGES = 8
Q1_BENCH_FRICTION = FRICTION / 2  # DexGraspBench: half its simulator's friction


def q1_metric(
    points: np.ndarray, normals: np.ndarray, mu: float = FRICTION, edges: int = Q1_EDGES
) -> float:
    """Ferrari–Canny Q1: radius of the largest origin-centred ball in the wrench hull.

    ``normals`` point from the hand into the object (the direction the hand pushes); torques
    are about the object frame's origin, lever arms in metres. 0 when the hull does not
    contain the origin or is degenerate (fewer than enough independent contacts).
    """
    if len(points) < 2:
        return 0.0
    return _wrench_ball(np.asarray(points, np.float64), normals, mu, edges)


def q1_bench_metric(
    points: np.ndarray, normals: np.ndarray, mu: float = Q1_BENCH_FRICTION, edges: int = Q1_EDGES
) -> float:
    """Q1 in DexGraspBench's convention: lever arms from the contacts' centroid, divided by
    their mean length (so the figure does not depend on the object's size), and friction half
    the simulator's (it leaves room for error). Comparable with DexGraspBench's Q1 figures
    (which report 2 - this radius)."""
    if len(points) < 2:
        return 0.0
    r = np.asarray(points, np.float64) - np.mean(points, axis=0)
    r /= np.linalg.norm(r, axis=1).mean() + 1e-6
    return _wrench_ball(r, normals, mu, edges)


def _wrench_ball(levers: np.ndarray, normals: np.ndarray, mu: float, edges: int) -> float:
    wrenches = contact_wrenches(levers, normals, mu, edges)
    if _origin_outside(wrenches):
        return 0.0  # what the hull would say, without the hull (the costly part in 6-D)
    try:
        hull = ConvexHull(wrenches)
    except (QhullError, ValueError):
        return 0.0
    offsets = hull.equations[:, 6]  # normal·x + offset <= 0 inside: distance of origin = -offset
    if np.any(offsets > 0):
        return 0.0
    return float(np.min(-offsets))


@functools.cache
def _edge_angles(edges: int) -> tuple[np.ndarray, np.ndarray]:
    """cos and sin of the friction cone's edge angles, each computed as a scalar (so the
    wrenches are bit for bit those of a per-edge loop)."""
    angles = [2 * np.pi * k / edges for k in range(edges)]
    return np.array([np.cos(a) for a in angles]), np.array([np.sin(a) for a in angles])


def contact_wrenches(
    levers: np.ndarray, normals: np.ndarray, mu: float = FRICTION, edges: int = Q1_EDGES
) -> np.ndarray:
    """(C, 3) lever arms and (C, 3) normals → (C·edges, 6) wrenches of the linearised friction
    cones (force, torque), contact by contact, edge by edge."""
    levers = np.asarray(levers, np.float64)
    n = np.empty((len(levers), 3))
    t1 = np.empty((len(levers), 3))
    for i, normal in enumerate(np.asarray(normals, np.float64)):
        n[i] = normal / np.linalg.norm(normal)
        t = np.cross(n[i], [1.0, 0, 0] if abs(n[i, 0]) < 0.9 else [0, 1.0, 0])
        t1[i] = t / np.linalg.norm(t)
    t2 = np.cross(n, t1)
    cos, sin = _edge_angles(edges)
    forces = n[:, None] + mu * (cos[None, :, None] * t1[:, None] + sin[None, :, None] * t2[:, None])
    torques = np.cross(levers[:, None], forces)
    return np.concatenate([forces, torques], axis=2).reshape(-1, 6)


# how far (in wrench units, forces of about 1) a separating direction must keep every wrench
# from the origin before the hull is skipped: far above the hull's rounding, so the skip
# changes no score
_SEPARATION = 1e-6


def _origin_outside(wrenches: np.ndarray) -> bool:
    """Whether some direction u has u·w < 0 for every wrench w with a margin: then the origin
    lies outside their hull and Q1 is 0. A small linear program (max t: W u + t <= 0,
    |u|_inf <= 1), far cheaper than the 6-D hull; most grasps that drop are such cases."""
    if len(wrenches) == 0:
        return True
    res = linprog(
        np.r_[np.zeros(6), -1.0],
        A_ub=np.c_[wrenches, np.ones(len(wrenches))],
        b_ub=np.zeros(len(wrenches)),
        bounds=[(-1.0, 1.0)] * 6 + [(None, 1.0)],
        method="highs",
    )
    if res.status != 0 or res.x is None:
        return False
    # trust the certificate, not the solver's status: the direction itself must separate
    return bool(np.max(wrenches @ res.x[:6]) < -_SEPARATION)


# Qhull releases the GIL, so the hulls of several grasps are computed in parallel threads (the
# scores are the same, in the same order); a few threads are enough for the dozen grasps
# polish and ranking score at once
Q1_THREADS = min(4, available_cores())


_pool: tuple[tuple[int, int], ThreadPoolExecutor] | None = None


def _q1_pool() -> ThreadPoolExecutor:
    """The process's pool of ``Q1_THREADS`` threads (a forked child gets its own: the parent's
    threads do not exist there)."""
    global _pool
    key = (os.getpid(), Q1_THREADS)
    if _pool is None or _pool[0] != key:
        _pool = (key, ThreadPoolExecutor(Q1_THREADS, thread_name_prefix="q1"))
    return _pool[1]


@contextlib.contextmanager
def q1_threads(n: int) -> Iterator[None]:
    """Score Q1 on ``n`` threads inside the block (1: serially), then restore the count."""
    global Q1_THREADS
    if n < 1:
        raise ValueError(f"threads: must be >= 1, got {n}")
    before, Q1_THREADS = Q1_THREADS, int(n)
    try:
        yield
    finally:
        Q1_THREADS = before


def _map_q1(jobs: list[tuple[np.ndarray, np.ndarray]]) -> list[float]:
    if Q1_THREADS < 2 or len(jobs) < 2:
        return [q1_metric(p, n) for p, n in jobs]
    return list(_q1_pool().map(lambda job: q1_metric(*job), jobs))


def grasp_scores(
    qpos: np.ndarray, proximity, max_penetration: float = PENETRATION_CAP
) -> np.ndarray:
    """(N, 29) grasps on one object (``proximity``: its
    :class:`~dexter_lm.hand.contact.HandObjectProximity`) → (N,) scores, higher is better.

    Q1 of the links within :data:`Q1_CONTACT_DISTANCE`, minus 1 where the hand is deeper in
    the object, or in itself, than ``max_penetration`` (default: the evaluation protocol's
    cap, past which its pre-check rejects a grasp). A stricter cut of a few millimetres would
    reject grasps that hold: the squeeze that holds a grasp is a few millimetres deep.
    """
    res = proximity.query(np.atleast_2d(qpos))
    # torques about the object's centre of mass, as the evaluator's Q1: about the mesh origin
    # the score would depend on where the mesh file puts it
    centre = getattr(proximity, "centre", np.zeros(3))
    near = [dist <= Q1_CONTACT_DISTANCE for dist in res.distance]
    jobs = [(res.object_point[i][m] - centre, res.normal[i][m]) for i, m in enumerate(near)]
    scores = np.array(_map_q1(jobs), dtype=np.float64)
    too_deep = (res.max_penetration > max_penetration) | (res.self_penetration > max_penetration)
    return scores - too_deep
