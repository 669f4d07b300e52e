"""The anchored action encoding: the palm position solved from contacts, and everything that
reads and writes it (spec layout, processor, ordinal loss, rotation augmentation)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dexter_lm.grasp.rotation import axis_angle_to_quat, matrix_to_quat, quat_to_matrix
from dexter_lm.hand.anchor import AnchorSolver
from dexter_lm.hand.model import ShadowHand
from dexter_lm.hand.names import CONTACT_LINKS
from dexter_lm.hand.surface import link_point_distance
from dexter_lm.tokenizer.anchored import AnchoredEncoding
from dexter_lm.tokenizer.spec import load_spec
from dexter_lm.training.augment import random_rotation, rotate_contacts, rotate_pose
from dexter_lm.training.losses import answer_loss, gaussian_bin_targets

LINKS = ("rh_palm", "rh_ffdistal", "rh_mfdistal", "rh_thdistal", "rh_lfmiddle")


@pytest.fixture(scope="module")
def solver():
    return AnchorSolver()


@pytest.fixture(scope="module")
def hand():
    return ShadowHand()


def _poses(n: int, seed: int, hand: ShadowHand) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q = np.zeros((n, 29))
    q[:, :3] = rng.uniform(-0.1, 0.1, (n, 3))
    q[:, 3:7] = axis_angle_to_quat(rng.normal(size=(n, 3)))
    lo, hi = hand.joint_lower, hand.joint_upper
    q[:, 7:] = lo + rng.uniform(0.2, 0.8, (n, 22)) * (hi - lo)
    return q


def _surface_contacts(q: np.ndarray, solver: AnchorSolver, links, seed: int):
    """Points exactly on the given links' surfaces (closest points of random nearby points)."""
    rng = np.random.default_rng(seed)
    frames = solver.link_frames(q[:, 7:])
    R = quat_to_matrix(q[:, 3:7]).reshape(-1, 3, 3)
    out = []
    for n in range(len(q)):
        row = []
        for link in links:
            li = CONTACT_LINKS.index(link)
            T = frames[n, li]
            local = solver.shapes.closest(li, rng.normal(scale=0.02, size=(1, 3)))[0]
            palm = T[:3, :3] @ local + T[:3, 3]
            row.append((link, R[n] @ palm + q[n, :3]))
        out.append(row)
    return out


def test_solve_recovers_the_palm_from_points_on_the_links(solver, hand):
    q = _poses(16, 0, hand)
    contacts = _surface_contacts(q, solver, LINKS, 1)
    got = AnchoredEncoding(solver).anchor(q[:, 3:7], q[:, 7:], contacts)
    err = np.linalg.norm(got - q[:, :3], axis=1)
    assert np.median(err) < 1e-4, err
    # every contact lies on its link's surface at the solved position
    solved = q.copy()
    solved[:, :3] = got
    d = [link_point_distance(solved[i : i + 1], link, p[None], hand=hand)[0]
         for i, row in enumerate(contacts) for link, p in row]  # fmt: skip
    assert np.median(d) < 1e-4


def test_solve_without_points_puts_the_grasp_middle_at_the_origin(solver, hand):
    q = _poses(3, 2, hand)
    t = AnchoredEncoding(solver).anchor(q[:, 3:7], q[:, 7:], [[], [("rh_palm", None)], []])
    R = quat_to_matrix(q[:, 3:7]).reshape(-1, 3, 3)
    middle = np.einsum("nij,nj->ni", R, solver.middle(solver.link_frames(q[:, 7:]))) + t
    np.testing.assert_allclose(middle, 0.0, atol=1e-12)


def test_encode_decode_is_exact(solver, hand):
    q = _poses(8, 3, hand)
    contacts = _surface_contacts(q, solver, LINKS[:3], 4)
    # move the palm a few mm off the contacts: that is the residual to carry
    q[:, :3] += np.random.default_rng(5).normal(scale=0.004, size=(8, 3))
    enc = AnchoredEncoding(solver)
    v = enc.encode(q, contacts)
    assert v.shape == (8, 29)
    assert np.abs(v[:, 26:]).max() < 0.03  # the residual is millimetres, not the position
    back = enc.decode(v, contacts)
    np.testing.assert_allclose(back[:, :3], q[:, :3], atol=1e-9)
    np.testing.assert_allclose(back[:, 7:], q[:, 7:], atol=0)


