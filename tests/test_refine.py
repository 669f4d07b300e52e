"""Contact-guided refinement on a known grasp of a known object (real kinematics and MuJoCo)."""

from __future__ import annotations

import numpy as np
import pytest
from eval_fixtures import WRAP_QPOS, cylinder_pieces, inside_qpos
from scipy.spatial.transform import Rotation

from dexter_lm.generation.predict import GraspPrediction
from dexter_lm.grasp.grasp import Grasp
from dexter_lm.hand.contact import HandObjectProximity
from dexter_lm.hand.names import CONTACT_LINKS
from dexter_lm.hand.surface import HandSurface, link_point_distance
from dexter_lm.refinement import GraspRefiner, RefineConfig, refine_prediction

pytestmark = pytest.mark.usefixtures("one_torch_thread")

STEERED = ("rh_thdistal", "rh_ffdistal", "rh_mfdistal")


@pytest.fixture(scope="module")
def pieces():
    return cylinder_pieces()


@pytest.fixture(scope="module")
def cloud(pieces):
    import trimesh

    mesh = trimesh.util.concatenate([trimesh.Trimesh(v, f) for v, f in pieces])
    pts, _ = trimesh.sample.sample_surface(mesh, 4000, seed=0)
    return np.asarray(pts)


@pytest.fixture(scope="module")
def proximity(pieces):
    return HandObjectProximity(pieces)


@pytest.fixture(scope="module")
def wrap_contacts(proximity):
    """The known wrap's own contacts: links within 5 mm and their closest object points."""
    res = proximity.query(WRAP_QPOS[None])
    near = np.flatnonzero(res.distance[0] < 0.005)
    return [(CONTACT_LINKS[i], res.object_point[0, i]) for i in near]


@pytest.fixture(scope="module")
def refiner():
    return GraspRefiner()


def perturbed_wrap() -> np.ndarray:
    """The wrap moved 2 cm and turned 11° about z: its links 2–4 cm off their contacts."""
    q = WRAP_QPOS.copy()
    q[:3] += [0.015, -0.01, 0.01]
    r = Rotation.from_rotvec([0, 0, 0.2]) * Rotation.from_quat(np.r_[q[4:7], q[3]])
    x, y, z, w = r.as_quat()
    q[3:7] = [w, x, y, z]
    return q


def link_distances(qpos: np.ndarray, contacts) -> np.ndarray:
    return np.array([
        link_point_distance(np.atleast_2d(qpos), link, np.asarray(p)[None])[0]
        for link, p in contacts
    ])  # fmt: skip


def test_steered_links_are_brought_to_their_points(refiner, cloud, wrap_contacts, proximity):
    steer = [c for c in wrap_contacts if c[0] in STEERED]
    start = perturbed_wrap()
    before = link_distances(start, steer)
    assert before.min() > 0.02, f"test setup: links must start far, got {before}"
    out, stats = refiner.refine(start[None], cloud, contacts=[steer], steered=len(steer))
    assert stats["contact_mm"].shape == (1,) and np.isfinite(stats["contact_mm"]).all()
    # settled on the exact object, the links stay near their points, and not by pushing the
    # hand into the object (it started 2 cm deep)
    settled = refiner.settle(out, proximity)
    after = link_distances(settled[0], steer)
    assert np.median(after) < 0.01, after
    assert (after < before / 2).all(), (before, after)
    assert -proximity.query(settled).distance.min() < 0.0025


def test_a_grasp_two_cm_inside_is_refined_into_one_that_holds(refiner, cloud, pieces, proximity):
    from eval.api import SuccessTest
    from eval.scene import GraspScene, SimOptions

    scene = GraspScene(pieces, SimOptions(visual_meshes=False))
    start = inside_qpos(0.02)
    assert SuccessTest(scene).check(start).record["reason"] == "penetration"
    out, _ = refiner.refine(start[None], cloud, contacts=None)  # no contacts: a w/o-ER model
    assert np.linalg.norm(out[0, 3:7]) == pytest.approx(1.0)
    settled = refiner.settle(out, proximity)
    assert SuccessTest(scene).check(settled[0]).success


