"""Grasp taxonomy: the type phrase, type fidelity, naturalness, Contact Web and two-point
opposition, gripper poses and tables, and the type share of the training stream."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest
from eval_fixtures import WRAP_QPOS, cylinder_pieces

from dexter_lm.grasp.gripper_table import (
    COLUMNS,
    gripper_from_row,
    pick_row,
    read_gripper_table,
    write_gripper_table,
)
from dexter_lm.grasp.naturalness import SCORED, naturalness, naturalness_summary
from dexter_lm.grasp.opposition import (
    OPPOSITION,
    ContactWeb,
    ContactWebBuilder,
    GripperPose,
    OppositionError,
    OppositionSpec,
    WebContact,
    axis_angle_deg,
    convert_grasps,
    gripper_pose,
    gripper_steering,
    infer_spec,
    jaw_contacts,
    two_point_opposition,
)
from dexter_lm.grasp.taxonomy import grasp_type_phrase, type_fidelity, with_grasp_type
from dexter_lm.hand.contact import HandObjectProximity
from dexter_lm.hand.names import JOINTS
from dexter_lm.hand.templates import TEMPLATES


def _c(link: str, point, normal, distance: float = 0.0) -> WebContact:
    n = np.asarray(normal, float)
    return WebContact(link, np.asarray(point, float), n / np.linalg.norm(n), distance)


# -- the phrase -----------------------------------------------------------------------------


def test_phrase_is_fixed_and_validated():
    assert grasp_type_phrase("Tripod") == "Use a Tripod grasp."
    assert grasp_type_phrase("Adducted Thumb") == "Use an Adducted Thumb grasp."
    assert with_grasp_type("Hold the mug.", "Tip Pinch") == "Hold the mug. Use a Tip Pinch grasp."
    assert with_grasp_type("Hold the mug.  ", None) == "Hold the mug.  "
    with pytest.raises(ValueError, match="known: Large Diameter, Small Diameter"):
        with_grasp_type("Hold the mug.", "Writing Tripod")


# -- type fidelity --------------------------------------------------------------------------


def test_type_fidelity():
    # a tip pinch with thumb and index tips: faithful, both expected links
    assert type_fidelity(["rh_thdistal", "rh_ffdistal"], "Tip Pinch") == (True, 1.0)
    # resting on the palm is no pinch
    assert type_fidelity(["rh_thdistal", "rh_ffdistal", "rh_palm"], "Tip Pinch") == (False, 1.0)
    # too few links for a power sphere (min_contacts 3), one of its five expected
    assert type_fidelity(["rh_thdistal", "rh_ffmiddle"], "Power Sphere") == (False, 0.2)
    # enough links, two expected of five, the palm expected
    assert type_fidelity(["rh_palm", "rh_ffdistal", "rh_ffmiddle"], "Power Sphere") == (True, 0.4)
    # enough links but none expected
    assert type_fidelity(["rh_ffmiddle", "rh_mfmiddle", "rh_rfmiddle"], "Tripod")[0] is False


# -- naturalness ----------------------------------------------------------------------------


def test_naturalness_bounds():
    q = np.zeros((3, len(JOINTS)))
    q[1, JOINTS.index("FFJ3")] = np.radians(18.0)  # spread 3° past the 15° abduction bound
    q[2, JOINTS.index("THJ0")] = np.radians(-85.0)  # thumb IP flexed 5° past 80°
    q[2, JOINTS.index("MFJ1")] = np.radians(-10.0)  # PIP hyperextended 10°
    out = naturalness(q)
    n = len(SCORED)
    assert n == 18
    np.testing.assert_allclose(out["naturalness"], [1.0, (n - 1) / n, (n - 2) / n])
    assert out["natural"].tolist() == [True, False, False]
    np.testing.assert_allclose(out["excess_deg"], [0.0, 3.0, 15.0])
    s = naturalness_summary(q)
    assert s["natural_rate"] == pytest.approx(1 / 3)
    assert s["excess_deg"] == pytest.approx(6.0)
    with pytest.raises(ValueError, match="joints"):
        naturalness(np.zeros((2, 21)))


# -- two-point opposition -------------------------------------------------------------------


def _web(**contacts) -> ContactWeb:
    return ContactWeb(contacts, np.eye(3))


def test_pad_one_finger_is_its_contact():
    web = _web(th=_c("rh_thdistal", [0, 0, 0], [1, 0, 0]),
               ff=_c("rh_ffdistal", [0.04, 0.01, 0], [-1, 0, 0]))  # fmt: skip
    o = two_point_opposition(web, OPPOSITION["Tip Pinch"])
    np.testing.assert_allclose(o.op2, [0.04, 0.01, 0])
    assert o.angle_deg == pytest.approx(0.0, abs=1e-9)  # a pinch already is two points
    assert o.width == pytest.approx(np.hypot(0.04, 0.01))
    # the thumb pushes along x, the axis leaves it by atan(1/4): that is the score's cosine
    assert o.score == pytest.approx(0.04 / np.hypot(0.04, 0.01))


def test_pad_web_meets_edge_in_plane_and_tilted():
    th = _c("rh_thdistal", [0, 0, 0], [1, 0, 0])
    ff = _c("rh_ffdistal", [0.05, 0.02, 0], [-1, 0, 0])
    mf = _c("rh_mfdistal", [0.05, -0.01, 0], [-1, 0, 0])
    o = two_point_opposition(_web(th=th, ff=ff, mf=mf), OPPOSITION["Tripod"])
    np.testing.assert_allclose(o.op2, [0.05, 0.0, 0.0], atol=1e-12)  # x-axis meets the edge
    assert o.on_edge
    # the grasp's own direction is to the centroid (0.05, 0.005, 0)
    assert o.angle_deg == pytest.approx(np.degrees(np.arctan2(0.005, 0.05)))
    assert o.centre_offset == pytest.approx(0.0025)
    # the thumb's normal tilted 10° out of the fan's plane: projected back into it
    tilt = _c("rh_thdistal", [0, 0, 0], [np.cos(np.radians(10)), 0, np.sin(np.radians(10))])
    o = two_point_opposition(_web(th=tilt, ff=ff, mf=mf), OPPOSITION["Tripod"])
    np.testing.assert_allclose(o.op2, [0.05, 0.0, 0.0], atol=1e-12)


def test_pad_web_missed_takes_nearest_edge_point():
    th = _c("rh_thdistal", [0, 0, 0], [1, -1, 0])  # points below both finger contacts
    ff = _c("rh_ffdistal", [0.05, 0.02, 0], [-1, 0, 0])
    mf = _c("rh_mfdistal", [0.05, 0.01, 0], [-1, 0, 0])
    o = two_point_opposition(_web(th=th, ff=ff, mf=mf), OPPOSITION["Tripod"])
    assert not o.on_edge
    np.testing.assert_allclose(o.op2, [0.05, 0.01, 0.0], atol=1e-12)


def test_palm_opposition_and_missing_contacts():
    palm = _c("rh_palm", [0, 0, 0], [0, 0, 1])
    fingers = {f: _c(f"rh_{f}distal", [0.01 * k, 0.02, 0.05], [0, 0, -1])
               for k, f in enumerate(("ff", "mf", "rf", "lf"))}  # fmt: skip
    o = two_point_opposition(_web(palm=palm, **fingers), OPPOSITION["Large Diameter"])
    np.testing.assert_allclose(o.op2, [0.015, 0.02, 0.05])
    np.testing.assert_allclose(o.op1, [0.015, 0.02, 0.0])  # foot on the palm's tangent plane
    np.testing.assert_allclose(o.axis, [0, 0, 1])
    assert o.angle_deg == pytest.approx(np.degrees(np.arctan2(np.hypot(0.015, 0.02), 0.05)))
    with pytest.raises(OppositionError, match="palm does not touch") as err:
        two_point_opposition(_web(**fingers), OPPOSITION["Large Diameter"])
    assert err.value.reason == "no_reference_contact"
    with pytest.raises(OppositionError, match="opposing fingers"):
        two_point_opposition(_web(palm=palm), OPPOSITION["Large Diameter"])


def test_specs_follow_templates():
    assert len(OPPOSITION) == len(TEMPLATES) == 19
    assert OPPOSITION["Tripod"] == OppositionSpec("pad", ("ff", "mf"))
    assert OPPOSITION["Lateral"] == OppositionSpec("pad", ("ff",))
    assert OPPOSITION["Fixed Hook"] == OppositionSpec("palm", ("ff", "mf", "rf", "lf"))
    assert OPPOSITION["Sphere 3 Finger"] == OppositionSpec("palm", ("ff", "mf"))
    assert OPPOSITION["Tripod"].reference_link == "rh_thdistal"


def test_gripper_pose_axes_and_vector_round_trip():
    web = _web(th=_c("rh_thdistal", [0, 0, 0], [1, 0, 0]),
               ff=_c("rh_ffdistal", [0.04, 0, 0], [-1, 0, 0]))  # fmt: skip
    opp = two_point_opposition(web, OPPOSITION["Tip Pinch"])
    # palm frame turned so that it faces (−y_palm) world +z plus some x
    facing = np.array([0.6, 0.0, 0.8])
    y_palm = -facing
    z_palm = np.array([0.0, 1.0, 0.0])
    palm = np.stack([np.cross(y_palm, z_palm), y_palm, z_palm], axis=1)
    g = gripper_pose(opp, palm)
    np.testing.assert_allclose(g.rotation.T @ g.rotation, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(g.closing_axis, [1, 0, 0])
    np.testing.assert_allclose(g.approach_axis, [0, 0, 1], atol=1e-12)  # facing without x
    np.testing.assert_allclose(g.position, [0.02, 0, 0])
    back = GripperPose.from_vector(g.to_vector())
    np.testing.assert_allclose(back.rotation, g.rotation, atol=1e-12)
    np.testing.assert_allclose(back.jaws[1], [0.04, 0, 0], atol=1e-12)
    with pytest.raises(ValueError, match="zero norm"):
        GripperPose.from_vector([0, 0, 0, 0, 0, 0, 0, 0.04])
    assert axis_angle_deg([1, 0, 0], [-1, 0, 0]) == 0.0  # a gripper's axis has no sign
    assert axis_angle_deg([1, 0, 0], [-1, 0, 0], signed=True) == 180.0


def _sphere(n: int = 4000, r: float = 0.03) -> np.ndarray:
    p = np.random.default_rng(0).normal(size=(n, 3))
    return r * p / np.linalg.norm(p, axis=1, keepdims=True)


def test_jaw_contacts_and_steering():
    pts = _sphere()
    rot = np.eye(3)[:, [1, 2, 0]]  # closing along world y
    g = GripperPose(np.zeros(3), rot, width=0.1)  # wider than the ball: jaws still meet it
    p1, p2 = jaw_contacts(g, pts)
    assert p1[1] == pytest.approx(-0.03, abs=2e-4) and p2[1] == pytest.approx(0.03, abs=2e-4)
    steer = gripper_steering(g, pts, "Tripod")
    assert [s[0] for s in steer] == ["rh_thdistal", "rh_ffdistal", "rh_mfdistal"]
    np.testing.assert_allclose(steer[0][1], p1)  # the jaw 2 cm off the ball: its contact
    ff, mf = steer[1][1], steer[2][1]
    assert ff[2] < 0 < mf[2]  # index then middle along the gripper's y (world z) for a pad
    assert np.linalg.norm(mf - ff) == pytest.approx(0.022, abs=0.003)  # one finger pitch
    for p in (ff, mf):
        assert any(np.array_equal(p, q) for q in pts)  # moved onto the cloud
    palm = gripper_steering(g, pts, "Power Sphere")
    assert [s[0] for s in palm] == ["rh_palm"] + [f"rh_{f}distal" for f in ("ff", "mf", "rf", "lf")]
    assert [round(float(s[1][2]), 3) > 0 for s in palm[1:]] == [True, True, False, False]
    # jaws on the surface (width = the ball's diameter) are taken as they are, then snapped
    exact = gripper_steering(GripperPose(np.zeros(3), rot, width=0.06), pts)
    assert [s[0] for s in exact] == ["rh_thdistal", "rh_ffdistal"]
    assert np.linalg.norm(exact[1][1] - [0, 0.03, 0]) < 0.002
    off = GripperPose(np.array([0.1, 0.1, 0.0]), rot, width=0.05)
    with pytest.raises(ValueError, match="closing line passes"):
        jaw_contacts(off, pts)
    with pytest.raises(ValueError, match="unknown grasp type"):
        gripper_steering(g, pts, "Stick")


# -- on a real scene: MuJoCo distances ------------------------------------------------------


def test_contact_web_on_the_wrap():
    prox = HandObjectProximity(cylinder_pieces())
    web = ContactWebBuilder(prox).webs(WRAP_QPOS)[0]
    # the known wrap touches with every fingertip and the thumb, the palm stays 5 mm+ off
    assert sorted(web.contacts) == ["ff", "lf", "mf", "rf", "th"]
    assert {c.link for c in web.contacts.values()} == {f"rh_{f}distal" for f in web.contacts}
    for c in web.contacts.values():
        assert np.hypot(*c.point[:2]) == pytest.approx(0.027, abs=5e-4)  # on the cylinder
        assert np.linalg.norm(c.normal) == pytest.approx(1.0)
    # the little finger presses on the side: its normal is the inward radial direction
    lf = web.contacts["lf"]
    radial = -np.r_[lf.point[:2], 0] / np.hypot(*lf.point[:2])
    assert axis_angle_deg(lf.normal, radial, signed=True) < 3.0
    # untyped: thumb against the four fingers; as a palm type it has no palm contact
    assert infer_spec(web) == OppositionSpec("pad", ("ff", "mf", "rf", "lf"))
    conv = convert_grasps(np.stack([WRAP_QPOS, WRAP_QPOS]), ["Large Diameter", "Palmar Pinch"],
                          prox)  # fmt: skip
    assert not conv[0].ok and conv[0].reason == "no_reference_contact"
    pinch = conv[1]
    assert pinch.ok and pinch.opposition.angle_deg == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(pinch.opposition.op2, web.contacts["ff"].point)
    with pytest.raises(ValueError, match="margin"):
        ContactWebBuilder(HandObjectProximity(cylinder_pieces(), margin=0.004), threshold=0.005)


def _cylinder_cloud(n: int = 4000) -> np.ndarray:
    """Points on the side of :func:`cylinder_pieces`' cylinder (radius 2.7 cm)."""
    rng = np.random.default_rng(0)
    a, z = rng.uniform(0, 2 * np.pi, n), rng.uniform(-0.095, 0.05, n)
    return np.c_[0.027 * np.cos(a), 0.027 * np.sin(a), z]


