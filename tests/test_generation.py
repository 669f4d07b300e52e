"""Grammar-constrained, steerable, batched generation (on untrained tiny models)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dexter_lm.generation import GraspGrammar, GraspGrammarLogitsProcessor, predict_grasps
from dexter_lm.training.synthetic import make_synthetic_dataset, tiny_model_and_processor

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    return make_synthetic_dataset(tmp_path_factory.mktemp("data"), 3, 6, 300, seed=2)


@pytest.fixture(scope="module")
def tiny(data_dir):
    return tiny_model_and_processor(data_dir, seed=0)


@pytest.fixture(scope="module")
def cloud(data_dir):
    from dexter_lm.training.data import load_objects

    objects = load_objects(data_dir)
    oid = sorted(objects.points)[0]
    return objects.points[oid].astype(np.float64)


def grammar(processor, batch=1, **kw):
    return GraspGrammar(
        processor.ids, processor.vocab_size, processor.grasp_tokenizer.action_dim, batch, **kw
    )


def test_untrained_model_always_parses(tiny, cloud):
    model, processor = tiny
    # a hot temperature stresses the grammar: the raw model would emit garbage
    pred = predict_grasps(model, processor, cloud, "lift the box", num_samples=48, temperature=2.0)
    assert pred.stats == {"sampled": 48, "parsed": 48, "failed_to_parse": 0}
    assert pred.grasps.qpos.shape == (48, 29)
    assert np.all(np.isfinite(pred.grasps.qpos))
    for contacts in pred.contacts:
        links = [link for link, _ in contacts]
        assert 1 <= len(links) == len(set(links))
        assert all(xyz is not None for _, xyz in contacts)


def test_unconstrained_untrained_model_does_not_parse(tiny, cloud):
    model, processor = tiny
    pred = predict_grasps(
        model, processor, cloud, "lift", num_samples=8, constrained=False, max_new_tokens=40
    )
    assert pred.stats["failed_to_parse"] == 8  # proves the grammar is what makes it parse


def test_grasps_are_in_the_object_frame(tiny, cloud):
    model, processor = tiny
    shift = np.array([0.3, -0.2, 0.1])
    a = predict_grasps(model, processor, cloud, "hold", num_samples=6, seed=3)
    b = predict_grasps(model, processor, cloud + shift, "hold", num_samples=6, seed=3)
    # same centred input → same tokens; the shift comes back on palm and contact positions
    assert a.token_ids == b.token_ids
    np.testing.assert_allclose(
        b.grasps.translation - a.grasps.translation, shift[None].repeat(6, 0)
    )
    np.testing.assert_allclose(b.grasps.qpos[:, 3:], a.grasps.qpos[:, 3:])
    np.testing.assert_allclose(b.contacts[0][0][1] - a.contacts[0][0][1], shift)


def test_seeded_sampling_is_reproducible_and_batch_size_independent(tiny, cloud):
    model, processor = tiny
    a = predict_grasps(model, processor, cloud, "grip", num_samples=5, seed=7, temperature=0)
    b = predict_grasps(model, processor, cloud, "grip", num_samples=5, seed=7, temperature=0,
                       batch_size=2)  # fmt: skip
    assert a.token_ids == b.token_ids  # greedy: identical rows regardless of batching
    assert len({tuple(t) for t in a.token_ids}) == 1
    c = predict_grasps(model, processor, cloud, "grip", num_samples=5, seed=7)
    d = predict_grasps(model, processor, cloud, "grip", num_samples=5, seed=7)
    assert c.token_ids == d.token_ids


def test_steering_forces_contacts_first(tiny, cloud):
    model, processor = tiny
    centre = cloud.mean(0)
    gt = processor.grasp_tokenizer
    target = centre + (gt.stats.contact_min + gt.stats.contact_max) / 2 + 0.001
    steer = [("rh_thdistal", target), "rh_ffdistal"]
    pred = predict_grasps(model, processor, cloud, "pinch", contacts=steer, num_samples=6)
    assert pred.stats["parsed"] == 6
    half = gt.position_bin_width() / 2 + 1e-9
    for contacts in pred.contacts:
        assert [link for link, _ in contacts[:2]] == ["rh_thdistal", "rh_ffdistal"]
        assert np.all(np.abs(contacts[0][1] - target) <= half)
        assert contacts[1][1] is not None  # a link-only request gets a predicted position
        assert "rh_thdistal" not in [link for link, _ in contacts[2:]]


def test_steering_string_form_and_errors(tiny, cloud):
    model, processor = tiny
    c = cloud.mean(0)
    pred = predict_grasps(
        model, processor, cloud, "x", contacts=[f"rh_palm@{c[0]},{c[1]},{c[2]}"], num_samples=2
    )
    assert all(cs[0][0] == "rh_palm" for cs in pred.contacts)
    with pytest.raises(ValueError, match="outside the model's contact range"):
        predict_grasps(model, processor, cloud, "x", contacts=["rh_palm@5,0,0"], num_samples=1)
    with pytest.raises(ValueError, match="unknown hand link"):
        predict_grasps(model, processor, cloud, "x", contacts=["rh_nose"], num_samples=1)
    with pytest.raises(ValueError, match="twice"):
        predict_grasps(model, processor, cloud, "x", contacts=["rh_palm", "rh_palm"])
    with pytest.raises(ValueError, match="position"):
        predict_grasps(model, processor, cloud, "x", contacts=["rh_palm@1,2"])
    with pytest.raises(ValueError, match="num_samples"):
        predict_grasps(model, processor, cloud, "x", num_samples=0)


def test_grammar_rules(tiny):
    _, p = tiny
    ids, d = p.ids, p.grasp_tokenizer.action_dim
    g = grammar(p)
    assert g.allowed()[0].nonzero()[:, 0].tolist() == [ids.contact_start]
    g.force([ids.contact_start])
    assert not g.allowed()[0, ids.contact_end]  # at least one contact
    g.force([ids.links[3]])
    allowed = g.allowed()[0]
    assert allowed[list(ids.pos_bins)].all() and allowed.sum() == len(ids.pos_bins)
    g.force([ids.pos_bins[0]] * 3)
    assert not g.allowed()[0, ids.links[3]]  # no repeated link
    assert g.allowed()[0, ids.contact_end]
    with pytest.raises(ValueError, match="not allowed"):
        g.force([ids.links[3]])
    g = grammar(p)
    g.force([ids.contact_start, ids.links[0], *ids.pos_bins[:3], ids.contact_end])
    g.force([ids.action_start] + [ids.action_bins[5]] * d)
    assert g.allowed()[0].nonzero()[:, 0].tolist() == [ids.action_end]
    g.force([ids.action_end, ids.im_end])
    assert bool(g.done.all())


def test_grammar_actions_first(tiny):
    """The actions-first order: the action block, then the contact block, then the end."""
    _, p = tiny
    ids, d = p.ids, p.grasp_tokenizer.action_dim
    g = grammar(p, actions_first=True)
    assert g.allowed()[0].nonzero()[:, 0].tolist() == [ids.action_start]
    g.force([ids.action_start] + [ids.action_bins[5]] * d)
    assert bool(g.actions_done.all()) and not bool(g.rest_forced.all())
    g.force([ids.action_end])
    assert g.allowed()[0].nonzero()[:, 0].tolist() == [ids.contact_start]
    g.force([ids.contact_start, ids.links[0], *ids.pos_bins[:3]])
    assert g.allowed()[0, ids.contact_end] and not g.allowed()[0, ids.action_start]
    g.force([ids.contact_end])
    assert bool(g.rest_forced.all()) and g.forced_rest == [ids.im_end]
    g.force([ids.im_end])
    assert bool(g.done.all())
    # without contacts there is no contact block to put second: the plain action answer
    w = grammar(p, with_contacts=False, actions_first=True)
    w.force([ids.action_start] + [ids.action_bins[5]] * d + [ids.action_end])
    assert w.allowed()[0].nonzero()[:, 0].tolist() == [ids.im_end]


def test_max_contacts_caps_the_contact_section(tiny, cloud):
    model, processor = tiny
    pred = predict_grasps(
        model, processor, cloud, "x", num_samples=8, temperature=2.0, max_contacts=2
    )
    assert pred.stats["parsed"] == 8
    assert all(1 <= len(c) <= 2 for c in pred.contacts)


def test_grammar_without_contacts_and_link_only(tiny):
    _, p = tiny
    ids = p.ids
    g = grammar(p, with_contacts=False)
    assert g.allowed()[0].nonzero()[:, 0].tolist() == [ids.action_start]
    g = grammar(p, require_positions=False)
    g.force([ids.contact_start, ids.links[1]])
    a = g.allowed()[0]
    assert a[ids.links[2]] and a[ids.contact_end] and a[ids.pos_bins[7]] and not a[ids.links[1]]


def test_hf_generate_with_grammar_processor(tiny, cloud):
    model, processor = tiny
    pts, _ = processor.prepare_points(cloud)
    prompt = torch.tensor([processor.prompt_ids("hold")])
    g = grammar(processor)
    out = model.generate(
        input_ids=prompt,
        points=torch.from_numpy(pts)[None],
        logits_processor=[GraspGrammarLogitsProcessor(g, prompt.shape[1])],
        do_sample=True,
        max_new_tokens=120,
        eos_token_id=processor.ids.im_end,
        pad_token_id=processor.ids.pad,
    )
    answer = out[0, prompt.shape[1] :].tolist()
    decoded = processor.decode(answer)
    assert decoded.action.shape == (29,)


def test_sampling_threads_auto_and_restored(tiny, cloud):
    from dexter_lm.threads import auto_threads, torch_threads

    model, processor = tiny
    assert auto_threads(model) == 1  # a tiny CPU model decodes on one thread
    before = torch.get_num_threads()
    with torch_threads(2):
        assert torch.get_num_threads() == 2
        a = predict_grasps(model, processor, cloud, "hold", num_samples=4, seed=5)
        assert torch.get_num_threads() == 2  # the caller's count is restored
        b = predict_grasps(model, processor, cloud, "hold", num_samples=4, seed=5, num_threads=0)
    assert torch.get_num_threads() == before
    assert a.token_ids == b.token_ids  # thread count does not change what is sampled
    with pytest.raises(ValueError, match="threads"):
        with torch_threads(-1):
            pass


@pytest.fixture(scope="module")
def patched(data_dir):
    return tiny_model_and_processor(
        data_dir, seed=0, model__action_layout="solved29", model__contact_patches=8,
        model__contact_pointer=True, model__pointer_relative=True, data__position_dropout=0.0,
    )  # fmt: skip


def test_grammar_with_contact_patches_puts_one_after_each_position(patched):
    _, p = patched
    ids = p.ids
    assert len(ids.patches) == 8
    g = grammar(p)
    g.force([ids.contact_start, ids.links[3], *ids.pos_bins[:3]])
    allowed = g.allowed()[0]
    assert allowed[list(ids.patches)].all() and allowed.sum() == 8
    g.force([ids.patches[5]])
    assert g.allowed()[0, ids.contact_end] and g.allowed()[0, ids.links[4]]
    assert not g.allowed()[0, list(ids.patches)].any()
    with pytest.raises(ValueError, match="not allowed"):
        g.force([ids.patches[0]])


def test_a_model_with_contact_patches_samples_them_steered_or_not(patched, cloud):
    """Every written contact carries a patch the model chose, steered contacts too, and the
    sampled grasp decodes through the patch fit, a steering point pinned."""
    model, p = patched
    pred = predict_grasps(model, p, cloud, "grasp it", num_samples=4, seed=0)
    assert pred.stats["parsed"] == 4
    for ids in pred.token_ids:
        g = p.decode(ids)
        assert len(g.patches) == len(g.contacts)
        assert all(0 <= k < 8 for k in g.patches)
    at = cloud[np.argmax(cloud[:, 2])]
    steered = predict_grasps(model, p, cloud, "grasp it", contacts=[("rh_thdistal", at),
                             "rh_ffdistal"], num_samples=3, seed=1)  # fmt: skip
    assert steered.stats["parsed"] == 3
    for row, ids in zip(steered.contacts, steered.token_ids):
        assert row[0][0] == "rh_thdistal" and row[1][0] == "rh_ffdistal"
        assert np.linalg.norm(row[0][1] - at) < 0.01  # the steered point, to a bin
        assert all(k is not None for k in p.decode(ids).patches)
    assert np.isfinite(steered.grasps.qpos).all()
    # the steered point (given) is pinned in the patch fit, the link-only one (the model's) not
    for j, ids in enumerate(steered.token_ids):
        pinned = p.decode(ids, steered.centre, [True, False]).action
        np.testing.assert_allclose(steered.actions[j], pinned)
        assert not np.allclose(pinned, p.decode(ids, steered.centre).action)


def test_contact_patches_travel_with_the_processor(patched, tmp_path):
    from dexter_lm.modeling.processing_dexter import PATCHES_NAME, DexterProcessor

    _, p = patched
    p.save_pretrained(tmp_path / "proc")
    back = DexterProcessor.from_pretrained(tmp_path / "proc")
    assert back.grasp_tokenizer.contact_patches == 8 and back.ids.patches == p.ids.patches
    np.testing.assert_allclose(back.patches.centres, p.patches.centres, atol=1e-7)
    (tmp_path / "proc" / PATCHES_NAME).write_text("{not json")
    with pytest.raises(ValueError, match="link_patches.json"):
        DexterProcessor.from_pretrained(tmp_path / "proc")
    (tmp_path / "proc" / PATCHES_NAME).unlink()
    with pytest.raises(ValueError, match="link_patches.json"):
        DexterProcessor.from_pretrained(tmp_path / "proc")


def test_the_pipeline_passes_the_numeric_temperatures_through(tiny, cloud):
    """Left unset, the numeric tokens of an unrefined answer are its most likely bins (the
    answer is the grasp), those of a refined one are sampled like every other token, and the
    link tokens of both at the cooler defaults; given
    their own temperatures, the action bins and contact positions are decoded at them (0:
    greedy) while the links still vary; unconstrained decoding refuses them."""
    from dexter_lm.generation import GenerationOptions, GraspObject, generate_grasps

    model, processor = tiny
    kw = dict(num_samples=6, seed=3)
    obj = GraspObject(cloud)
    numeric = dict(action_temperature=0.0, position_temperature=0.0)
    assert GenerationOptions(refine=False).numeric_temperatures() == numeric
    assert GenerationOptions().numeric_temperatures() == {
        "action_temperature": None, "position_temperature": None}  # fmt: skip
    assert GenerationOptions(refine=False, action_temperature=0.5).numeric_temperatures() == {
        "action_temperature": 0.5, "position_temperature": 0.0}  # fmt: skip
    assert GenerationOptions(refine=False, constrained=False).numeric_temperatures() == {
        "action_temperature": None, "position_temperature": None}  # fmt: skip
    # a ranked refined run's unrefined twin: one sample per grasp, greedy numbers, given ones kept
    ranked = GenerationOptions(candidates=4, keep_first=True, position_temperature=0.5)
    twin = ranked.unrefined()
    assert (twin.refine, twin.candidates, twin.keep_first, twin.seed) == (False, 1, False, 0)
    assert twin.numeric_temperatures() == {"action_temperature": 0.0,
                                           "position_temperature": 0.5}  # fmt: skip
    assert GenerationOptions(refine=False).link_temperature() == 0.5
    assert GenerationOptions().link_temperature() == 0.5
    assert GenerationOptions(temperature=1.0).link_temperature() == 1.0
    assert ranked.unrefined().link_temperature() == 0.5
    default = generate_grasps(model, processor, obj, "grip", None,
                              GenerationOptions(refine=False, **kw)).raw  # fmt: skip
    plain = predict_grasps(model, processor, cloud, "grip", **kw)
    greedy = predict_grasps(model, processor, cloud, "grip", temperature=0.5, **numeric, **kw)
    assert default.token_ids == greedy.token_ids != plain.token_ids
    assert len({tuple(t) for t in greedy.token_ids}) > 1  # the links still vary
    hot = dict(temperature=1.0, action_temperature=1.0, position_temperature=1.0)
    sampled = generate_grasps(model, processor, obj, "grip", None,
                              GenerationOptions(refine=False, **hot, **kw)).raw  # fmt: skip
    assert sampled.token_ids == plain.token_ids
    with pytest.raises(ValueError, match="constrained=False"):
        GenerationOptions(constrained=False, action_temperature=0.0)
    GenerationOptions(constrained=False)


def test_temperature_flags_are_checked_and_follow_the_grammar():
    import argparse

    from dexter_lm.cli.sampling_args import add_temperature_arguments, temperature_options

    parser = argparse.ArgumentParser()
    add_temperature_arguments(parser)
    got = temperature_options(parser.parse_args([]))
    # left unset, the link temperature is chosen by whether the answer is refined
    assert got == {"temperature": None, "action_temperature": None, "position_temperature": None}
    got = temperature_options(parser.parse_args(["--action-temperature", "0"]))
    assert got["action_temperature"] == 0.0 and got["position_temperature"] is None
    assert temperature_options(parser.parse_args([]), constrained=False) == {
        "temperature": None, "action_temperature": None, "position_temperature": None}  # fmt: skip
    with pytest.raises(ValueError, match="--position-temperature: must be >= 0"):
        temperature_options(parser.parse_args(["--position-temperature", "-1"]))
    with pytest.raises(ValueError, match="--action-temperature: needs the grammar"):
        temperature_options(parser.parse_args(["--action-temperature", "0"]), constrained=False)


def test_ranked_groups_lead_with_the_greedy_pose_and_explore_the_rest(tiny, cloud):
    """With candidates > 1 and greedy numeric tokens, the first of each group is the greedy
    sample a one-sample run returns; the others sample every token, so the ranking sees other
    poses."""
    import trimesh

    from dexter_lm.generation import GenerationOptions, GraspObject, generate_grasps

    model, processor = tiny
    lo, hi = cloud.min(0), cloud.max(0)
    box = trimesh.creation.box(extents=hi - lo)
    box.apply_translation((lo + hi) / 2)
    obj = GraspObject(cloud, pieces=[(np.asarray(box.vertices), np.asarray(box.faces))])
    opts = GenerationOptions(num_samples=2, candidates=2, seed=5, keep_first=True,
                             action_temperature=0.0, position_temperature=0.0)  # fmt: skip
    res = generate_grasps(model, processor, obj, "grip", None, opts)
    # the links at the refined runs' default temperature, as the pipeline samples them
    greedy = predict_grasps(model, processor, cloud, "grip", num_samples=2, seed=5,
                            temperature=opts.link_temperature(), action_temperature=0,
                            position_temperature=0)  # fmt: skip
    assert len(res.raw.token_ids) == 4
    assert res.raw.token_ids[0::2] == greedy.token_ids
    assert res.raw.token_ids[1::2] != greedy.token_ids
    assert res.first.token_ids == greedy.token_ids and len(res.grasps.grasps) == 2