def test_settle_backs_a_deep_grasp_out_and_it_still_holds(refiner, pieces, proximity):
    from eval.api import SuccessTest
    from eval.scene import GraspScene, SimOptions

    deep = inside_qpos(0.006)
    depth = -proximity.query(deep[None]).distance.min()
    scene = GraspScene(pieces, SimOptions(visual_meshes=False))
    assert depth > 0.005, f"test setup: {depth}"
    settled = refiner.settle(deep[None], proximity)
    assert -proximity.query(settled).distance.min() < 0.0025
    assert SuccessTest(scene).check(settled[0]).success


def turned_about(q: np.ndarray, point: np.ndarray, rotvec) -> np.ndarray:
    """``q`` turned rigidly about ``point`` (object frame)."""
    rot = Rotation.from_rotvec(rotvec)
    out = q.copy()
    out[:3] = point + rot.apply(q[:3] - point)
    x, y, z, w = (rot * Rotation.from_quat(np.r_[q[4:7], q[3]])).as_quat()
    out[3:7] = [w, x, y, z]
    return out


@pytest.mark.parametrize(
    ("link", "rotvec"), [("rh_palm", [0.25, 0, 0]), ("rh_ffdistal", [0, 0.25, 0])]
)
def test_settle_keeps_steered_links_on_their_points(refiner, proximity, link, rotvec):
    """The wrap turned 14° about one of its contacts digs 8–11 mm into the cylinder; settled
    with that contact steered, the penetration goes and the link stays on its point."""
    li = CONTACT_LINKS.index(link)
    point = proximity.query(WRAP_QPOS[None]).object_point[0, li]
    start = turned_about(WRAP_QPOS, point, rotvec)
    assert -proximity.query(start[None]).distance.min() > 0.008, "test setup: must dig in"
    steer = [(link, point)]
    new = refiner.settle(start[None], proximity, steer=[steer])
    assert -proximity.query(new).distance.min() < 0.0025
    assert link_distances(new[0], steer)[0] < 0.006
    # backing the palm out instead leaves the wrap in the cylinder or moves the link off
    old = refiner.settle(start[None], proximity)
    assert -proximity.query(old).distance.min() > 0.004 or link_distances(old[0], steer)[0] > 0.01


def test_settle_names_a_steer_list_of_the_wrong_length(refiner, proximity):
    with pytest.raises(ValueError, match="steer"):
        refiner.settle(WRAP_QPOS[None], proximity, steer=[[], []])


def test_refine_prediction_keeps_the_models_grasps(refiner, cloud, pieces, wrap_contacts):
    start = np.stack([perturbed_wrap(), WRAP_QPOS])
    steer = [c for c in wrap_contacts if c[0] in STEERED]
    pred = GraspPrediction(
        grasps=Grasp(start), actions=np.zeros((2, 4)), contacts=[steer, steer],
        token_ids=[[], []], centre=np.zeros(3), stats={"parsed": 2},
    )  # fmt: skip
    out = refine_prediction(pred, cloud, pieces=pieces, steered=len(steer), refiner=refiner)
    assert out.raw_grasps is pred.grasps and out.grasps.qpos.shape == (2, 29)
    assert not np.allclose(out.grasps.qpos, start)
    assert out.stats["parsed"] == 2 and out.stats["refine"]["settled"] is True
    assert out.stats["refine"]["fit_contact_mm_median"] < 15


def test_bad_input_is_named(refiner, cloud):
    with pytest.raises(ValueError, match="qpos"):
        refiner.refine(WRAP_QPOS, cloud)
    with pytest.raises(ValueError, match="cloud"):
        refiner.refine(WRAP_QPOS[None], cloud[:5])
    bad = cloud.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        refiner.refine(WRAP_QPOS[None], bad)
    with pytest.raises(ValueError, match="contacts"):
        refiner.refine(WRAP_QPOS[None], cloud, contacts=[[], []])
    with pytest.raises(ValueError, match="steps"):
        GraspRefiner(RefineConfig(steps=0))


