"""The contact pointer: its state machine, its mixture, decoding with a cache, save/load."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from test_model import N_VIS, PAD_ID, VOCAB, tiny_config

from dexter_lm.modeling import DexterForGraspGeneration
from dexter_lm.modeling.contact_pointer import pointer_state, written_contacts

LINKS = list(range(20, 26))
POS = list(range(30, 46))  # 16 bins over [-0.1, 0.1] per axis: 12.5 mm each
LO, HI = [-0.1, -0.1, -0.1], [0.1, 0.1, 0.1]


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def pointer_model(
    seed: int = 0, sigma: float = 0.005, relative: bool = False
) -> DexterForGraspGeneration:
    config = tiny_config(
        pointer_pos_bin_ids=POS, pointer_link_ids=LINKS, pointer_bin_lo=LO, pointer_bin_hi=HI,
        pointer_sigma=sigma, pointer_dim=16, pointer_relative=relative,
    )  # fmt: skip
    torch.manual_seed(seed)
    return DexterForGraspGeneration(config).eval()


def sequence(tail: list[int]) -> torch.Tensor:
    return torch.tensor([[1, 2] + [PAD_ID] * N_VIS + [3] + tail])


def two_clusters(n: int = 100) -> torch.Tensor:
    """Points at x = -0.05 (y = +0.06) and x = +0.05 (y = -0.06), z = 0, 1 mm of spread."""
    g = torch.Generator().manual_seed(0)
    a = torch.tensor([-0.05, 0.06, 0.0]) + 0.001 * torch.randn(n, 3, generator=g)
    b = torch.tensor([0.05, -0.06, 0.0]) + 0.001 * torch.randn(n, 3, generator=g)
    return torch.cat([a, b])[None]


def test_pointer_state_follows_the_grammar():
    lookup = torch.full((VOCAB,), -1, dtype=torch.long)
    lookup[torch.tensor(POS)] = torch.arange(len(POS))
    is_link = torch.zeros(VOCAB, dtype=torch.bool)
    is_link[torch.tensor(LINKS)] = True
    # text, link, x=3, y=4, z=5, link (no position), link, x=7, ... , a bin outside a contact
    ids = torch.tensor([[7, 20, 33, 34, 35, 21, 22, 37, 38, 39, 36]])
    st = pointer_state(ids, lookup, is_link)[0].tolist()
    assert st == [
        [-1, -1, -1],  # text: no position next
        [0, -1, -1],  # after a link: x
        [1, 3, -1],  # after x: y, with x's bin
        [2, 3, 4],  # after y: z, with x's and y's bins
        [-1, -1, -1],  # after z: no position
        [0, -1, -1],
        [0, -1, -1],
        [1, 7, -1],
        [2, 7, 8],
        [-1, -1, -1],
        [-1, -1, -1],  # a bin token without a link before it (action bins share nothing)
    ]


def test_mixture_is_a_distribution_at_position_rows_only():
    model = pointer_model()
    ids = sequence([20, 33, 34, 35, 50, 51])
    with torch.no_grad():
        logits = model(input_ids=ids, points=two_clusters()).logits[0]
    lse = torch.logsumexp(logits.double(), dim=-1)
    rows = [9, 10, 11]  # after the link, after x, after y
    assert torch.allclose(lse[rows], torch.zeros(3, dtype=torch.float64), atol=1e-5)
    others = [r for r in range(ids.shape[1]) if r not in rows]
    assert (lse[others].abs() > 1e-3).all()  # raw logits there, not log-probabilities


def test_copy_puts_mass_on_the_cloud_and_keeps_a_contact_on_one_point():
    model = pointer_model()
    model.pointer.gate_offset = -30.0  # the copy alone
    pos = torch.tensor(POS)
    centres = model.pointer.centres
    with torch.no_grad():
        x_row = model(input_ids=sequence([20]), points=two_clusters()).logits[0, -1]
        px = x_row[pos].softmax(-1)
        # bins 5 sigma or more from both clusters (quantised) (x in [-0.02, 0.02]) get nothing
        far = (centres[0] > -0.02) & (centres[0] < 0.02)
        assert float(px[far].sum()) < 1e-4
        assert float(px.sum()) == pytest.approx(1.0, abs=1e-4)
        # x written at the first cluster: y follows that cluster's points (+0.06), not the other's
        bin_a = int((centres[0] - (-0.05)).abs().argmin())
        y_row = model(input_ids=sequence([20, POS[bin_a]]), points=two_clusters()).logits[0, -1]
        py = y_row[pos].softmax(-1)
        assert float(py[centres[1] > 0].sum()) > 0.99


@pytest.mark.parametrize("relative", [False, True])
def test_cached_decoding_matches_the_full_forward(relative):
    model = pointer_model(seed=1, relative=relative)
    if relative:  # weights that make the distances to earlier contacts count
        torch.nn.init.normal_(model.pointer.rel.weight, std=3.0)
    pts = two_clusters()
    tail = [20, 33, 34, 35, 21, 40, 41, 42, 50]
    full_ids = sequence(tail)
    with torch.no_grad():
        full = model(input_ids=full_ids, points=pts).logits[0]
        n0 = full_ids.shape[1] - len(tail)
        out = model(input_ids=full_ids[:, :n0], points=pts, use_cache=True)
        cache, memory = out.cache, out.pointer_memory
        assert torch.allclose(out.logits[0], full[:n0], atol=1e-5)
        for t in range(n0, full_ids.shape[1]):
            window = full_ids[:, : t + 1]
            extra = {"pointer_contacts": model.pointer.contacts(window, 1)} if relative else {}
            step = model(
                input_ids=full_ids[:, t : t + 1], cache=cache, use_cache=True,
                pointer_memory=memory, pointer_state=model.pointer.state(window)[:, -1:], **extra,
            ).logits[0, -1]  # fmt: skip
            assert torch.allclose(step, full[t], atol=1e-4), t
        with pytest.raises(ValueError, match="pointer_state"):
            model(input_ids=full_ids[:, -1:], cache=cache, use_cache=True, pointer_memory=memory)


def test_written_contacts_and_what_each_row_sees():
    model = pointer_model(relative=True)
    # text, (link, 3 bins), link alone, (link, 3 bins), text
    ids = torch.tensor([[7, 20, 33, 34, 35, 21, 22, 37, 38, 39, 50]])
    xyz, mask = model.pointer.contacts(ids, ids.shape[1])
    c = model.pointer.centres
    assert torch.allclose(xyz[0, 0], torch.stack([c[0, 3], c[1, 4], c[2, 5]]))
    assert torch.allclose(xyz[0, 1], torch.stack([c[0, 7], c[1, 8], c[2, 9]]))
    # a contact counts from the row of its last bin on
    assert mask[0, :, 0].tolist() == [False] * 4 + [True] * 7
    assert mask[0, :, 1].tolist() == [False] * 9 + [True] * 2
    # the relative score moves the copy: two different earlier contacts, two distributions
    torch.nn.init.normal_(model.pointer.rel.weight, std=3.0)
    pts = two_clusters()
    with torch.no_grad():
        near_a = model(input_ids=sequence([20, 32, 36, 38, 21]), points=pts).logits[0, -1]
        near_b = model(input_ids=sequence([20, 40, 30, 38, 21]), points=pts).logits[0, -1]
    assert not torch.allclose(near_a, near_b, atol=1e-3)


def test_the_contact_tracker_sees_what_a_rescan_sees_at_every_step():
    # decoding keeps the written contacts up to date token by token; at each step it must
    # give what scanning the whole sequence gives, rows of a batch apart, a prompt's own
    # contacts (a retrieved grasp) included
    model = pointer_model(relative=True)
    ptr = model.pointer
    rows = torch.tensor([
        [7, 20, 33, 34, 35, 21, 22, 37, 38, 39, 50, 20, 31, 32],
        [20, 33, 21, 34, 35, 36, 22, 23, 40, 41, 42, 7, 21, 30],
    ])  # fmt: skip
    start = 5
    tracker = ptr.tracker(rows[:, :start])
    for t in range(start, rows.shape[1] + 1):
        window = rows[:, :t]
        got = ptr.contacts(window, 1, tracker)
        want = ptr.contacts(window, 1)
        assert all(torch.equal(g, w) for g, w in zip(got, want, strict=True)), t
        assert torch.equal(tracker.written()[1], written_contacts(window, ptr.pos_lookup,
                                                                  ptr.is_link)[1])  # fmt: skip
        if t < rows.shape[1]:
            tracker.step(rows[:, t])
    assert [len(f) for f in tracker.found] == [2, 2]
    with pytest.raises(ValueError, match="tracker"):
        ptr.contacts(rows[:, :3], 1, tracker)


def test_the_loss_skips_the_copy_only_where_no_label_counts():
    # training mixes the copy in only at rows whose next label counts; a retrieved example's
    # contacts in the prompt (no labels) then cost nothing, and the loss and its gradient are
    # those of the full mixture
    model = pointer_model(seed=2, relative=True)
    torch.nn.init.normal_(model.pointer.rel.weight, std=3.0)
    pts = two_clusters()
    ids = sequence([20, 33, 34, 35, 21, 40, 41, 42, 50, 22, 36, 37, 38, 23, 44, 30, 31])
    labels = ids.clone()
    labels[:, : ids.shape[1] - 8] = -100  # the answer is the last 8 tokens
    out = model(input_ids=ids, points=pts, labels=labels)
    full = model(input_ids=ids, points=pts).logits
    want = torch.nn.functional.cross_entropy(
        full[:, :-1].float().reshape(-1, full.shape[-1]), labels[:, 1:].reshape(-1),
        ignore_index=-100,
    )  # fmt: skip
    assert torch.allclose(out.loss, want, atol=1e-6)
    g_skip = torch.autograd.grad(out.loss, model.pointer.rel.weight)[0]
    g_full = torch.autograd.grad(want, model.pointer.rel.weight)[0]
    assert torch.allclose(g_skip, g_full, atol=1e-6) and g_full.abs().sum() > 0
    # the rows before the answer are the LM's own there, the answer's rows the mixture
    n0 = ids.shape[1] - 9
    assert torch.allclose(out.logits[:, n0:], full[:, n0:], atol=1e-6)
    assert not torch.allclose(out.logits[:, :n0], full[:, :n0], atol=1e-3)


def _relative_score_per_row(ptr, h, p, contacts, b_idx, t_idx):
    # the relative score as its definition reads: every row's features from every contact
    # it has seen, summed, dotted with the row's weights
    xyz, mask = contacts
    c = xyz[b_idx].float()
    seen = mask[b_idx, t_idx].float()
    feats = torch.zeros(*p.shape[:2], len(ptr.rbf_mu))
    for j in range(c.shape[1]):
        d = (p - c[:, j, None]).norm(dim=-1)
        rbf = torch.exp(-0.5 * ((d[..., None] - ptr.rbf_mu) / ptr.rbf_width) ** 2)
        feats = feats + seen[:, j, None, None] * rbf
    return torch.einsum("mpr,mr->mp", feats, ptr.rel(h))


def test_the_relative_score_per_sequence_is_the_score_per_row():
    model = pointer_model(seed=3, relative=True)
    ptr = model.pointer
    torch.nn.init.normal_(ptr.rel.weight, std=3.0)
    g = torch.Generator().manual_seed(0)
    ids = torch.tensor([
        [7, 20, 33, 34, 35, 21, 40, 41, 42, 22, 36, 37, 38, 23, 44],
        [20, 30, 31, 32, 7, 21, 45, 44, 43, 50, 22, 39, 38, 37, 24],
        [7, 7, 7, 7, 7, 7, 7, 7, 7, 7, 7, 7, 7, 20, 33],
    ])  # fmt: skip
    contacts = ptr.contacts(ids, ids.shape[1])
    b_idx = torch.arange(3).repeat_interleave(ids.shape[1])
    t_idx = torch.arange(ids.shape[1]).repeat(3)
    pts = 0.1 * torch.randn(3, 50, 3, generator=g)
    h = torch.randn(len(b_idx), 32, generator=g)
    got = ptr._relative_score(h, pts[b_idx], contacts, b_idx, t_idx)
    want = _relative_score_per_row(ptr, h, pts[b_idx], contacts, b_idx, t_idx)
    assert torch.allclose(got, want, atol=1e-5)
    assert want.abs().max() > 0.1  # the contacts do move the scores
    assert torch.all(got[b_idx == 2] == 0)  # a row that has seen no contact scores nothing


def test_gradient_reaches_the_pointer():
    model = pointer_model().train()
    ids = sequence([20, 33, 34, 35])
    logits = model(input_ids=ids, points=two_clusters()).logits
    loss = torch.nn.functional.cross_entropy(logits[0, 8:11], ids[0, 9:12])
    loss.backward()
    for p in (
        model.pointer.query.weight,
        model.pointer.key_pos[0].weight,
        model.pointer.gate.weight,
    ):
        assert p.grad is not None and float(p.grad.abs().sum()) > 0


def test_save_load_gives_identical_logits(tmp_path):
    model = pointer_model(seed=2)
    ids = sequence([20, 33, 34, 35])
    with torch.no_grad():
        before = model(input_ids=ids, points=two_clusters()).logits
    model.save_pretrained(tmp_path)
    loaded = DexterForGraspGeneration.from_pretrained(tmp_path).eval()
    with torch.no_grad():
        after = loaded(input_ids=ids, points=two_clusters()).logits
    assert torch.equal(before, after)


def test_pointer_needs_points():
    model = pointer_model()
    with pytest.raises(ValueError, match="reads the points"):
        model(input_ids=sequence([20]), visual_features=torch.zeros(1, N_VIS, 32))


def test_trained_pointer_model_writes_contacts_on_the_cloud(tmp_path):
    """Through training, saving and sampling: the bins' range is the processor's centred
    frame, so the copied contacts land on the object's points (the gate starts on the copy)."""
    from dexter_lm.generation.loading import load_model
    from dexter_lm.generation.predict import predict_grasps
    from dexter_lm.training.data import load_objects
    from dexter_lm.training.synthetic import make_synthetic_dataset, tiny_run_config
    from dexter_lm.training.trainer import train

    data = make_synthetic_dataset(tmp_path / "data", 2, 6, 200, seed=4)
    cfg = tiny_run_config(train__steps=4, train__save_every=4, model__contact_pointer=True)
    train(cfg, data, tmp_path / "run", progress=False)
    model, processor, _ = load_model(tmp_path / "run")
    assert model.pointer is not None
    objects = load_objects(data)
    oid = sorted(objects.points)[0]
    cloud = objects.points[oid]
    pred = predict_grasps(model, processor, cloud, "grasp it", num_samples=6, seed=0)
    assert pred.stats["parsed"] == 6
    written = np.array([xyz for row in pred.contacts for _, xyz in row if xyz is not None])
    assert len(written) > 0
    gaps = np.linalg.norm(written[:, None] - cloud[None], axis=-1).min(axis=1)
    assert float(np.median(gaps)) < 0.006  # 3.6 mm; without the pointer 12.7 mm


def test_pointer_config_without_contacts_builds_no_pointer(tmp_path):
    """The w/o-ER ablation of a pointer (and contact-patch) config: no contact section, so
    nothing to point at and no patches to name."""
    from dexter_lm.generation.loading import load_model
    from dexter_lm.training.synthetic import make_synthetic_dataset, tiny_run_config
    from dexter_lm.training.trainer import train

    data = make_synthetic_dataset(tmp_path / "data", 2, 4, 200, seed=5)
    cfg = tiny_run_config(
        train__steps=2, train__save_every=2, model__contact_pointer=True,
        model__pointer_relative=True, data__with_contacts=False, model__contact_patches=8,
        model__action_layout="solved29",
    )  # fmt: skip
    train(cfg, data, tmp_path / "run", progress=False)
    model, processor, _ = load_model(tmp_path / "run")
    assert model.pointer is None and not processor.with_contacts
    assert processor.patches is None and processor.grasp_tokenizer.contact_patches == 0