def test_conversion_prompts_back_its_own_contacts():
    # a converted grasp, given back as a gripper prompt, steers the links it came from to
    # where they were: the jaws sit on OP1 and OP2, and the frame's y runs across the fingers
    # in the order gripper_steering lays them out (index to little along +y in a pad grasp)
    prox = HandObjectProximity(cylinder_pieces())
    web = ContactWebBuilder(prox).webs(WRAP_QPOS)[0]
    pinch, four = convert_grasps(np.stack([WRAP_QPOS, WRAP_QPOS]), ["Palmar Pinch", None],
                                 prox)  # fmt: skip
    for conv in (pinch, four):
        np.testing.assert_allclose(conv.gripper.jaws[0], conv.opposition.op1, atol=1e-12)
        np.testing.assert_allclose(conv.gripper.jaws[1], conv.opposition.op2, atol=1e-12)
    y = four.gripper.rotation[:, 1]
    along = [float(web.contacts[f].point @ y) for f in ("ff", "mf", "rf", "lf")]
    assert along == sorted(along) and along[-1] - along[0] > 0.03
    cloud = _cylinder_cloud()
    steer = dict(gripper_steering(pinch.gripper, cloud, "Palmar Pinch"))
    assert sorted(steer) == ["rh_ffdistal", "rh_thdistal"]
    for link, finger in (("rh_thdistal", "th"), ("rh_ffdistal", "ff")):
        # the cloud point nearest the grasp's own contact (the jaws lie on the surface)
        near = cloud[np.argmin(np.linalg.norm(cloud - web.contacts[finger].point, axis=1))]
        np.testing.assert_array_equal(steer[link], near)