def test_ranking_keeps_the_wrap_over_an_open_hand_and_a_deep_one(proximity):
    from eval_fixtures import away_qpos

    from dexter_lm.grasp.quality import grasp_scores
    from dexter_lm.refinement import keep_best

    group = np.stack([away_qpos(0.03), inside_qpos(0.02), WRAP_QPOS, away_qpos(0.01)])
    assert -proximity.query(group[1:2]).distance.min() > 0.01, "test setup: past the cap"
    scores = grasp_scores(group, proximity)
    assert scores.argmax() == 2 and scores[2] > 0, scores
    assert scores[1] < 0, "a grasp 2 cm inside ranks below every clear one"
    pred = GraspPrediction(
        grasps=Grasp(np.concatenate([group, group[::-1]])), actions=np.arange(8)[:, None],
        contacts=[[("rh_palm", None)]] * 8, token_ids=[[i] for i in range(8)],
        centre=np.zeros(3), stats={},
    )  # fmt: skip
    best = keep_best(pred, proximity, 4)
    assert np.allclose(best.grasps.qpos, np.stack([WRAP_QPOS, WRAP_QPOS]))
    assert best.token_ids == [[2], [5]] and best.actions.ravel().tolist() == [2, 5]
    assert best.stats["rank"]["kept"] == [2, 5]
    with pytest.raises(ValueError, match="candidates"):
        keep_best(pred, proximity, 3)


def test_a_pointed_palm_starts_flush_with_the_surface():
    """One steered palm point on a box's top face, the hand tilted 30° off it: the fit starts
    with the palm face turned flush (a shift alone kept the tilt, and the palm's edge deep)."""
    import trimesh

    from dexter_lm.grasp.rotation import quat_to_matrix
    from dexter_lm.hand.placement import PALM_NORMAL

    box = trimesh.creation.box(extents=(0.2, 0.2, 0.1))
    pts, faces = trimesh.sample.sample_surface(box, 6000, seed=0)
    normals = box.face_normals[faces]
    point = np.array([0.01, -0.02, 0.05])  # on the top face, normal +z
    # palm normal (palm frame) turned to −z, then tilted 30° about x
    down = Rotation.align_vectors([[0, 0, -1.0]], [PALM_NORMAL])[0]
    rot = Rotation.from_rotvec([np.deg2rad(30), 0, 0]) * down
    q = np.zeros(29)
    q[:3] = point + [0, 0, 0.05]
    x, y, z, w = rot.as_quat()
    q[3:7] = [w, x, y, z]
    steer = [("rh_palm", point)]
    tilt = {}
    for align in (True, False):
        ref = GraspRefiner(RefineConfig(steps=1, align_palm=align))
        out, _ = ref.refine(q[None], pts, normals, contacts=[steer], steered=1)
        n = quat_to_matrix(out[0, 3:7]) @ PALM_NORMAL
        tilt[align] = np.degrees(np.arccos(np.clip(-n[2], -1, 1)))
    assert tilt[True] < 3 and tilt[False] > 25, tilt


def test_two_pointed_links_start_turned_along_their_points():
    """Two steered links whose points are the links' own places turned 40° about z: the fit
    starts with the line between the links along the line between the points."""
    import torch

    from dexter_lm.hand.kinematics import HandKinematics

    links = ("rh_ffdistal", "rh_thdistal")
    q = WRAP_QPOS.copy()
    surface = HandSurface.sample(points_per_link=32, seed=0)

    def centroids(qpos):
        pts = surface.world_points(np.atleast_2d(qpos), HandKinematics(dtype=torch.float64))
        pts = pts.numpy()[0]
        return np.stack([pts[surface.link_of_point == CONTACT_LINKS.index(k)].mean(0)
                         for k in links])  # fmt: skip

    c = centroids(q)
    turn = Rotation.from_rotvec([0, 0, np.deg2rad(40)])
    points = turn.apply(c - c.mean(0)) + c.mean(0)
    # the points themselves (contacts snap onto the cloud) and a far cloud: only contacts pull
    cloud = np.r_[points, np.random.default_rng(0).normal(size=(198, 3)) + [0, 0, 2.0]]
    angle = {}
    for align in (True, False):
        ref = GraspRefiner(RefineConfig(steps=1, align_pair=align, w_touch=0, w_penetration=0))
        out, _ = ref.refine(q[None], cloud, np.tile([0, 0, 1.0], (200, 1)),
                            contacts=[list(zip(links, points))], steered=2)  # fmt: skip
        got = centroids(out[0])
        u, v = got[1] - got[0], points[1] - points[0]
        u, v = u[:2] / np.linalg.norm(u[:2]), v[:2] / np.linalg.norm(v[:2])
        angle[align] = np.degrees(np.arccos(np.clip(u @ v, -1, 1)))
    assert angle[True] < 3 and angle[False] > 30, angle