def test_the_anchored_layout_is_in_the_spec_and_decodes_to_dexter29():
    spec = load_spec()
    layout = spec.layout("anchored29")
    assert layout.anchored and layout.decodes_to == "dexter29"
    assert layout.fields[:4] == ("qw", "qx", "qy", "qz") and layout.fields[-3:] == (
        "rx",
        "ry",
        "rz",
    )
    assert 1 in spec.reads  # version-1 checkpoints (the paper's format) still load


def test_hl_gauss_targets_and_loss():
    soft = gaussian_bin_targets(torch.tensor([0, 100, 255]), 256, 1.5)
    torch.testing.assert_close(soft.sum(1), torch.ones(3))
    assert soft.argmax(1).tolist() == [0, 100, 255]
    assert float(soft[1, 99]) == pytest.approx(float(soft[1, 101]), rel=1e-5)
    # sigma 0 is plain cross-entropy; the soft loss prefers a near miss to a far one
    logits = torch.zeros(1, 3, 20)
    labels = torch.tensor([[-100, 12, 15]])
    ce = torch.nn.functional.cross_entropy(logits[0, :-1], labels[0, 1:])
    assert float(answer_loss(logits, labels)) == pytest.approx(float(ce))
    family = list(range(10, 20))
    near, far = logits.clone(), logits.clone()
    near[0, 0, 13], far[0, 0, 19] = 8.0, 8.0  # predicting bin 3 / bin 9 for true bin 2
    assert answer_loss(near, labels, [family], 1.0) < answer_loss(far, labels, [family], 1.0)
    # one-hot CE cannot tell them apart
    assert float(answer_loss(near, labels)) == pytest.approx(float(answer_loss(far, labels)))


def test_rotation_augmentation_keeps_contacts_on_the_links(solver, hand):
    q = _poses(4, 6, hand)
    contacts = _surface_contacts(q, solver, LINKS[:2], 7)
    rng = np.random.default_rng(8)
    for kind in ("z", "so3"):
        rot = random_rotation(rng, kind)
        assert np.allclose(rot @ rot.T, np.eye(3)) and np.linalg.det(rot) == pytest.approx(1)
        for n in range(len(q)):
            turned = rotate_pose(q[n], rot)
            for (link, p), (link2, p2) in zip(contacts[n], rotate_contacts(contacts[n], rot)):
                before = link_point_distance(q[n : n + 1], link, p[None], hand=hand)[0]
                after = link_point_distance(turned[None], link2, p2[None], hand=hand)[0]
                assert after == pytest.approx(before, abs=1e-9)
    assert random_rotation(rng, "none") is None
    z = random_rotation(rng, "z")
    np.testing.assert_allclose(z[2], [0, 0, 1], atol=1e-12)


def test_rotation_solve_puts_the_points_on_their_links(solver, hand):
    q = _poses(12, 11, hand)
    # the grasp middle at the origin, as for a grasp around an object's centre
    R = quat_to_matrix(q[:, 3:7]).reshape(-1, 3, 3)
    q[:, :3] = -np.einsum("nij,nj->ni", R, solver.middle(solver.link_frames(q[:, 7:])))
    contacts = _surface_contacts(q, solver, LINKS, 12)
    anchors = [[(CONTACT_LINKS.index(link), p) for link, p in row] for row in contacts]
    got = solver.rotation(q[:, 7:], anchors)
    # a point may slide over its link's surface, so the turn is not unique; but the solved
    # turn (with the position solved for it) puts every point back on its link
    angle = np.degrees(np.arccos(np.clip((np.einsum("nij,nij->n", got, R) - 1) / 2, -1, 1)))
    assert np.median(angle) < 30.0, angle  # the poses themselves are turned ~120 deg
    quat = np.stack([matrix_to_quat(r) for r in got])
    solved = q.copy()
    solved[:, 3:7] = quat
    solved[:, :3] = solver.translation(quat, q[:, 7:], anchors)
    d = [link_point_distance(solved[i : i + 1], link, p[None], hand=hand)[0]
         for i, row in enumerate(contacts) for link, p in row]  # fmt: skip
    assert np.median(d) < 1e-3, np.median(d)
    # fewer than two points fix no turn: the identity
    one = solver.rotation(q[:2, 7:], [anchors[0][:1], []])
    np.testing.assert_array_equal(one, np.broadcast_to(np.eye(3), (2, 3, 3)))