# -- the gripper table ----------------------------------------------------------------------


def _row(i: int) -> dict:
    g = GripperPose(np.array([0.01 * i, 0, 0]), np.eye(3), 0.04, 0.9)
    return {
        "grasp_id": f"g{i}",
        "object_id": "ball",
        "object_path": "/x/ball.obj",
        "object_scale": 1.0,
        "grasp_type": "Tripod",
        "opposition": "pad",
        "position": g.position,
        "rotation": g.quat,
        "width": g.width,
        "score": g.score,
        "op1": g.jaws[0],
        "op2": g.jaws[1],
        "angle_deg": 3.0,
        "centre_offset": 0.002,
    }


@pytest.mark.parametrize("suffix", [".parquet", ".json"])
def test_gripper_table_round_trip(tmp_path, suffix):
    path = write_gripper_table(tmp_path / f"grippers{suffix}", [_row(0), _row(1)])
    rows = read_gripper_table(path)
    assert [tuple(r) for r in rows] == [COLUMNS, COLUMNS]
    g = gripper_from_row(pick_row(rows, "g1", path))
    np.testing.assert_allclose(g.position, [0.01, 0, 0])
    assert g.width == 0.04 and g.score == 0.9
    assert pick_row(rows, "0", path)["grasp_id"] == "g0"
    with pytest.raises(ValueError, match="neither a grasp_id"):
        pick_row(rows, "g7", path)