def test_one_pointed_finger_link_starts_facing_the_surface():
    """One steered index-proximal point on a box's top face, the hand turned so the finger's
    inner side faces sideways: the fit starts with the side of the link that faces the
    grasp's middle turned down onto the face (a shift alone kept it sideways)."""
    import torch
    import trimesh

    from dexter_lm.hand.kinematics import HandKinematics

    surface = HandSurface.sample(points_per_link=32, seed=0)
    kin = HandKinematics(dtype=torch.float64)
    middle_links = ("rh_palm", "rh_ffdistal", "rh_mfdistal", "rh_rfdistal", "rh_lfdistal",
                    "rh_thdistal")  # fmt: skip

    def inward(qpos):
        pts = surface.world_points(np.atleast_2d(qpos), kin).numpy()[0]
        cent = {k: pts[surface.link_of_point == CONTACT_LINKS.index(k)].mean(0)
                for k in (*middle_links, "rh_ffproximal")}  # fmt: skip
        d = np.mean([cent[k] for k in middle_links], axis=0) - cent["rh_ffproximal"]
        return d / np.linalg.norm(d)

    box = trimesh.creation.box(extents=(0.3, 0.3, 0.1))
    pts, faces = trimesh.sample.sample_surface(box, 6000, seed=0)
    normals = box.face_normals[faces]
    point = np.array([0.02, 0.01, 0.05])  # top face, normal +z
    q = WRAP_QPOS.copy()
    # turn the hand so its inward direction is horizontal (90° off pointing down)
    turn = Rotation.align_vectors([[1.0, 0, 0]], [inward(q)])[0]
    w, x, y, z = q[3:7]
    x, y, z, w = (turn * Rotation.from_quat([x, y, z, w])).as_quat()
    q[3:7] = [w, x, y, z]
    off = {}
    for align in (True, False):
        ref = GraspRefiner(RefineConfig(steps=1, align_link=align))
        out, _ = ref.refine(q[None], pts, normals, contacts=[[("rh_ffproximal", point)]],
                            steered=1)  # fmt: skip
        off[align] = np.degrees(np.arccos(np.clip(-inward(out[0])[2], -1, 1)))
    assert off[True] < 5 and off[False] > 60, off


def test_settle_opens_fingers_that_backing_out_pushes_deeper():
    """The wrap 2 cm inside the cylinder with its fingers closed further into it: backing the
    palm out alone pushes the far-side fingers deeper (past the protocol's 1 cm cap); opening
    the penetrating fingers first, then closing them, leaves it under 2.5 mm and touching."""
    from dexter_lm.hand.templates import TEMPLATES

    prox = HandObjectProximity(cylinder_pieces())
    q = inside_qpos(0.02)
    templates = list(TEMPLATES.values())
    closed = np.stack([t.close for t in templates])
    nearest = templates[int(np.argmin(np.abs(closed - q[7:]).sum(1)))]
    q[7:] += 0.6 * (nearest.close - q[7:])
    depth = {}
    # opening from 5 mm: backing out alone leaves this pose 9.4 mm deep on one CPU type and past
    # 1 cm on another, so the rule's own 1 cm would fire on only one of them
    for open_depth in (0.0, 0.005):
        out = GraspRefiner(RefineConfig(settle_open_depth=open_depth)).settle(q[None], prox)
        res = prox.query(out)
        depth[open_depth] = max(res.max_penetration[0], res.self_penetration[0])
        if open_depth:
            assert (res.distance[0] < 0.002).sum() >= 4  # closed back onto the cylinder
    assert depth[0.0] > 0.009 and depth[0.005] < 0.0025, depth