def test_solved_layout_writes_joints_then_a_small_turn_and_decodes_exactly(solver, hand):
    spec = load_spec()
    layout = spec.layout("solved29")
    assert layout.decodes_to == "dexter29" and layout.fields[22:26] == ("cw", "cx", "cy", "cz")
    q = _poses(8, 13, hand)
    R = quat_to_matrix(q[:, 3:7]).reshape(-1, 3, 3)
    q[:, :3] = -np.einsum("nij,nj->ni", R, solver.middle(solver.link_frames(q[:, 7:])))
    contacts = _surface_contacts(q, solver, LINKS, 14)
    q[:, :3] += np.random.default_rng(15).normal(scale=0.003, size=(8, 3))
    enc = AnchoredEncoding(solver, layout="solved29")
    v = enc.encode(q, contacts)
    np.testing.assert_array_equal(v[:, :22], q[:, 7:])
    turn = np.degrees(2 * np.arccos(np.clip(v[:, 22], -1, 1)))
    own = np.degrees(2 * np.arccos(np.clip(np.abs(q[:, 3]), -1, 1)))
    assert np.median(turn) < 30.0 < 90.0 < np.median(own), (turn, own)
    back = enc.decode(v, contacts)
    np.testing.assert_allclose(back[:, :3], q[:, :3], atol=1e-9)
    np.testing.assert_allclose(np.abs(np.einsum("ni,ni->n", back[:, 3:7], q[:, 3:7])), 1.0,
                               atol=1e-9)  # fmt: skip
    np.testing.assert_array_equal(back[:, 7:], q[:, 7:])
    with pytest.raises(ValueError, match="not an anchored layout"):
        AnchoredEncoding(solver, layout="dexter29")


def test_without_correction_is_the_solve_alone(solver, hand):
    """The uncorrected vector keeps the joints, drops the residual (and, solved, the turn), and
    decodes to the pose the solve gives: the palm on the points without the residual."""
    q = _poses(6, 21, hand)
    R = quat_to_matrix(q[:, 3:7]).reshape(-1, 3, 3)
    q[:, :3] = -np.einsum("nij,nj->ni", R, solver.middle(solver.link_frames(q[:, 7:])))
    contacts = _surface_contacts(q, solver, LINKS, 22)
    shift = np.random.default_rng(23).normal(scale=0.01, size=(6, 3))
    q[:, :3] += shift  # the residual the model would write: 1 cm off the solve
    for layout in ("anchored29", "solved29"):
        enc = AnchoredEncoding(solver, layout=layout)
        v = enc.encode(q, contacts)
        bare = enc.without_correction(v)
        np.testing.assert_array_equal(bare[:, 26:29], 0.0)
        assert not np.array_equal(v[:, 26:29], bare[:, 26:29])
        joints = slice(0, 22) if layout == "solved29" else slice(4, 26)
        np.testing.assert_array_equal(bare[:, joints], v[:, joints])
        if layout == "solved29":
            np.testing.assert_array_equal(bare[:, 22:26], np.tile([1.0, 0.0, 0.0, 0.0], (6, 1)))
        back = enc.decode(bare, contacts)
        off = np.linalg.norm(back[:, :3] - q[:, :3], axis=1)
        if layout == "anchored29":  # the rotation is written, so only the residual is lost
            # (up to a point sliding over its link, which the solve cannot tell apart)
            gap = np.abs(off - np.linalg.norm(shift, axis=1))
            assert np.median(gap) < 1e-4 and gap.max() < 5e-3, gap
        d = [link_point_distance(back[i : i + 1], link, p[None], hand=hand)[0]
             for i, row in enumerate(contacts) for link, p in row]  # fmt: skip
        assert np.median(d) < 1e-3, (layout, np.median(d))


@pytest.fixture(scope="module")
def patches():
    from dexter_lm.hand.patches import LinkPatches

    return LinkPatches.build(8)


def _patch_contacts(q: np.ndarray, solver: AnchorSolver, patches, links, seed: int):
    """Contacts exactly at patch centres of the given links, and those patches."""
    rng = np.random.default_rng(seed)
    frames = solver.link_frames(q[:, 7:])
    R = quat_to_matrix(q[:, 3:7]).reshape(-1, 3, 3)
    contacts, labels = [], []
    for n in range(len(q)):
        row, lab = [], []
        for link in links:
            li = CONTACT_LINKS.index(link)
            k = int(rng.integers(patches.count))
            T = frames[n, li]
            palm = T[:3, :3] @ patches.centres[li, k] + T[:3, 3]
            row.append((link, R[n] @ palm + q[n, :3]))
            lab.append(k)
        contacts.append(row)
        labels.append(lab)
    return contacts, labels