def test_gripper_table_refuses_other_files(tmp_path):
    bad = tmp_path / "x.json"
    bad.write_text(json.dumps({"grasps": []}))
    with pytest.raises(ValueError, match="not a gripper table"):
        read_gripper_table(bad)
    with pytest.raises(ValueError, match=r"\.parquet or \.json"):
        write_gripper_table(tmp_path / "x.csv", [])


# -- the training stream's type share --------------------------------------------------------


class _Recorder:
    """Stands in for the processor: returns what the stream asked it to build."""

    retrieval = None

    def prepare_example(self, points, instruction, action, contacts, *, rng, **kwargs):
        return {"instruction": instruction, "draw": float(rng.random())}

    build_example = prepare_example

    def finish_examples(self, examples):
        return examples


def _stream(share: float, with_types: bool, train: bool = True):
    from dexter_lm.training.config import DataConfig
    from dexter_lm.training.data import GraspRecords, ObjectClouds, TrainingStream

    n = 8
    types = ["Tripod", "Power Sphere", None, "Stick"] * 2 if with_types else None
    records = GraspRecords(["o"] * n, np.zeros((n, 29)), [[] for _ in range(n)],
                           [[f"Hold it {i}."] for i in range(n)], "dexter29", types)  # fmt: skip
    objects = ObjectClouds({"o": np.zeros((4, 3), np.float32)}, {"o": np.zeros(3)})
    data = DataConfig(grasp_type_prompt=share, rotation_augment="none")
    return TrainingStream(records, objects, _Recorder(), data, seed=3, train=train)