def test_polish_turns_a_dropping_grasp_into_one_that_holds(refiner, pieces, proximity):
    """The wrap turned 34° about the palm's x axis: settled, its contacts have little force
    closure and it drops; polished (palm moved, fingers closed afresh), it holds. The wrap
    itself scores above the threshold and comes back unchanged."""
    from eval_fixtures import palm_axes

    from dexter_lm.grasp.quality import grasp_scores
    from dexter_lm.hand.placement import PALM_FACE
    from dexter_lm.refinement import moved
    from eval.api import SuccessTest
    from eval.scene import GraspScene, SimOptions

    R = palm_axes(WRAP_QPOS)
    turned = moved(WRAP_QPOS, np.r_[np.zeros(3), -0.6 * R[:, 0]], WRAP_QPOS[:3] + R @ PALM_FACE)
    settled = refiner.settle(turned[None], proximity)
    before = grasp_scores(settled, proximity)[0]
    scene = GraspScene(pieces, SimOptions(visual_meshes=False))
    assert before < refiner.config.polish_below, f"test setup: scores {before}"
    assert not SuccessTest(scene).check(settled[0]).success, "test setup: must drop"
    polished, moves = refiner.polish(settled, proximity)
    assert moves.tolist() == [3]  # three hill-climb moves from the settled pose
    assert grasp_scores(polished, proximity)[0] > refiner.config.polish_below > before
    assert -proximity.query(polished).distance.min() < 0.0025
    assert SuccessTest(scene).check(polished[0]).success
    same, none = refiner.polish(np.stack([WRAP_QPOS, WRAP_QPOS]), proximity)
    assert none.tolist() == [0, 0] and np.array_equal(same[0], WRAP_QPOS)
    off, _ = GraspRefiner(RefineConfig(polish_below=0)).polish(settled, proximity)
    assert np.array_equal(off, settled)
    with pytest.raises(ValueError, match="qpos"):
        refiner.polish(settled[0], proximity)


def test_refine_prediction_polishes_unsteered_grasps_only(refiner, cloud, pieces, wrap_contacts):
    from dexter_lm.refinement import polish_prediction

    pred = GraspPrediction(
        grasps=Grasp(WRAP_QPOS[None]), actions=np.zeros((1, 29), int),
        contacts=[wrap_contacts], token_ids=[[0]], centre=np.zeros(3), stats={},
    )  # fmt: skip
    free = refine_prediction(pred, cloud, pieces=pieces, refiner=refiner)
    assert free.stats["refine"]["polished"] in (0, 1)
    steered = refine_prediction(pred, cloud, pieces=pieces, steered=2, refiner=refiner)
    assert steered.stats["refine"]["polished"] is None
    later = refine_prediction(pred, cloud, pieces=pieces, refiner=refiner, polish=False)
    assert later.stats["refine"]["polished"] is None
    done = polish_prediction(later, HandObjectProximity(pieces), refiner)
    assert np.allclose(done.grasps.qpos, free.grasps.qpos)
    assert done.stats["refine"]["polished"] == free.stats["refine"]["polished"]


def test_ranking_score_does_not_depend_on_the_mesh_origin(pieces, proximity):
    from dexter_lm.grasp.quality import grasp_scores

    here = grasp_scores(WRAP_QPOS[None], proximity)[0]
    assert here > 0.004  # the known wrap is force closure
    offset = np.array([1.0, -2.0, 0.5])
    moved_pieces = [(v + offset, f) for v, f in pieces]
    q = WRAP_QPOS.copy()
    q[:3] += offset
    there = grasp_scores(q[None], HandObjectProximity(moved_pieces))[0]
    assert there == pytest.approx(here, rel=1e-3)
