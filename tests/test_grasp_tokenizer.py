"""The tokenizer spec and the grasp tokenizer: round-trips, persistence and every bad input."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from dexter_lm.hand.names import JOINTS, LINKS, menagerie_joint_name, openai_joint_name
from dexter_lm.tokenizer import DecodedGrasp, GraspTokenizer, NormalizationStats, load_spec
from dexter_lm.tokenizer.spec import spec_from_dict

SPEC = load_spec()
SPEC_FILE = Path(__file__).parents[1] / "tokenizer_spec" / "spec.yaml"
N_BINS = SPEC.n_action_bins


def _tokenizer(layout: str = "dexter29", seed: int = 0) -> GraspTokenizer:
    rng = np.random.default_rng(seed)
    dim = SPEC.layout(layout).dim
    scale = rng.uniform(0.05, 2.0, size=dim)
    actions = rng.normal(size=(400, dim)) * scale + rng.normal(size=dim)
    points = rng.uniform([-0.1, -0.05, -0.2], [0.1, 0.15, 0.05], size=(800, 3))
    return GraspTokenizer.fit(actions, points, layout)


TOK = _tokenizer()


# -- spec ---------------------------------------------------------------------------------------


def test_spec_links_agree_with_hand_names():
    assert SPEC.links == LINKS
    assert SPEC.link_tokens == [f"<{link}>" for link in LINKS]


def test_spec_layouts_agree_with_joint_names():
    pose = ["tx", "ty", "tz", "qw", "qx", "qy", "qz"]
    assert list(SPEC.layout("dexter29").fields) == pose + list(JOINTS)
    assert list(SPEC.layout("dexgys28").fields) == ["tx", "ty", "tz", "rx", "ry", "rz"] + [
        openai_joint_name(j) for j in JOINTS
    ]
    assert list(SPEC.layout("dexonomy29").fields) == pose + [
        menagerie_joint_name(j) for j in JOINTS
    ]
    # anchored: orientation and joints first, the palm-position residual (rx, ry, rz) last
    assert list(SPEC.layout("anchored29").fields) == pose[3:] + list(JOINTS) + ["rx", "ry", "rz"]
    assert {name: lay.dim for name, lay in SPEC.layouts.items()} == {
        "dexter29": 29,
        "dexgys28": 28,
        "dexonomy29": 29,
        "anchored29": 29,
        "solved29": 29,
    }


def test_spec_special_tokens_fixed_order_and_unique():
    tokens = SPEC.special_tokens()
    # version 2 added a layout only, version 3 the contact patch tokens after every older token
    assert SPEC.version == 3 and SPEC.reads == (1, 2, 3)
    assert len(tokens) == len(set(tokens)) == 3 + 3 + 4 + 23 + 256 + 256 + 32
    assert tokens[-32] == "<patch_0>" and tokens[-33] == "<action_bin_255>"
    assert tokens[:10] == [
        "<|im_start|>",
        "<|im_end|>",
        "<|endoftext|>",
        "<|vision_start|>",
        "<|vision_pad|>",
        "<|vision_end|>",
        "<|contact_start|>",
        "<|contact_end|>",
        "<|action_start|>",
        "<|action_end|>",
    ]
    assert tokens[10] == "<rh_palm>" and tokens[32] == "<rh_thdistal>"
    assert tokens[33] == "<pos_bin_0>" and tokens[288] == "<pos_bin_255>"
    assert tokens[289] == "<action_bin_0>" and tokens[-1] == "<patch_31>"
    assert SPEC.pad_token == SPEC.eos_token == "<|endoftext|>"
    assert "{instruction}" in SPEC.user_template
    assert SPEC.user_text("x").endswith("Query: x")


def test_load_spec_from_path_equals_packaged(tmp_path):
    shutil.copy(SPEC_FILE, tmp_path / "spec.yaml")
    assert load_spec(tmp_path / "spec.yaml") == SPEC
    assert load_spec(tmp_path) == SPEC  # a folder holding spec.yaml


def _spec_data() -> dict:
    return yaml.safe_load(SPEC_FILE.read_text())


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d.update(version=4), "spec.version: 4"),
        (lambda d: d["patches"].update(count=0), "spec.patches.count"),
        (lambda d: d.pop("links"), "spec.links: missing"),
        (lambda d: d["links"].append("rh_palm"), "'rh_palm' listed twice"),
        (lambda d: d["bins"]["action"].update(count=1), "spec.bins.action.count: 1"),
        (lambda d: d["bins"]["position"].update(count="256"), "spec.bins.position.count"),
        (lambda d: d["grasp"].update(action_end="action_end"), "'action_end' is not a token"),
        (lambda d: d["grasp"].update(action_end="<|contact_end|>"), "'<|contact_end|>' defined"),
        (lambda d: d["prompt"].update(user_template="Query:"), "spec.prompt.user_template"),
        (lambda d: d["layouts"]["dexter29"].update(fields=["tx", "tx"]), "duplicate field"),
    ],
)
def test_spec_bad_content(edit, message):
    data = _spec_data()
    edit(data)
    with pytest.raises(ValueError, match=message.replace("|", r"\|")):
        spec_from_dict(data)


def test_spec_bad_files(tmp_path):
    empty = tmp_path / "empty.yaml"
    empty.write_text("  \n")
    with pytest.raises(ValueError, match="empty.yaml.*file is empty"):
        load_spec(empty)
    broken = tmp_path / "broken.yaml"
    broken.write_text("version: [1\n")
    with pytest.raises(ValueError, match="broken.yaml.*invalid YAML"):
        load_spec(broken)
    with pytest.raises(ValueError, match="missing.yaml.*cannot read"):
        load_spec(tmp_path / "missing.yaml")


def test_spec_unknown_lookups():
    with pytest.raises(ValueError, match="'rh_wrist'"):
        SPEC.link_token("rh_wrist")
    with pytest.raises(ValueError, match="'dexter30'"):
        SPEC.layout("dexter30")
    with pytest.raises(ValueError, match="256 out of range 0..255"):
        SPEC.action_token(256)


# -- fitting and statistics ----------------------------------------------------------------------


def test_fit_uses_1st_and_99th_percentile_and_min_max():
    rng = np.random.default_rng(1)
    actions = rng.normal(size=(1000, 28))
    points = rng.normal(size=(500, 3))
    tok = GraspTokenizer.fit(actions, points, "dexgys28")
    np.testing.assert_array_equal(tok.stats.action_q01, np.quantile(actions, 0.01, axis=0))
    np.testing.assert_array_equal(tok.stats.action_q99, np.quantile(actions, 0.99, axis=0))
    np.testing.assert_array_equal(tok.stats.contact_min, points.min(axis=0))
    np.testing.assert_array_equal(tok.stats.contact_max, points.max(axis=0))
    assert (tok.stats.num_actions, tok.stats.num_contacts) == (1000, 500)


def test_bins_are_uniform_on_minus_one_one():
    q01, q99 = TOK.stats.action_q01, TOK.stats.action_q99
    width = (q99 - q01) / N_BINS
    # Points just inside each bin's lower edge map to that bin; the edges themselves go up.
    for k in (0, 1, 127, 128, 200, 255):
        a = q01 + (k + 1e-6) * width
        assert (TOK.actions_to_bins(a[None]) == k).all()
    assert (TOK.actions_to_bins(q01[None]) == 0).all()
    assert (TOK.actions_to_bins(q99[None]) == N_BINS - 1).all()
    just_above_centre = (q01 + q99) / 2 + 1e-6 * width  # 0 in [-1, 1] is an edge
    assert (TOK.actions_to_bins(just_above_centre[None]) == N_BINS // 2).all()
    np.testing.assert_allclose(TOK.normalize_actions(np.stack([q01, q99])), [[-1] * 29, [1] * 29])


def test_outside_quantiles_clips_to_edge_bins():
    q01, q99 = TOK.stats.action_q01, TOK.stats.action_q99
    span = q99 - q01
    bins = TOK.actions_to_bins(np.stack([q01 - 3 * span, q99 + 3 * span]))
    assert (bins[0] == 0).all() and (bins[1] == N_BINS - 1).all()
    decoded = TOK.bins_to_actions(bins)
    half = span / (2 * N_BINS)
    np.testing.assert_allclose(decoded[0], q01 + half)
    np.testing.assert_allclose(decoded[1], q99 - half)


def test_degenerate_dimension_is_widened_and_round_trips():
    rng = np.random.default_rng(2)
    actions = rng.normal(size=(50, 29))
    actions[:, 3] = 1.0  # qw of an axis-aligned dataset never varies
    points = np.zeros((4, 3))
    points[:, 0] = [0.0, 0.1, 0.2, 0.3]  # y and z constant
    with pytest.warns(UserWarning) as caught:
        tok = GraspTokenizer.fit(actions, points, "dexter29")
    messages = [str(w.message) for w in caught]
    assert any(m.startswith("actions: dims [3] do not vary") for m in messages)
    assert any(m.startswith("contact_points: dims [1, 2] do not vary") for m in messages)
    assert tok.stats.action_q99[3] > tok.stats.action_q01[3]
    assert (tok.stats.contact_max > tok.stats.contact_min).all()
    back = tok.bins_to_actions(tok.actions_to_bins(actions))
    np.testing.assert_allclose(back[:, 3], 1.0, atol=1e-6)
    back_p = tok.bins_to_positions(tok.positions_to_bins(points))
    np.testing.assert_allclose(back_p[:, 1:], 0.0, atol=1e-6)


def test_stats_json_round_trip_is_exact(tmp_path):
    path = tmp_path / "sub" / "stats.json"
    TOK.stats.save(path)
    loaded = NormalizationStats.load(path)
    assert loaded.to_dict() == TOK.stats.to_dict()
    for name in ("action_q01", "action_q99", "contact_min", "contact_max"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(TOK.stats, name))
    assert [p.name for p in path.parent.iterdir()] == ["stats.json"]  # no temp file left


def test_save_pretrained_round_trip(tmp_path):
    path = TOK.save_pretrained(tmp_path)
    assert path == tmp_path / "grasp_tokenizer.json"
    data = json.loads(path.read_text())
    assert data["spec_version"] == 3 and data["layout"] == "dexter29"
    loaded = GraspTokenizer.from_pretrained(tmp_path)
    rng = np.random.default_rng(3)
    actions = rng.normal(size=(64, 29))
    np.testing.assert_array_equal(loaded.actions_to_bins(actions), TOK.actions_to_bins(actions))
    contacts = [("rh_thdistal", np.array([0.01, 0.02, -0.03])), ("rh_ffdistal", None)]
    assert loaded.encode(actions[0], contacts) == TOK.encode(actions[0], contacts)


def test_from_pretrained_refuses_other_spec_or_bad_file(tmp_path):
    data = TOK.to_dict()
    data["spec_version"] = 7
    (tmp_path / "grasp_tokenizer.json").write_text(json.dumps(data))
    with pytest.raises(ValueError, match="spec_version 7"):
        GraspTokenizer.from_pretrained(tmp_path)
    (tmp_path / "grasp_tokenizer.json").write_text("")
    with pytest.raises(ValueError, match="grasp_tokenizer.json.*empty"):
        GraspTokenizer.from_pretrained(tmp_path)
    (tmp_path / "grasp_tokenizer.json").write_text("{not json")
    with pytest.raises(ValueError, match="invalid JSON"):
        GraspTokenizer.from_pretrained(tmp_path)
    with pytest.raises(ValueError, match="cannot read"):
        GraspTokenizer.from_pretrained(tmp_path / "nowhere")


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("action_q01", [0.0] * 28, "action_q99: expected shape \\(28,\\)"),
        ("action_q99", [np.nan] + [1.0] * 28, "action_q99: non-finite value nan"),
        ("action_q99", [-1.0] + [1.0] * 28, "action_q99: dim 0 has q99 -1.0 <= q01 0.0"),
        ("contact_max", [1.0, 0.0, 1.0], "contact_max: axis y has max 0.0 <= min 0.0"),
        ("layout", "", "layout: expected a layout name"),
    ],
)
def test_stats_bad_values(field, value, message):
    data = {
        "layout": "dexter29",
        "action_q01": [0.0] * 29,
        "action_q99": [1.0] * 29,
        "contact_min": [0.0] * 3,
        "contact_max": [1.0] * 3,
    }
    data[field] = value
    with pytest.raises(ValueError, match=message):
        NormalizationStats.from_dict(data)


def test_stats_layout_must_match_spec():
    stats = TOK.stats.to_dict()
    stats["layout"] = "dexgys28"  # 28 dims in the spec, 29 in the stats
    with pytest.raises(ValueError, match="29 action dims, layout 'dexgys28' has 28"):
        GraspTokenizer(NormalizationStats.from_dict(stats))
    stats["layout"] = "nope"
    with pytest.raises(ValueError, match="unknown action layout 'nope'"):
        GraspTokenizer(NormalizationStats.from_dict(stats))


# -- property-based round trips ------------------------------------------------------------------

_unit = st.floats(0.0, 1.0, allow_nan=False)


@settings(max_examples=150, deadline=None)
@given(
    u=st.lists(_unit, min_size=29, max_size=29),
    lo=st.floats(-5.0, 5.0),
    span=st.floats(1e-3, 10.0),
)
def test_action_round_trip_within_half_bin(u, lo, span):
    stats = TOK.stats.to_dict()
    offsets = np.linspace(0.0, 1.0, 29)  # give each dim its own range
    stats["action_q01"] = (lo + offsets).tolist()
    stats["action_q99"] = (lo + offsets + span * (1 + offsets)).tolist()
    tok = GraspTokenizer(NormalizationStats.from_dict(stats))
    q01, q99 = tok.stats.action_q01, tok.stats.action_q99
    action = q01 + np.asarray(u) * (q99 - q01)
    half = (q99 - q01) / (2 * N_BINS)
    back = tok.bins_to_actions(tok.actions_to_bins(action[None]))[0]
    assert np.all(np.abs(back - action) <= half * (1 + 1e-9) + 1e-12)
    via_tokens = tok.decode(tok.encode(action)).action
    np.testing.assert_array_equal(via_tokens, back)


@settings(max_examples=150, deadline=None)
@given(
    u=st.lists(st.tuples(_unit, _unit, _unit), min_size=1, max_size=8),
    drop=st.lists(st.booleans(), min_size=8, max_size=8),
    links=st.permutations(list(LINKS)),
)
def test_contact_round_trip_within_half_bin(u, drop, links):
    lo, hi = TOK.stats.contact_min, TOK.stats.contact_max
    xyz = lo + np.asarray(u) * (hi - lo)
    half = (hi - lo) / (2 * SPEC.n_pos_bins)
    err = np.abs(TOK.bins_to_positions(TOK.positions_to_bins(xyz)) - xyz)
    assert np.all(err <= half * (1 + 1e-9))
    contacts = [(links[i], None if drop[i] else p) for i, p in enumerate(xyz)]
    action = (TOK.stats.action_q01 + TOK.stats.action_q99) / 2
    tokens = TOK.encode(action, contacts)
    decoded = TOK.decode(tokens)
    assert [link for link, _ in decoded.contacts] == [link for link, _ in contacts]
    for (_, want), (_, got) in zip(contacts, decoded.contacts, strict=True):
        if want is None:
            assert got is None
        else:
            assert np.all(np.abs(got - want) <= half * (1 + 1e-9))


def test_real_dexgraspnet_grasps_round_trip(dexgraspnet_dir):
    from scipy.spatial.transform import Rotation

    rows = []
    for path in sorted((dexgraspnet_dir / "dataset").glob("*.npy")):
        # DexGraspNet's own release format: a pickled list of {'scale', 'qpos': {...}} dicts.
        for entry in np.load(path, allow_pickle=True):
            q = entry["qpos"]
            t = [q["WRJTx"], q["WRJTy"], q["WRJTz"]]
            rotvec = Rotation.from_euler("xyz", [q["WRJRx"], q["WRJRy"], q["WRJRz"]]).as_rotvec()
            rows.append([*t, *rotvec, *(q[openai_joint_name(j)] for j in JOINTS)])
    actions = np.asarray(rows)
    assert len(actions) > 100
    tok = GraspTokenizer.fit(actions, actions[:, :3], "dexgys28")
    back = tok.bins_to_actions(tok.actions_to_bins(actions))
    q01, q99 = tok.stats.action_q01, tok.stats.action_q99
    inside = (actions >= q01) & (actions <= q99)
    half = (q99 - q01) / (2 * N_BINS)
    err = np.abs(back - actions)
    assert np.all(err[inside] <= np.broadcast_to(half, err.shape)[inside] * (1 + 1e-9))
    # A translation bin is a few mm and a joint bin well under a degree on real grasps.
    assert tok.action_bin_width()[:3].max() < 0.005
    assert np.degrees(tok.action_bin_width()[6:]).max() < 1.0


# -- token format --------------------------------------------------------------------------------


def test_encode_layout_of_tokens():
    # Just above the middle of each range: the middle itself is the edge of bins 127 and 128.
    action = (TOK.stats.action_q01 + TOK.stats.action_q99) / 2 + 1e-6 * TOK.action_bin_width()
    p = (TOK.stats.contact_min + TOK.stats.contact_max) / 2 + 1e-6 * TOK.position_bin_width()
    tokens = TOK.encode(action, [("rh_thdistal", p), ("rh_ffdistal", None)])
    mid = "<pos_bin_128>"
    assert tokens[:7] == [
        "<|contact_start|>",
        "<rh_thdistal>",
        mid,
        mid,
        mid,
        "<rh_ffdistal>",
        "<|contact_end|>",
    ]
    assert tokens[7] == "<|action_start|>" and tokens[-1] == "<|action_end|>"
    assert tokens[8:-1] == ["<action_bin_128>"] * 29
    assert len(TOK.encode(action, [("rh_palm", p)], include_positions=False)) == 3 + 31
    no_block = TOK.encode(action, None)
    assert no_block[0] == "<|action_start|>" and len(no_block) == 31
    assert TOK.decode(no_block).has_contact_block is False
    empty = TOK.decode(TOK.encode(action, []))
    assert empty.contacts == [] and empty.has_contact_block is True
    prefix = TOK.encode_contacts([("rh_palm", None)], close=False)
    assert prefix == ["<|contact_start|>", "<rh_palm>"]


def test_actions_first_writes_the_action_block_first_and_round_trips(tmp_path):
    first = GraspTokenizer(TOK.stats, SPEC, actions_first=True)
    action = (TOK.stats.action_q01 + TOK.stats.action_q99) / 2
    p = (TOK.stats.contact_min + TOK.stats.contact_max) / 2
    contacts = [("rh_thdistal", p), ("rh_ffdistal", None)]
    tokens = first.encode(action, contacts)
    assert tokens[0] == "<|action_start|>" and tokens[30] == "<|action_end|>"
    assert tokens[31] == "<|contact_start|>" and tokens[-1] == "<|contact_end|>"
    # the same content as the contacts-first order, in the other order
    plain = TOK.encode(action, contacts)
    assert sorted(tokens) == sorted(plain) and tokens != plain
    a, b = first.decode(tokens + ["<|im_end|>"]), TOK.decode(plain)
    assert np.array_equal(a.action, b.action) and a.has_contact_block
    assert [c[0] for c in a.contacts] == [c[0] for c in b.contacts]
    assert np.array_equal(a.contacts[0][1], b.contacts[0][1]) and a.contacts[1][1] is None
    assert TOK.decode(tokens).contacts[0][0] == "rh_thdistal"  # either order reads
    with pytest.raises(ValueError, match="after <\\|contact_end\\|>"):
        first.decode(tokens + ["<rh_palm>"])
    with pytest.raises(ValueError, match="a link token or"):
        first.decode(tokens[:-1])
    first.save_pretrained(tmp_path)
    assert GraspTokenizer.from_pretrained(tmp_path, SPEC).actions_first
    TOK.save_pretrained(tmp_path / "plain")
    assert not GraspTokenizer.from_pretrained(tmp_path / "plain", SPEC).actions_first


def test_decode_allows_end_of_turn_tokens():
    tokens = TOK.encode(np.zeros(29), [("rh_palm", None)])
    decoded = TOK.decode(tokens + ["<|im_end|>", "<|endoftext|>", "<|endoftext|>"])
    assert isinstance(decoded, DecodedGrasp) and decoded.layout == "dexter29"
    assert decoded.contacts == [("rh_palm", None)]


def test_clip_true_clamps_out_of_range_positions():
    far = TOK.stats.contact_max + 1.0
    bins = TOK.positions_to_bins(far[None], clip=True)
    assert (bins == SPEC.n_pos_bins - 1).all()
    tokens = TOK.encode(np.zeros(29), [("rh_palm", far)], clip=True)
    assert tokens[2:5] == ["<pos_bin_255>"] * 3


# -- bad input -----------------------------------------------------------------------------------


def test_bad_actions():
    with pytest.raises(ValueError, match="action: non-finite value nan at index \\(4,\\)"):
        a = np.zeros(29)
        a[4] = np.nan
        TOK.encode(a)
    with pytest.raises(ValueError, match="action: non-finite value inf"):
        TOK.encode(np.full(29, np.inf))
    with pytest.raises(ValueError, match="action: expected shape \\(29,\\), got \\(28,\\)"):
        TOK.encode(np.zeros(28))
    with pytest.raises(ValueError, match="actions: expected shape \\(N, 29\\), got \\(29,\\)"):
        TOK.actions_to_bins(np.zeros(29))
    with pytest.raises(ValueError, match="action: not a numeric array"):
        TOK.encode(["a"] * 29)


def test_bad_fit_inputs():
    with pytest.raises(ValueError, match="actions: expected shape \\(N, 28\\), got \\(10, 29\\)"):
        GraspTokenizer.fit(np.zeros((10, 29)), np.zeros((3, 3)), "dexgys28")
    with pytest.raises(ValueError, match="actions: empty"):
        GraspTokenizer.fit(np.zeros((0, 29)), np.zeros((3, 3)), "dexter29")
    with pytest.raises(ValueError, match="contact_points: empty"):
        GraspTokenizer.fit(np.zeros((3, 29)), np.zeros((0, 3)), "dexter29")
    with pytest.raises(
        ValueError, match="contact_points: non-finite value nan at index \\(1, 2\\)"
    ):
        pts = np.zeros((3, 3))
        pts[1, 2] = np.nan
        GraspTokenizer.fit(np.zeros((3, 29)), pts, "dexter29")
    with pytest.raises(ValueError, match="unknown action layout 'dexgys29'"):
        GraspTokenizer.fit(np.zeros((3, 29)), np.zeros((3, 3)), "dexgys29")


def test_bad_contacts():
    action = np.zeros(29)
    p = TOK.stats.contact_min.copy()
    with pytest.raises(ValueError, match="contacts\\[1\\]: unknown hand link 'rh_wrist'"):
        TOK.encode(action, [("rh_palm", p), ("rh_wrist", p)])
    with pytest.raises(ValueError, match="contacts\\[1\\]: link 'rh_palm' appears more than once"):
        TOK.encode(action, [("rh_palm", p), ("rh_palm", None)])
    with pytest.raises(ValueError, match="contacts\\[0\\] \\(rh_palm\\) position: expected shape"):
        TOK.encode(action, [("rh_palm", np.zeros(2))])
    with pytest.raises(ValueError, match="contacts\\[0\\] \\(rh_palm\\) position: non-finite"):
        TOK.encode(action, [("rh_palm", np.array([0.0, np.nan, 0.0]))])
    with pytest.raises(ValueError, match="contacts\\[0\\]: expected \\(link, xyz or None\\)"):
        TOK.encode(action, ["rh_palm"])


def test_out_of_range_position_is_an_error_by_default():
    p = (TOK.stats.contact_min + TOK.stats.contact_max) / 2
    p[2] = TOK.stats.contact_max[2] + 0.01
    with pytest.raises(ValueError, match="contacts\\[1\\] \\(rh_thdistal\\) position: z = "):
        TOK.encode(np.zeros(29), [("rh_palm", None), ("rh_thdistal", p)])
    with pytest.raises(ValueError, match="positions\\[0\\]: z = .* outside the tokenizer's range"):
        TOK.positions_to_bins(p[None])


def test_bad_bins():
    with pytest.raises(ValueError, match="action bins: bin 256 at \\(0, 3\\) out of range 0..255"):
        b = np.zeros((1, 29), dtype=int)
        b[0, 3] = 256
        TOK.bins_to_actions(b)
    with pytest.raises(ValueError, match="position bins: bin -1 at \\(0, 0\\)"):
        TOK.bins_to_positions(np.array([[-1, 0, 0]]))
    with pytest.raises(ValueError, match="position bins: expected integer bins, got dtype float64"):
        TOK.bins_to_positions(np.array([[1.5, 0, 0]]))
    with pytest.raises(ValueError, match="action bins: expected shape \\(N, 29\\), got \\(1, 3\\)"):
        TOK.bins_to_actions(np.zeros((1, 3), dtype=int))


def _good() -> list[str]:
    p = (TOK.stats.contact_min + TOK.stats.contact_max) / 2
    return TOK.encode(np.zeros(29), [("rh_thdistal", p), ("rh_ffdistal", None)])


# _good(): 0 <|contact_start|>, 1 <rh_thdistal>, 2-4 pos, 5 <rh_ffdistal>, 6 <|contact_end|>,
# 7 <|action_start|>, 8-36 action bins, 37 <|action_end|>
@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda t: t[:0], r"tokens\[0\]: sequence ends after 0 tokens, expected <\|contact_start"),
        (lambda t: t[1:], r"tokens\[0\]: expected .* got '<rh_thdistal>'"),
        (lambda t: t[:3] + t[5:], r"tokens\[3\]: expected <pos_bin_\*> for the y of <rh_thdistal>"),
        (lambda t: t[:2] + ["<pos_bin_256>"] + t[3:], r"tokens\[2\]: '<pos_bin_256>' is out of"),
        (lambda t: t[:5] + ["<rh_thdistal>"] + t[6:], r"tokens\[5\]: '<rh_thdistal>' repeats"),
        (lambda t: t[:5] + ["<rh_wrist>"] + t[6:], r"tokens\[5\]: .*'<rh_wrist>' \(not a spec"),
        (lambda t: t[:6] + t[7:], r"tokens\[6\]: expected a link token .* '<\|action_start\|>'"),
        (lambda t: t[:7] + t[8:], r"tokens\[7\]: expected <\|action_start\|>, got '<action_bin_"),
        (lambda t: t[:20] + t[21:], r"tokens\[36\]: '<\|action_end\|>' after 28 action bins"),
        (lambda t: t[:20] + ["<action_bin_300>"] + t[21:], r"tokens\[20\]: '<action_bin_300>' is"),
        (lambda t: t[:-1] + ["<action_bin_0>"] + t[-1:], r"tokens\[37\]: expected <\|action_end"),
        (lambda t: t[:-1], r"tokens\[37\]: sequence ends after 37 tokens"),
        (lambda t: t + ["<rh_palm>"], r"tokens\[38\]: expected nothing but end-of-turn tokens"),
        (lambda t: t[:8] + ["hello"] + t[9:], r"tokens\[8\]: .*'hello' \(not a spec token\)"),
        (lambda t: t[:8] + [7] + t[9:], r"tokens\[8\]: expected a token string, got 7"),
    ],
)
def test_decode_malformed_names_index_and_token(edit, message):
    good = _good()
    assert len(good) == 38 and good[6] == "<|contact_end|>"
    with pytest.raises(ValueError, match=message):
        TOK.decode(edit(list(good)))


def test_contact_patches_are_written_after_each_position_and_read_back(tmp_path):
    tok = GraspTokenizer(TOK.stats, SPEC, contact_patches=16)
    action = np.zeros(29)
    contacts = [("rh_thdistal", np.array([0.01, 0.02, -0.03])), ("rh_palm", None),
                ("rh_ffdistal", np.array([-0.02, 0.0, 0.01]))]  # fmt: skip
    tokens = tok.encode(action, contacts, patches=[3, None, 15])
    assert tokens[1] == "<rh_thdistal>" and tokens[5] == "<patch_3>"
    assert tokens[6] == "<rh_palm>" and tokens[7] == "<rh_ffdistal>" and tokens[11] == "<patch_15>"
    back = tok.decode(tokens)
    assert back.patches == [3, None, 15]
    assert [link for link, _ in back.contacts] == ["rh_thdistal", "rh_palm", "rh_ffdistal"]
    # saved and loaded with the count; a plain tokenizer reads no patches
    loaded = GraspTokenizer.from_pretrained(tok.save_pretrained(tmp_path), SPEC)
    assert loaded.contact_patches == 16 and loaded.decode(tokens).patches == [3, None, 15]
    assert TOK.decode(TOK.encode(action, contacts)).patches == []
    # bad input: a missing or out-of-range patch, a sequence without its patch token
    with pytest.raises(ValueError, match=r"contacts\[0\] \(rh_thdistal\): patch None"):
        tok.encode(action, contacts)
    with pytest.raises(ValueError, match="patch 16 is not in 0..15"):
        tok.encode(action, contacts, patches=[16, None, 0])
    with pytest.raises(ValueError, match=r"tokens\[5\]: expected <patch_\*>"):
        tok.decode(tokens[:5] + tokens[6:])
    with pytest.raises(ValueError, match=r"tokens\[5\]: expected <patch_\*>.*got '<patch_20>'"):
        tok.decode(tokens[:5] + ["<patch_20>"] + tokens[6:])
    with pytest.raises(ValueError, match="contact_patches: 40 is not in 0..32"):
        GraspTokenizer(TOK.stats, SPEC, contact_patches=40)