def test_type_share_default_stream_unchanged_and_share_one():
    plain = [_stream(0.0, with_types=False).example(p) for p in range(16)]
    typed = [_stream(0.0, with_types=True).example(p) for p in range(16)]
    assert plain == typed  # share 0 draws nothing more: the same examples for the same seed
    full = [_stream(1.0, with_types=True).example(p) for p in range(16)]
    stream = _stream(1.0, with_types=True)
    for ex in full:
        row = int(ex["instruction"].split()[2].rstrip("."))
        want = {0: " Use a Tripod grasp.", 1: " Use a Power Sphere grasp."}.get(row % 4, "")
        assert ex["instruction"] == f"Hold it {row}.{want}"  # no type, unknown type: none
    assert [stream.example(p) for p in range(16)] == full  # a pure function of the position
    half = [_stream(0.5, with_types=True).example(p) for p in range(64)]
    named = sum("Use a" in ex["instruction"] for ex in half)
    assert named == 15  # of the 32 typed examples at this seed
    assert all("Use a" not in _stream(1.0, True, train=False).example(p)["instruction"]
               for p in range(8))  # fmt: skip
    from dexter_lm.training.config import DataConfig

    with pytest.raises(ValueError, match="data.grasp_type_prompt"):
        DataConfig(grasp_type_prompt=1.5)


