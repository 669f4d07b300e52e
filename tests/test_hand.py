import mujoco
import numpy as np
import pytest
import torch

from dexter_lm.grasp.rotation import canonical_quat
from dexter_lm.hand import names
from dexter_lm.hand.kinematics import HandKinematics
from dexter_lm.hand.mjcf import HandModelOptions, build_hand_xml
from dexter_lm.hand.model import ShadowHand
from dexter_lm.hand.surface import HandSurface


@pytest.fixture(scope="module")
def hand():
    return ShadowHand()


@pytest.fixture(scope="module")
def kin():
    return HandKinematics()


def random_qpos(hand, n, seed=0):
    rng = np.random.default_rng(seed)
    q = np.zeros((n, 29))
    q[:, :3] = rng.normal(size=(n, 3)) * 0.2
    q[:, 3:7] = canonical_quat(rng.normal(size=(n, 4)))
    q[:, 7:] = rng.uniform(hand.joint_lower, hand.joint_upper, size=(n, 22))
    return q


def test_model_structure(hand):
    m = hand.model
    assert m.nq == 29 and m.nv == 28 and m.nu == 22
    assert tuple(m.joint(i).name for i in range(1, m.njnt)) == names.JOINTS
    assert {m.body(i).name for i in range(1, m.nbody)} == set(names.LINKS)
    assert "forearm" not in build_hand_xml() and "WRJ" not in build_hand_xml()
    # real ranges of the OpenAI model
    lo, hi = dict(zip(names.JOINTS, hand.joint_lower)), dict(zip(names.JOINTS, hand.joint_upper))
    assert lo["THJ0"] == pytest.approx(-1.571) and hi["THJ3"] == pytest.approx(1.222)
    assert hi["LFJ4"] == pytest.approx(0.785)
    assert set(hand.collision_geoms) == set(names.CONTACT_LINKS)


def test_coupled_hand_enforces_distal_coupling():
    m = mujoco.MjModel.from_xml_string(build_hand_xml(HandModelOptions(coupled=True)))
    assert m.ntendon == 4
    d = mujoco.MjData(m)
    d.qpos[3] = 1.0
    d.qpos[7 + names.JOINTS.index("FFJ1")] = 1.0  # J1 bent, J0 straight: violates coupling
    for _ in range(300):
        mujoco.mj_step(m, d)
    j1 = d.qpos[7 + names.JOINTS.index("FFJ1")]
    j0 = d.qpos[7 + names.JOINTS.index("FFJ0")]
    assert j0 == pytest.approx(j1 * names.COUPLING_RATIO, abs=0.05)


def test_fk_matches_mujoco(hand, kin):
    q = random_qpos(hand, 32)
    poses = kin(torch.tensor(q))
    d = mujoco.MjData(hand.model)
    for b in range(len(q)):
        d.qpos[:] = q[b]
        mujoco.mj_kinematics(hand.model, d)
        for link, i in hand.body_ids.items():
            np.testing.assert_allclose(poses[link][b, :3, 3].numpy(), d.xpos[i], atol=1e-5)
            np.testing.assert_allclose(
                poses[link][b, :3, :3].numpy(), d.xmat[i].reshape(3, 3), atol=1e-5
            )


def test_fk_is_differentiable(kin, hand):
    q = torch.tensor(random_qpos(hand, 4), requires_grad=True)
    kin(q)["rh_ffdistal"][:, :3, 3].sum().backward()
    assert q.grad is not None and torch.isfinite(q.grad).all()
    assert q.grad[:, 7 + names.JOINTS.index("FFJ2")].abs().sum() > 0


def test_fk_rejects_bad_shape(kin):
    with pytest.raises(ValueError, match=r"qpos: expected shape \(B, 29\)"):
        kin(torch.zeros(3, 28))