def test_link_patches_are_deterministic_cells_of_each_links_surface(patches):
    from dexter_lm.hand.patches import LinkPatches
    from dexter_lm.hand.surface import HandSurface

    assert patches.centres.shape == (len(CONTACT_LINKS), 8, 3)
    np.testing.assert_array_equal(LinkPatches.build(8).centres, patches.centres)
    back = LinkPatches.from_dict(patches.to_dict())
    np.testing.assert_allclose(back.centres, patches.centres, atol=1e-7)
    # every centre labels as its own patch, and each cell holds part of the link's surface
    surface = HandSurface.sample(points_per_link=256, seed=1)
    for li, link in enumerate(CONTACT_LINKS):
        np.testing.assert_array_equal(patches.label(li, patches.centres[li]), np.arange(8))
        counts = np.bincount(patches.label(li, surface.points_local[link]), minlength=8)
        assert counts.min() > 0, (link, counts)
    with pytest.raises(ValueError, match="expected shape"):
        LinkPatches(np.zeros((3, 8, 3)))
    with pytest.raises(ValueError, match="another list of hand links"):
        LinkPatches.from_dict({"links": ["rh_palm"], "centres": patches.to_dict()["centres"]})


def test_patch_solve_recovers_the_pose_where_points_alone_leave_a_turn(solver, hand, patches):
    """Contacts at patch centres: the grasp's own patches are read back, and the point-to-point
    fit puts the hand at its own pose with no correction at all, where the touch solve from the
    same points leaves a turn."""
    q = _poses(8, 31, hand)
    R = quat_to_matrix(q[:, 3:7]).reshape(-1, 3, 3)
    q[:, :3] = -np.einsum("nij,nj->ni", R, solver.middle(solver.link_frames(q[:, 7:])))
    contacts, labels = _patch_contacts(q, solver, patches, LINKS, 32)
    enc = AnchoredEncoding(solver, layout="solved29", patches=patches)
    assert enc.patch_labels(q, contacts) == labels
    v = enc.encode(q, contacts)  # the grasps' own patches
    np.testing.assert_allclose(v, enc.encode(q, contacts, labels))
    bare = enc.decode(enc.without_correction(v), contacts, labels)
    angle = np.degrees(np.arccos(np.clip(np.abs(np.einsum("ni,ni->n", bare[:, 3:7], q[:, 3:7])),
                                         0, 1)) * 2)  # fmt: skip
    assert angle.max() < 0.5, angle
    # the rotation's weak middle prior leaves it a hair off, the position follows it
    assert np.linalg.norm(bare[:, :3] - q[:, :3], axis=1).max() < 2e-3
    back = enc.decode(v, contacts, labels)  # with the written correction: exact
    np.testing.assert_allclose(back[:, :3], q[:, :3], atol=1e-9)
    touch = AnchoredEncoding(solver, layout="solved29")
    plain = touch.decode(touch.without_correction(touch.encode(q, contacts)), contacts)
    turn = np.degrees(2 * np.arccos(np.clip(np.abs(np.einsum("ni,ni->n", plain[:, 3:7],
                                                               q[:, 3:7])), 0, 1)))  # fmt: skip
    assert np.median(turn) > 5 * max(np.median(angle), 0.1), (turn, angle)
    # bad input: patches the encoding has no use for, or missing where it needs them
    with pytest.raises(ValueError, match="need the solved29 layout"):
        AnchoredEncoding(solver, layout="anchored29", patches=patches)
    with pytest.raises(ValueError, match="has no contact patches"):
        touch.decode(v, contacts, labels)
    with pytest.raises(ValueError, match="needs each row's"):
        enc.decode(v, contacts)
    wrong = [row[:-1] + [None] for row in labels]
    with pytest.raises(ValueError, match="has a point but no patch"):
        enc.decode(v, contacts, wrong)


def _stray_first_contact(solver, hand, patches, links, seed: int):
    """8 poses with their grasp middle at the origin and contacts at patch centres of
    ``links``, the first contact of each moved 3 cm off its patch (as a sampled answer's may
    be): the poses, contacts, patch labels, and the fit's anchors, target points and frames."""
    q = _poses(8, seed, hand)
    R = quat_to_matrix(q[:, 3:7]).reshape(-1, 3, 3)
    q[:, :3] = -np.einsum("nij,nj->ni", R, solver.middle(solver.link_frames(q[:, 7:])))
    contacts, labels = _patch_contacts(q, solver, patches, links, seed + 1)
    rng = np.random.default_rng(seed + 2)
    for row in contacts:
        link, p = row[0]
        d = rng.normal(size=3)
        row[0] = (link, p + 0.03 * d / np.linalg.norm(d))
    anchors = [[(CONTACT_LINKS.index(lk), p) for lk, p in row] for row in contacts]
    targets = [list(patches.local([li for li, _ in a], lab)) for a, lab in zip(anchors, labels)]
    return q, contacts, labels, anchors, targets, solver.link_frames(q[:, 7:])