# -- command lines --------------------------------------------------------------------------


def _generate_args(tmp_path, **kw) -> argparse.Namespace:
    from dexter_lm.cli import generate_cmd

    obj = tmp_path / "ball.npy"
    np.save(obj, _sphere(200))
    parser = argparse.ArgumentParser()
    generate_cmd.add_arguments(parser)
    argv = ["--object", str(obj), "--instruction", "hold it", "--out", str(tmp_path / "g.parquet")]
    for k, v in kw.items():
        argv += [f"--{k.replace('_', '-')}", v]
    return parser.parse_args(argv)


def test_generate_checks_type_and_gripper(tmp_path):
    from dexter_lm.cli import generate_cmd

    with pytest.raises(ValueError, match="--grasp-type: unknown grasp type 'Stick'; known"):
        generate_cmd.check_arguments(_generate_args(tmp_path, grasp_type="Stick"))
    with pytest.raises(ValueError, match="--gripper: expected x,y,z,qw,qx,qy,qz,width"):
        generate_cmd.check_arguments(_generate_args(tmp_path, gripper="0,0,0,1,0,0,0"))
    with pytest.raises(ValueError, match="not 8 comma-separated numbers"):
        generate_cmd.check_arguments(_generate_args(tmp_path, gripper="a,b"))
    args = _generate_args(tmp_path, grasp_type="Tripod", gripper="0,0,0,1,0,0,0,0.05")
    generate_cmd.check_arguments(args)
    gripper, gtype = generate_cmd.gripper_arguments(args)
    assert gtype == "Tripod" and gripper.width == 0.05
    table = write_gripper_table(tmp_path / "gr.json", [_row(0)])
    args = _generate_args(tmp_path, gripper_table=str(table), gripper_row="g0")
    gripper, gtype = generate_cmd.gripper_arguments(args)
    assert gtype == "Tripod"  # the row's type stands in
    np.testing.assert_allclose(gripper.jaws[1], [0.02, 0, 0])


def test_eval_registers_taxonomy_metrics():
    from eval.metrics import REGISTRY
    from eval.report import markdown_summary

    assert REGISTRY["type_fidelity"].kind == REGISTRY["naturalness"].kind == "grasp"
    base = {"n": 1, "success_rate": 1.0, "reasons": {}}
    info = {
        "protocol": "force",
        "aggregate": dict(base),
        "per_object": {"o": dict(base)},
        "per_grasp_type": {"Tripod": {**base, "type_fidelity": 1.0, "naturalness": 0.5}},
    }
    text = markdown_summary(info)
    assert "| grasp type | n | success_rate | type_fidelity | naturalness |" in text
    assert "| Tripod | 1 | 1.000 | 1.000 | 0.500 |" in text


def _wrap_table(tmp_path):
    from dexter_lm.geometry.convex_obj import save_convex_pieces
    from dexter_lm.grasp.grasp import Grasp
    from dexter_lm.grasp.table import GraspTable, write_grasp_table

    mesh = tmp_path / "cylinder.obj"
    save_convex_pieces(mesh, cylinder_pieces())
    table = GraspTable(
        grasps=Grasp(np.stack([WRAP_QPOS, WRAP_QPOS, WRAP_QPOS])),
        object_id=["cylinder"] * 3,
        object_path=[str(mesh)] * 3,
        object_scale=np.ones(3),
        grasp_type=["Palmar Pinch", "Large Diameter", None],
    )
    return write_grasp_table(tmp_path / "grasps.parquet", table)


