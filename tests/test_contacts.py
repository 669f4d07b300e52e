"""Contact annotation against MuJoCo proximity, the object surface and object poses."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest
import trimesh

from data_prep.contacts import (
    DEFAULT_THRESHOLD,
    annotate_contacts,
    annotate_grasps,
    annotate_table,
)
from dexter_lm.geometry.convex_obj import load_convex_pieces
from dexter_lm.grasp.grasp import Grasp
from dexter_lm.grasp.rotation import quat_multiply, quat_to_matrix
from dexter_lm.grasp.table import read_grasp_table, write_grasp_table
from dexter_lm.hand.contact import HandObjectProximity
from dexter_lm.hand.names import CONTACT_LINKS


@pytest.fixture(scope="module")
def annotated(dexgraspnet_table):
    return annotate_table(dexgraspnet_table, workers=2)


def test_every_real_grasp_has_two_contact_links(annotated, dexgraspnet_table):
    out, results = annotated
    assert len(out) == len(dexgraspnet_table) == len(results)
    assert all(len(c) >= 2 for c in out.contacts)
    for c, r in zip(out.contacts, results):
        links = [link for link, _ in c]
        assert links == sorted(links, key=CONTACT_LINKS.index)  # tokenizer order
        assert set(links) == set(r.points)
        for link, p in c:
            assert np.array_equal(p, r.points[link][0])  # representative = closest
            assert r.distance[link] <= DEFAULT_THRESHOLD


def test_agrees_with_hand_object_proximity(annotated, dexgraspnet_table):
    _, results = annotated
    t = dexgraspnet_table
    for (_, path, scale), rows in list(t.groups().items())[:3]:
        # the same margin as the annotator: MuJoCo's distance of a pair depends a little on the
        # margin it was generated with (up to ~0.7 mm at 2 cm; exact at 5 mm)
        prox = HandObjectProximity(load_convex_pieces(path, scale), margin=DEFAULT_THRESHOLD * 1.01)
        res = prox.query(t.grasps.qpos[rows])
        for k, r in enumerate(rows):
            near = res.distance[k] <= DEFAULT_THRESHOLD
            got = results[r]
            assert set(got.links) == {CONTACT_LINKS[j] for j in np.flatnonzero(near)}
            for j in np.flatnonzero(near):
                link = CONTACT_LINKS[j]
                np.testing.assert_allclose(got.distance[link], res.distance[k, j], atol=1e-9)
                np.testing.assert_allclose(got.points[link][0], res.object_point[k, j], atol=1e-9)


def _surface_distance(points: np.ndarray, pieces) -> np.ndarray:
    best = np.full(len(points), np.inf)
    for v, f in pieces:
        mesh = trimesh.Trimesh(v, f, process=False)
        _, d, _ = trimesh.proximity.closest_point(mesh, points)
        best = np.minimum(best, d)
    return best


def test_points_lie_on_the_object_surface(annotated, dexgraspnet_table):
    _, results = annotated
    t = dexgraspnet_table
    rng = np.random.default_rng(0)
    for (_, path, scale), rows in list(t.groups().items())[::5]:
        pieces = load_convex_pieces(path, scale)
        pick = rng.choice(rows, size=min(10, len(rows)), replace=False)
        # every DexGraspNet grasp touches the object with at least two links
        assert all(len(results[r].points) >= 2 for r in pick)
        pts = np.concatenate([p for r in pick for p in results[r].points.values()])
        assert _surface_distance(pts, pieces).max() < 1e-3


def _pose_points(pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    return points @ quat_to_matrix(pose[None, 3:])[0].T + pose[:3]


def test_object_frame_contacts_move_with_the_object_pose(dexgraspnet_table):
    t = dexgraspnet_table
    (_, path, scale), rows = next(iter(t.groups().items()))
    rows = rows[:20]
    pieces = load_convex_pieces(path, scale)
    local = annotate_grasps(t.grasps[rows], pieces)
    # the same scene placed in the world at a non-identity pose
    pose = np.array(
        [0.3, -0.2, 0.5, *(np.array([0.8, 0.2, -0.4, 0.3]) / np.linalg.norm([0.8, 0.2, -0.4, 0.3]))]
    )
    world_pieces = [(_pose_points(pose, v), f) for v, f in pieces]
    q = t.grasps.qpos[rows].copy()
    q[:, :3] = _pose_points(pose, q[:, :3])
    q[:, 3:7] = quat_multiply(np.broadcast_to(pose[3:], (len(q), 4)), q[:, 3:7])
    world = annotate_grasps(Grasp(q), world_pieces)
    slide = []
    for a, b in zip(local, world):
        clear = {link for link, d in a.distance.items() if d < DEFAULT_THRESHOLD - 5e-4}
        assert clear <= set(b.links)
        for link, p in a.contacts:
            if link in b.points:
                # MuJoCo's margin distances resolve to ~0.1 mm, and not rotation-invariantly
                np.testing.assert_allclose(a.distance[link], b.distance[link], atol=5e-4)
                slide.append(np.linalg.norm(_pose_points(pose, p[None])[0] - b.points[link][0]))
        # and the object-frame answer really differs from the world one
        assert not np.allclose(a.contacts[0][1], b.contacts[0][1], atol=1e-2)
    # witness points on a flat contact are not unique and may slide along it: most agree to
    # micrometres, a few by up to a couple of millimetres
    assert np.median(slide) < 1e-4
    assert np.percentile(slide, 95) < 2e-3


def test_hand_far_from_object_has_no_contacts(dexgraspnet_table):
    t = dexgraspnet_table
    (_, path, scale), rows = next(iter(t.groups().items()))
    q = t.grasps.qpos[rows[:3]].copy()
    q[:, 2] += 0.5
    res = annotate_contacts(Grasp(q), load_convex_pieces(path, scale))
    assert all(r.contacts == [] and r.points == {} for r in res)


def test_bad_threshold_and_missing_pieces(dexgraspnet_table):
    with pytest.raises(ValueError, match="threshold"):
        annotate_table(dexgraspnet_table, threshold=-1.0)
    with pytest.raises(ValueError, match="pieces"):
        annotate_contacts(dexgraspnet_table.grasps)


def test_cli_writes_contacts_and_points(dexgraspnet_table, tmp_path):
    from data_prep import cli_contacts

    src = tmp_path / "in.parquet"
    table = dexgraspnet_table.select(np.arange(0, len(dexgraspnet_table), 25))
    write_grasp_table(src, table)
    out_dir = tmp_path / "elsewhere"
    args = argparse.Namespace(
        table=src, out=out_dir / "out.parquet", threshold=0.005, workers=1,
        points_out=tmp_path / "pts.jsonl", no_progress=True,
    )  # fmt: skip
    assert cli_contacts.run(args) == 0
    back = read_grasp_table(out_dir / "out.parquet")
    assert back.object_path == table.object_path  # still resolves from the new folder
    assert all(c is not None and len(c) >= 2 for c in back.contacts)
    lines = (tmp_path / "pts.jsonl").read_text().splitlines()
    assert len(lines) == len(table)
    first = json.loads(lines[0])
    assert first["grasp_id"] == table.grasp_id[0]
    link, p = back.contacts[0][0]
    np.testing.assert_allclose(first["contacts"][link][0], p)
