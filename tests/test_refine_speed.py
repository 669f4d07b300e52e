"""The cheaper pieces behind refinement's speed give the answers of the plain ones: the voxel
cache of nearest cloud points, the stacked surface points, and Q1 scores in threads."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from eval_fixtures import WRAP_QPOS, cylinder_pieces
from scipy.spatial import cKDTree

from dexter_lm.grasp import quality
from dexter_lm.grasp.quality import grasp_scores, q1_metric
from dexter_lm.hand.contact import HandObjectProximity
from dexter_lm.hand.names import CONTACT_LINKS
from dexter_lm.refinement import GraspRefiner, RefineConfig
from dexter_lm.refinement.hand import RefineHand
from dexter_lm.refinement.nearest import CloudNearest

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def sphere_cloud(n: int = 3000, radius: float = 0.04, seed: int = 0) -> np.ndarray:
    v = np.random.default_rng(seed).normal(size=(n, 3))
    return radius * v / np.linalg.norm(v, axis=1, keepdims=True)


def test_voxel_cache_answers_within_its_bound_and_cell_zero_is_exact():
    cloud = sphere_cloud()
    probes = sphere_cloud(4000, 0.04, seed=1) * np.random.default_rng(2).uniform(
        0.6, 1.6, (4000, 1)
    )
    exact_d, exact_i = cKDTree(cloud).query(probes)
    assert np.array_equal(CloudNearest(cloud, 0.0, 0.03).query(probes), exact_i)
    cell = 0.0015
    near = CloudNearest(cloud, cell, 0.03)
    got = near.query(probes)
    d = np.linalg.norm(probes - cloud[got], axis=1)
    # the nearest point of the voxel's centre is at most a voxel diagonal farther
    assert np.all(d <= exact_d + cell * np.sqrt(3) + 1e-12)
    assert np.mean(got == exact_i) > 0.5  # and most often the very same point
    assert np.array_equal(near.query(probes), got)  # the cache answers the same again
    # beyond the grid (margin 3 cm) a point's answer is farther than the margin
    far = np.array([[0.5, 0.0, 0.0], [0.0, -0.2, 0.3]])
    assert np.all(np.linalg.norm(far - cloud[near.query(far)], axis=1) > 0.03)


def test_voxel_cache_falls_back_to_exact_on_a_huge_box_and_names_bad_input():
    cloud = np.r_[sphere_cloud(), [[5.0, 5.0, 5.0]]]  # a stray point 5 m away
    near = CloudNearest(cloud, 0.0015, 0.03)
    assert near.exact
    probes = sphere_cloud(100, 0.05, seed=3)
    assert np.array_equal(near.query(probes), cKDTree(cloud).query(probes)[1])
    with pytest.raises(ValueError, match="cloud"):
        CloudNearest(np.zeros((5, 2)), 0.001, 0.03)
    with pytest.raises(ValueError, match="cell"):
        CloudNearest(cloud, -1.0, 0.03)


def test_stacked_surface_points_equal_the_per_link_transforms():
    hand = RefineHand(32)
    rng = np.random.default_rng(0)
    q = np.zeros((5, 29))
    q[:, :3] = rng.normal(0, 0.1, (5, 3))
    quat = rng.normal(size=(5, 4))
    q[:, 3:7] = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    q[:, 7:] = rng.uniform(hand.lower.numpy(), hand.upper.numpy(), (5, 22))
    got = hand.surface.world_points(q, hand.kin)
    poses = hand.kin.forward(torch.as_tensor(q), links=CONTACT_LINKS)
    want = torch.cat([
        torch.as_tensor(hand.surface.points_local[link]) @ poses[link][:, :3, :3].transpose(1, 2)
        + poses[link][:, None, :3, 3]
        for link in CONTACT_LINKS
    ], dim=1)  # fmt: skip
    assert torch.allclose(got, want, atol=1e-12)


def test_the_fit_of_a_batch_is_the_fit_of_each_grasp():
    # every grasp's fit is its own: splitting a batch changes nothing, so a batch may be
    # refined in pieces (or in parallel) with the same answers
    pieces = cylinder_pieces()
    import trimesh

    mesh = trimesh.util.concatenate([trimesh.Trimesh(v, f) for v, f in pieces])
    cloud = np.asarray(trimesh.sample.sample_surface(mesh, 3000, seed=0)[0])
    q = np.stack([WRAP_QPOS, WRAP_QPOS, WRAP_QPOS])
    q[1, :3] += [0.01, 0.0, -0.01]
    q[2, :3] += [-0.01, 0.01, 0.0]
    refiner = GraspRefiner()
    whole, _ = refiner.refine(q, cloud, seed=0)
    parts = np.concatenate([refiner.refine(q[i : i + 1], cloud, seed=0)[0] for i in range(3)])
    assert np.allclose(whole, parts, atol=1e-9)


def test_threaded_q1_scores_equal_serial_ones(monkeypatch):
    proximity = HandObjectProximity(cylinder_pieces())
    rng = np.random.default_rng(0)
    q = np.repeat(WRAP_QPOS[None], 12, axis=0)
    q[1:, :3] += rng.normal(0, 0.004, (11, 3))
    res = proximity.query(q)
    serial = []
    for i, dist in enumerate(res.distance):
        near = dist <= quality.Q1_CONTACT_DISTANCE
        serial.append(q1_metric(res.object_point[i][near] - proximity.centre, res.normal[i][near]))
    too_deep = (res.max_penetration > quality.PENETRATION_CAP) | (
        res.self_penetration > quality.PENETRATION_CAP
    )
    want = np.array(serial) - too_deep
    monkeypatch.setattr(quality, "Q1_THREADS", 2)
    assert np.array_equal(grasp_scores(q, proximity), want)
    assert (want > 0).sum() >= 3  # the wrap and some of its neighbours have force closure
    monkeypatch.setattr(quality, "Q1_THREADS", 1)
    assert np.array_equal(grasp_scores(q, proximity), want)


def test_refinement_over_forked_workers_gives_the_same_grasps():
    """Fit, settle and polish shared out over two forked workers: the grasps and figures of
    one process, including a grasp that polish moves (the wrap turned 34° about the palm's x
    axis) and one it leaves alone (the wrap)."""
    from eval_fixtures import palm_axes

    from dexter_lm.generation.predict import GraspPrediction
    from dexter_lm.grasp.grasp import Grasp
    from dexter_lm.hand.placement import PALM_FACE
    from dexter_lm.refinement import moved, refine_prediction

    pieces = cylinder_pieces()
    import trimesh

    mesh = trimesh.util.concatenate([trimesh.Trimesh(v, f) for v, f in pieces])
    cloud = np.asarray(trimesh.sample.sample_surface(mesh, 3000, seed=0)[0])
    R = palm_axes(WRAP_QPOS)
    turned = moved(WRAP_QPOS, np.r_[np.zeros(3), -0.6 * R[:, 0]], WRAP_QPOS[:3] + R @ PALM_FACE)
    shifted = WRAP_QPOS.copy()
    shifted[:3] += [0.01, 0.0, -0.01]
    q = np.stack([WRAP_QPOS, turned, shifted, turned])
    pred = GraspPrediction(
        grasps=Grasp(q), actions=np.zeros((len(q), 4)), contacts=[[] for _ in q],
        token_ids=[[] for _ in q], centre=np.zeros(3), stats={},
    )  # fmt: skip
    proximity = HandObjectProximity(pieces)
    cfg = RefineConfig(steps=2)  # a short fit leaves the turned wraps for polish to move
    one = refine_prediction(pred, cloud, proximity=proximity, refiner=GraspRefiner(cfg))
    two = refine_prediction(pred, cloud, proximity=proximity, refiner=GraspRefiner(cfg, 2))
    assert np.array_equal(one.grasps.qpos, two.grasps.qpos)
    assert one.stats["refine"] == two.stats["refine"]
    assert one.stats["refine"]["polished"] >= 1  # polish ran in the workers too
    with pytest.raises(ValueError, match="workers"):
        GraspRefiner(workers=0)


def test_the_kept_pair_list_finds_the_pairs_a_search_at_every_step_finds():
    # a walk of the joints in steps as large as the fit's (about its joint learning rate):
    # the Verlet list gives the same pairs, in the same order, as a KD-tree search each step
    from dexter_lm.refinement.hand import ClosePairs

    hand = RefineHand(32)
    rng = np.random.default_rng(0)
    q = np.zeros((6, 29))
    q[:, 3] = 1.0
    lo, hi = hand.lower.numpy(), hand.upper.numpy()
    q[:, 7:] = rng.uniform(lo, hi, (6, 22))
    pairs = ClosePairs(hand, 0.004, 0.006)
    found = 0
    for _ in range(60):
        q[:, 7:] = np.clip(q[:, 7:] + rng.normal(0, 0.02, (6, 22)), lo, hi)
        local = hand.surface.world_points(q, hand.kin).numpy()
        want = hand.close_pairs(local, 0.004)
        got = pairs(local)
        assert all(torch.equal(g, w) for g, w in zip(got, want, strict=True))
        found += len(want[0])
    assert found > 0  # the walk did bring fingers within the margin
    assert pairs.searches < 6 * 60  # and the list was searched less often than every step
    with pytest.raises(ValueError, match="skin"):
        ClosePairs(hand, 0.004, 0.0)


def test_the_fit_with_the_kept_pair_list_is_the_fit_with_a_search_every_step():
    pieces = cylinder_pieces()
    import trimesh

    mesh = trimesh.util.concatenate([trimesh.Trimesh(v, f) for v, f in pieces])
    cloud = np.asarray(trimesh.sample.sample_surface(mesh, 3000, seed=0)[0])
    q = np.stack([WRAP_QPOS, WRAP_QPOS])
    q[1, :3] += [0.01, 0.0, -0.01]
    q[1, 7:] += 0.3  # fingers curled further, so the two fits start apart
    kept, _ = GraspRefiner(RefineConfig(steps=60)).refine(q, cloud, seed=0)
    each, _ = GraspRefiner(RefineConfig(steps=60, self_skin=0.0)).refine(q, cloud, seed=0)
    assert np.array_equal(kept, each)
    with pytest.raises(ValueError, match="self_skin"):
        RefineConfig(self_skin=-1.0)