def test_patch_fit_gives_way_to_a_contact_the_others_disagree_with(solver, hand, patches):
    """One of six contacts spread over the hand written 3 cm off its patch (as a sampled
    answer may be): the reweighted fit keeps the hand near the five that agree, where least
    squares shifts and turns the whole hand towards the stray one."""
    import dexter_lm.hand.anchor as anchor

    spread = ["rh_thdistal", "rh_ffdistal", "rh_mfdistal", "rh_rfdistal", "rh_lfdistal", "rh_palm"]
    q, contacts, labels, anchors, targets, frames = _stray_first_contact(
        solver, hand, patches, spread, 41
    )

    def errors(fit_rounds: int):
        anchor.FIT_ROUNDS = fit_rounds
        try:
            R = solver.fit_points(q[:, 7:], anchors, targets, frames)
            t = solver.fit_translation(q[:, 3:7], q[:, 7:], anchors, targets, frames)
        finally:
            anchor.FIT_ROUNDS = rounds
        Rq = quat_to_matrix(q[:, 3:7]).reshape(-1, 3, 3)
        cos = (np.einsum("nij,nij->n", R, Rq) - 1) / 2
        return np.degrees(np.arccos(np.clip(cos, -1, 1))), np.linalg.norm(t - q[:, :3], axis=1)

    rounds = anchor.FIT_ROUNDS
    angle, shift = errors(rounds)
    plain_angle, plain_shift = errors(0)  # no reweighting: plain least squares
    # the stray contact keeps a small weight (Cauchy, not a cut), so a little of its pull stays
    assert np.median(shift) < 1e-3 and np.median(angle) < 3.0, (shift, angle)
    assert np.median(plain_shift) > 2 * np.median(shift), (plain_shift, shift)
    assert np.median(plain_angle) > 2 * np.median(angle), (plain_angle, angle)


def test_a_pinned_contact_keeps_its_pull_in_the_patch_fit(solver, hand, patches):
    """A steering contact the user gave, 3 cm off where the model's other contacts put the
    hand: pinned, the fit brings its link's patch onto it; unpinned, it gives way to the
    others. Through AnchoredEncoding the pins change only the pinned rows' decoding, and the
    cache keeps the two apart."""
    spread = ["rh_thdistal", "rh_ffdistal", "rh_mfdistal", "rh_rfdistal", "rh_palm"]
    q, contacts, labels, anchors, targets, frames = _stray_first_contact(
        solver, hand, patches, spread, 51
    )

    def stray_gap(fixed):
        R = solver.fit_points(q[:, 7:], anchors, targets, frames, fixed)
        quat = matrix_to_quat(R).reshape(-1, 4)
        t = solver.fit_translation(quat, q[:, 7:], anchors, targets, frames, fixed)
        gaps = []
        for r, (a, ts) in enumerate(zip(anchors, targets)):
            point = solver._palm_points(frames[r], np.array([a[0][0]]), [ts[0]])[0]
            gaps.append(np.linalg.norm(R[r] @ point + t[r] - a[0][1]))
        return np.asarray(gaps)

    free = stray_gap(None)
    pinned = stray_gap([np.r_[True, np.zeros(len(a) - 1, bool)] for a in anchors])
    assert np.median(free) > 0.02, free  # the others win: it stays about its 3 cm off
    assert pinned.max() < 1e-3, pinned  # met, to the pin's weight against the others
    with pytest.raises(ValueError, match="marks 1 contacts"):
        solver.fit_points(q[:, 7:], anchors, targets, frames, [np.ones(1, bool)] * len(q))

    enc = AnchoredEncoding(solver, layout="solved29", patches=patches)
    v = enc.without_correction(enc.encode(q, contacts, labels))
    before = enc.decode(v, contacts, labels)
    flags = [[True]] + [[]] * (len(q) - 1)  # row 0's first contact only
    pinned_rows = enc.decode(v, contacts, labels, flags)
    assert not np.allclose(pinned_rows[0], before[0])
    np.testing.assert_allclose(pinned_rows[1:], before[1:])
    np.testing.assert_allclose(enc.decode(v, contacts, labels), before)  # not the cached pin