def test_convert_command(tmp_path, capsys):
    from dexter_lm.cli import main

    grasps = _wrap_table(tmp_path)
    out, figure = tmp_path / "conv", tmp_path / "docs" / "fig.png"
    argv = ["convert", str(grasps), "--out", str(out), "--format", "json", "--figure", str(figure)]
    assert main(argv) == 0
    rows = read_gripper_table(out / "grippers.json")
    assert [r["grasp_type"] for r in rows] == ["Palmar Pinch", None]  # the wrap has no palm
    assert rows[0]["angle_deg"] == pytest.approx(0.0, abs=1e-9)
    summary = json.loads((out / "conversion.json").read_text())
    assert summary["per_type"]["Large Diameter"]["reasons"] == {"no_reference_contact": 1}
    assert summary["per_type"]["untyped (pad)"]["converted"] == 1
    assert summary["precision_pinch"]["n"] == 1
    assert figure.read_bytes() == (out / "conversion_boxplot.png").read_bytes()
    assert "| Palmar Pinch | pad | 1/1 | 0.0 [0.0–0.0] | 0.0 [0.0–0.0] |" in capsys.readouterr().out
    assert main(["convert", str(grasps), "--out", str(out), "--grasp-type", "Stick"]) == 2
    assert "--grasp-type: unknown grasp type 'Stick'" in capsys.readouterr().err
    assert main(["convert", str(grasps), "--out", str(grasps)]) == 2  # the input is a file


def test_taxonomy_agreement():
    from dexter_lm.grasp.opposition import Conversion, Opposition
    from dexter_lm.grasp.opposition import gripper_agreement as agreement

    def turned(angle):
        c, s = np.cos(angle), np.sin(angle)
        return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])

    prompt = GripperPose(np.zeros(3), np.eye(3), 0.04)
    vf1 = np.array([-0.02, 0.01, 0.0])
    vf2 = vf1 + 0.04 * turned(0.3)[:, 0]  # its virtual-finger line: 0.3 rad off the prompt's
    x = np.array([1.0, 0, 0])
    opp = Opposition("pad", vf1, vf2, x, -x, vf1, vf2, ("ff", "mf"))
    back = GripperPose(np.array([0.01, 0, 0]), turned(0.2), 0.04)  # its conversion: 0.2 rad
    a = agreement(prompt, Conversion("Tripod", OPPOSITION["Tripod"], opp, back), 15.0, 1.5)
    assert a["angle_deg"] == pytest.approx(np.degrees(0.2)) and a["centre_cm"] == 1.0
    assert a["within"] and not a["vf_within"]
    assert a["vf_angle_deg"] == pytest.approx(np.degrees(0.3))
    assert a["vf_centre_cm"] == pytest.approx(100 * np.linalg.norm((vf1 + vf2) / 2))
    # where the opposition lands: OP1 and OP2 against the prompt's jaws (at x = -2 and +2 cm)
    assert a["mode"] == "pad" and a["op1_cm"] == pytest.approx(1.0)
    assert a["op2_cm"] == pytest.approx(100 * np.linalg.norm(vf2 - [0.02, 0, 0]))
    assert a["normal_deg"] == pytest.approx(0.0)  # its contact vector is the prompt's axis
    assert not agreement(prompt, Conversion("Tripod", None, opp, back), 10.0, 1.5)["within"]
    failed = Conversion("Tripod", OPPOSITION["Tripod"], reason="no_reference_contact")
    assert agreement(prompt, failed, 15.0, 1.5) == {
        "converted": False, "within": False, "vf_within": False,
        "reason": "no_reference_contact",
    }  # fmt: skip