def test_surface_points_lie_on_collision_geoms(hand, kin):
    surface = HandSurface.sample(points_per_link=32, seed=3)
    again = HandSurface.sample(points_per_link=32, seed=3)
    for link in names.CONTACT_LINKS:
        np.testing.assert_array_equal(surface.points_local[link], again.points_local[link])
    q = random_qpos(hand, 2, seed=1)
    pts = surface.world_points(q, kin).numpy()
    assert pts.shape == (2, 32 * len(names.CONTACT_LINKS), 3)
    # every point is on the surface of some collision geom of its link (distance ≈ 0)
    m, d = hand.model, mujoco.MjData(hand.model)
    d.qpos[:] = q[0]
    mujoco.mj_kinematics(m, d)
    for p, li in zip(pts[0][::7], surface.link_of_point[::7]):
        link = names.CONTACT_LINKS[li]
        best = np.inf
        for g in hand.collision_geoms[link]:
            local = d.geom_xmat[g].reshape(3, 3).T @ (p - d.geom_xpos[g])
            size = m.geom_size[g]
            if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE:
                axis = np.clip(local[2], -size[1], size[1])
                best = min(best, abs(np.linalg.norm(local - [0, 0, axis]) - size[0]))
            else:
                q_ = np.abs(local) - size[:3]
                outside = np.linalg.norm(np.maximum(q_, 0))
                best = min(best, abs(outside + min(q_.max(), 0)))
        assert best < 2e-3, (link, best)


def test_joint_name_maps():
    assert names.openai_joint_name("FFJ3") == "robot0:FFJ3"
    assert names.menagerie_joint_name("FFJ3") == "rh_FFJ4"
    assert names.menagerie_joint_name("THJ0") == "rh_THJ1"
    for j in names.JOINTS:
        assert names.from_menagerie_joint_name(names.menagerie_joint_name(j)) == j
        assert names.from_openai_joint_name(names.openai_joint_name(j)) == j
    with pytest.raises(ValueError, match="unknown joint name 'FFJ9'"):
        names.openai_joint_name("FFJ9")
    with pytest.raises(ValueError, match="unknown hand link 'rh_wrist'"):
        names.check_link("rh_wrist")
    assert names.finger_of_link("rh_thdistal") == "th"
    assert names.finger_of_link("rh_palm") == "palm"


def test_link_point_distance_is_exact_where_samples_are_coarse():
    """Against 4,000 surface samples per link: the exact distance agrees within the sampling
    error, and on the palm it is well below what 64 samples (the old steering metric) say."""
    import torch

    from dexter_lm.hand.kinematics import HandKinematics
    from dexter_lm.hand.names import CONTACT_LINKS
    from dexter_lm.hand.surface import HandSurface, link_point_distance

    rng = np.random.default_rng(0)
    q = np.zeros((1, 29))
    q[0, 3] = 1.0
    q[0, 7:] = rng.uniform(0, 0.5, 22)
    kin = HandKinematics(dtype=torch.float64)
    dense = HandSurface.sample(points_per_link=4000, seed=1)
    sparse = HandSurface.sample(points_per_link=64, seed=0)
    pd, ps = (s.world_points(q, kin).numpy()[0] for s in (dense, sparse))
    for link in ("rh_palm", "rh_ffdistal", "rh_thmiddle", "rh_lfmetacarpal"):
        li = CONTACT_LINKS.index(link)
        own = pd[dense.link_of_point == li]
        on = own[rng.choice(len(own), 20)]
        off = on + rng.normal(scale=0.006, size=on.shape)
        qs = np.repeat(q, 20, axis=0)
        assert link_point_distance(qs, link, on, kin).max() < 3e-4  # capsule meshes: facets
        exact = link_point_distance(qs, link, off, kin)
        sampled = np.array([np.linalg.norm(own - p, axis=1).min() for p in off])
        assert np.abs(exact - sampled).max() < 1.5e-3, (link, exact, sampled)
        if link == "rh_palm":
            coarse = [np.linalg.norm(ps[sparse.link_of_point == li] - p, axis=1).min() for p in on]
            assert np.median(coarse) > 0.004, "64 samples of the palm are ~2 cm apart"
    with pytest.raises(ValueError, match="link"):
        link_point_distance(q, "rh_ffknuckle", np.zeros((1, 3)))
    with pytest.raises(ValueError, match="points"):
        link_point_distance(q, "rh_palm", np.zeros((2, 3)))