def test_taxonomy_summary_per_type(tmp_path):
    from dexter_lm.cli.taxonomy_cmd import _by_mode, _per_type, summary_markdown

    def arm(within, success, fidelity):
        return {"within": within, "success": success, "type_fidelity": fidelity}

    per_row = [
        {"grasp_id": "a", "grasp_type": "Tripod", "gripper": arm(True, True, 1.0),
         "dataset": arm(True, True, 1.0)},
        {"grasp_id": "b", "grasp_type": "Tripod", "gripper": arm(False, True, None),
         "dataset": arm(True, False, 0.0)},
        {"grasp_id": "c", "grasp_type": "Lateral", "gripper": arm(False, False, 0.0),
         "dataset": arm(True, True, 1.0)},
    ]  # fmt: skip
    per_type = _per_type(per_row, ["gripper", "dataset"])
    assert list(per_type) == ["Lateral", "Tripod"]
    tripod = per_type["Tripod"]
    assert tripod["n"] == 2 and tripod["gripper_within"] == 0.5
    assert tripod["gripper_type_fidelity"] == 1.0  # a grasp without a value is not counted
    assert tripod["dataset_success"] == 0.5
    arms = {a: {"within": 0.5, "vf_within": 0.25, "converted": 1.0, "angle_deg_median": 12.0,
                "centre_cm_median": 0.5, "success_force": 0.75, "type_fidelity": None,
                "naturalness": 0.9} for a in ("gripper", "dataset")}  # fmt: skip
    report = {"split": "unseen_obj", "rows": 3, "model": "m", "type_phrase": False,
              "thresholds": {"angle_deg": 15.0, "centre_cm": 1.5}, "arms": arms,
              "per_type": per_type}  # fmt: skip
    text = summary_markdown(report)
    assert "| gripper | 50.0 % | 25.0 % | 100.0 % | 12.00 | 0.50 | 75.0 % | – | 0.90 |" in text
    assert "Where the opposition lands" not in text  # a report from before it was measured

    # by the opposition of the row's own grasp: medians over the grasps that convert
    def landed(within, op1, mode="pad", converted=True):
        return {"within": within, "converted": converted, "mode": mode, "op1_cm": op1,
                "op2_cm": 2 * op1, "normal_deg": 10 * op1}  # fmt: skip

    rows = [
        {"grasp_type": "Tripod", "dataset": landed(True, 0.0), "gripper": landed(True, 1.0)},
        {"grasp_type": "Tripod", "dataset": landed(True, 0.0), "gripper": landed(False, 3.0)},
        {"grasp_type": "Medium Wrap", "dataset": landed(True, 0.0, "palm"),
         "gripper": {"within": False, "converted": False}},
    ]  # fmt: skip
    by_mode = _by_mode(rows, ["gripper", "dataset"])
    assert by_mode["gripper"]["pad"] == {"n": 2, "converted": 2, "within": 0.5,
                                         "op1_cm_median": 2.0, "op2_cm_median": 4.0,
                                         "normal_deg_median": 20.0}  # fmt: skip
    assert by_mode["gripper"]["palm"]["converted"] == 0
    assert by_mode["gripper"]["palm"]["op1_cm_median"] is None
    text = summary_markdown({**report, "by_mode": by_mode})
    assert "| gripper | pad | 2 | 2 | 50.0 % | 2.00 | 4.00 | 20.00 |" in text
    assert "| gripper | palm | 1 | 0 | 0.0 % | – | – | – |" in text
    assert "| Tripod | 2 | 50.0 % / 100.0 % | 100.0 % / 50.0 % |" in text
    assert "≤ 15° from the prompting gripper's closing axis" in text
    # --docs: the command and the tables, between the page's markers; a page without them is
    # refused before any work
    import argparse

    from dexter_lm.cli.taxonomy_cmd import DOCS_BEGIN, DOCS_END, check_arguments, docs_block
    from dexter_lm.io.marked_block import replace_marked_block

    page = tmp_path / "taxonomy.md"
    page.write_text(f"# T\n\n{DOCS_BEGIN}\nold\n{DOCS_END}\n\nafter\n")
    replace_marked_block(page, DOCS_BEGIN, DOCS_END, docs_block(report, "dexter taxonomy --x"))
    written = page.read_text()
    assert "old" not in written and written.endswith(f"{DOCS_END}\n\nafter\n")
    assert "    dexter taxonomy --x\n" in written and "| Tripod | 2 |" in written
    assert "# Generation from gripper poses" not in written
    from dexter_lm.generation.loading import default_model_dir

    shipped = docs_block({**report, "model": str(default_model_dir())}, "dexter taxonomy")
    assert "model: the shipped default;" in shipped and str(default_model_dir()) not in shipped
    (tmp_path / "data").mkdir()
    bare = tmp_path / "bare.md"
    bare.write_text("no markers\n")
    args = argparse.Namespace(
        data=tmp_path / "data", rows=1, workers=1, max_angle=15.0, max_centre=1.5, model=None,
        out=tmp_path / "out", docs=bare,
    )  # fmt: skip
    with pytest.raises(ValueError, match="has no taxonomy markers"):
        check_arguments(args)
