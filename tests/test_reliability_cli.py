"""Reliability of the ``dexter`` commands: a user's mistake or a broken file is one line that
names the file or option and exit code 2 (never a traceback); no command writes over its own
input; a failed write leaves neither a temporary file nor a damaged output; nonsense input is
refused with the reason. A genuine bug still shows its traceback, with exit code 1."""

from __future__ import annotations

import errno
import hashlib
import json
import shutil
import subprocess
import time
from argparse import Namespace
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import trimesh
from eval_fixtures import WRAP_QPOS, away_qpos, cylinder_pieces

import dexter_lm.cli.inspect_cmd as inspect_cmd
from data_prep.objects.convex import FACES_ON_HULL_BUDGET, faces_on_hull
from dexter_lm.cli import checks, main
from dexter_lm.geometry.convex_obj import save_convex_pieces
from dexter_lm.grasp.grasp import Grasp
from dexter_lm.grasp.table import GraspTable, read_grasp_table, write_grasp_table
from dexter_lm.io import atomic
from dexter_lm.modeling import DexterForGraspGeneration, DexterProcessor

REPO = Path(__file__).resolve().parents[1]
DEFAULT_MODEL = REPO / "dexter_lm" / "default_model"


def _run(argv: list[str], capsys) -> tuple[int, str]:
    code = main([str(a) for a in argv])
    err = capsys.readouterr().err
    if code == 2:
        assert "Traceback" not in err, err
    return code, err


def _digest(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _leftovers(folder: Path) -> list[Path]:
    return [p for p in Path(folder).rglob("*") if ".tmp" in p.name or p.name.endswith(".part")]


@pytest.fixture()
def cylinder(tmp_path) -> tuple[Path, Path]:
    """A convex-pieces cylinder and a two-grasp table on it (wrap, opened)."""
    obj = tmp_path / "cylinder.obj"
    save_convex_pieces(obj, cylinder_pieces())
    table = GraspTable(
        Grasp(np.stack([WRAP_QPOS, away_qpos()])),
        ["cyl", "cyl"],
        [str(obj)] * 2,
        np.ones(2),
        grasp_id=["wrap", "away"],
    )
    path = tmp_path / "grasps.parquet"
    write_grasp_table(path, table)
    return obj, path


def _gen(obj: Path, out: Path, *extra: str) -> list[str]:
    return [
        "generate",
        "--object",
        obj,
        "--instruction",
        "hold it",
        "--num-samples",
        "1",
        "--out",
        out,
        "--no-refine",
        *extra,
    ]


# -- class 4: no command writes over its own input ------------------------------------------


def test_no_command_writes_over_its_input(cylinder, tmp_path, capsys):
    obj, table = cylinder
    before = {p: _digest(p) for p in (obj, table)}
    cases = [
        (_gen(obj, obj), "is the --object input"),
        # the convex pieces are written beside --out as OUT_STEM.convex.obj
        (_gen(tmp_path / "g.convex.obj", tmp_path / "g.parquet"), "is the --object input"),
        (["prep", "contacts", "--table", table, "--out", table], "is the --table input"),
        (
            [
                "prep",
                "contacts",
                "--table",
                table,
                "--out",
                tmp_path / "c.parquet",
                "--points-out",
                table,
            ],
            "is the --table input",
        ),
        (["eval", table, "--out", table], "is a file; the output is a folder"),
        (["train", "--data", tmp_path, "--output-dir", tmp_path], "is the --data input"),
    ]
    shutil.copy(obj, tmp_path / "g.convex.obj")
    for argv, message in cases:
        code, err = _run(argv, capsys)
        assert code == 2 and message in err, (argv, err)
    assert {p: _digest(p) for p in before} == before
    assert not (tmp_path / "c.parquet").exists()


def test_outputs_inside_an_input_folder_are_refused(cylinder, tmp_path, capsys):
    obj, table = cylinder
    # an evaluation folder whose report files would replace the table it reads
    out = tmp_path / "eval"
    out.mkdir()
    inside = out / "eval_info.json"
    shutil.copy(table, inside)
    code, err = _run(["eval", inside, "--out", out], capsys)
    assert code == 2 and "would be written over the grasps table input" in err
    # a dataset build replaces --out as a whole: a table inside it would be deleted
    data = tmp_path / "data"
    (data / "meta").mkdir(parents=True)
    (data / "meta" / "info.json").write_text("{}")
    shutil.copy(table, data / "mine.parquet")
    code, err = _run(["prep", "build", "--tables", data / "mine.parquet", "--out", data], capsys)
    assert code == 2 and "which the build replaces" in err and (data / "mine.parquet").exists()
    # an object store inside its mesh folder: the next run would import the store's meshes
    meshes = tmp_path / "meshes"
    meshes.mkdir()
    shutil.copy(obj, meshes / "a.obj")
    code, err = _run(["prep", "objects", "--mesh-dir", meshes, "--out", meshes / "store"], capsys)
    assert code == 2 and "overlap" in err
    # a fresh run writes RUN/run_config.yaml: not over the --config it reads
    run = tmp_path / "run"
    run.mkdir()
    shutil.copy(REPO / "configs" / "tiny.yaml", run / "run_config.yaml")
    code, err = _run(
        ["train", "--config", run / "run_config.yaml", "--data", data, "--output-dir", run], capsys
    )
    assert code == 2 and "would be written over the --config input" in err


# -- class 5: messages, not tracebacks ------------------------------------------------------


def test_broken_model_files_are_named(cylinder, tmp_path, capsys):
    obj, _ = cylinder
    model = tmp_path / "model"
    shutil.copytree(DEFAULT_MODEL, model)
    weights = model / "model.safetensors"
    data = weights.read_bytes()
    for damaged, message in (
        (data[: len(data) // 2], "file not fully covered"),
        (b"\x00" * 64, "unreadable"),
        (b"", "unreadable"),
    ):
        weights.write_bytes(damaged)
        code, err = _run(_gen(obj, tmp_path / "o.parquet", "--model", model), capsys)
        assert code == 2 and f"model weights '{weights}' are unreadable" in err and message in err
    weights.write_bytes(data)
    (model / "config.json").write_text('{"model_type": "dexter", ')
    code, err = _run(_gen(obj, tmp_path / "o.parquet", "--model", model), capsys)
    assert code == 2 and f"'{model / 'config.json'}' is not valid JSON" in err
    assert not (tmp_path / "o.parquet").exists() and not _leftovers(tmp_path)


@pytest.mark.parametrize(
    ("name", "content", "message"),
    [
        ("bad_vertex.obj", b"v 0 0 0\nv 1 0 0\nv a b c\nf 1 2 3\n", "bad_vertex.obj:3: bad vertex"),
        ("bad_face.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 9\n", "refers to vertex 9"),
        ("words.obj", b"f one two three\n", "words.obj:1: bad face line"),
        ("binary.obj", bytes(range(256)) * 4, "not a text OBJ file"),
        ("cut.stl", b"solid x\nfacet normal 0 0 1\n outer loop\n vertex 0 0", "cut.stl"),
        ("empty.ply", b"", "empty.ply"),
    ],
)
def test_malformed_meshes_are_named(tmp_path, capsys, name, content, message):
    mesh = tmp_path / name
    mesh.write_bytes(content)
    code, err = _run(_gen(mesh, tmp_path / "o.parquet"), capsys)
    assert code == 2 and message in err and "--object" in err
    assert not (tmp_path / "o.parquet").exists()


def test_huge_meshes_are_checked_in_bounded_time_and_memory():
    """faces_on_hull (does an OBJ hold convex pieces?) multiplied every face by every hull
    facet at once: about 800 GiB for a 300k-face mesh. Now it works in blocks, and a piece
    too large to test is sent to the decomposition instead."""
    small = trimesh.creation.icosphere(subdivisions=4)  # exact test, several blocks
    assert faces_on_hull(np.asarray(small.vertices), np.asarray(small.faces))
    cup = trimesh.creation.annulus(r_min=0.5, r_max=1.0, height=1.0)
    assert not faces_on_hull(np.asarray(cup.vertices), np.asarray(cup.faces))
    big = trimesh.creation.icosphere(subdivisions=7)
    assert len(big.faces) > 300_000 and len(big.faces) ** 2 > FACES_ON_HULL_BUDGET
    t0 = time.perf_counter()
    assert not faces_on_hull(np.asarray(big.vertices), np.asarray(big.faces))
    assert time.perf_counter() - t0 < 10


def test_output_paths_that_cannot_be_written(cylinder, tmp_path, capsys):
    obj, table = cylinder
    folder = tmp_path / "a_folder"
    folder.mkdir()
    code, err = _run(_gen(obj, folder), capsys)
    assert code == 2 and f"--out: '{folder}' is a folder" in err
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    code, err = _run(["prep", "contacts", "--table", table, "--out", blocker / "c.parquet"], capsys)
    assert code == 2 and f"'{blocker}' is a file, not a folder" in err
    code, err = _run(["prep", "synth", "--objects", tmp_path, "--out", blocker], capsys)
    assert code == 2 and "is a file; the output is a folder" in err
    code, err = _run(
        ["generate", "--object", obj, "--instruction", "x", "--out", tmp_path / "o.csv"], capsys
    )
    assert code == 2 and "should be a .parquet grasp table" in err


def test_a_full_disk_leaves_the_old_output_and_no_temporary(
    cylinder, tmp_path, capsys, monkeypatch
):
    """The write fails half-way (ENOSPC): exit 2 naming the output, the file that was there
    is untouched and the temporary is gone."""
    _, table = cylinder
    out = tmp_path / "contacts.parquet"
    out.write_bytes(b"the previous output")
    real = pq.write_table

    def half_then_full(arrow, where, **kwargs):
        Path(where).write_bytes(b"PAR1 half a file")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(pq, "write_table", half_then_full)
    code, err = _run(
        ["prep", "contacts", "--table", table, "--out", out, "--workers", "1", "--no-progress"],
        capsys,
    )
    assert code == 2 and f"{out}: No space left on device (the disk is full" in err
    assert out.read_bytes() == b"the previous output" and not _leftovers(tmp_path)
    monkeypatch.setattr(pq, "write_table", real)


def test_a_real_full_disk(cylinder, tmp_path, capsys):
    """The same on a real 64 KiB tmpfs (where this machine allows mounting one)."""
    _, table = cylinder
    disk = tmp_path / "disk"
    disk.mkdir()
    mount = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(disk)], capture_output=True
    )
    if mount.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here: {mount.stderr.decode().strip()}")
    try:
        (disk / "filler").write_bytes(b"\0" * (60 * 1024))
        code, err = _run(
            [
                "prep",
                "contacts",
                "--table",
                table,
                "--out",
                disk / "c.parquet",
                "--workers",
                "1",
                "--no-progress",
            ],
            capsys,
        )
        assert code == 2 and "No space left on device" in err and "c.parquet" in err
        assert sorted(p.name for p in disk.iterdir()) == ["filler"]
    finally:
        subprocess.run(["umount", str(disk)], check=False)


def test_damaged_tables_are_refused_never_misread(cylinder, tmp_path, capsys):
    _, table = cylinder
    data = table.read_bytes()
    good = read_grasp_table(table)
    for pos in np.linspace(8, len(data) - 9, 40).astype(int):  # single bit flips all over
        rotten = bytearray(data)
        rotten[pos] ^= 0x10
        path = tmp_path / f"rot_{pos}.parquet"
        path.write_bytes(bytes(rotten))
        try:
            back = read_grasp_table(path)
        except ValueError as err:
            assert str(path) in str(err)
            continue
        # a flip in bytes that hold no value (padding, statistics) may read: then unchanged
        np.testing.assert_array_equal(back.grasps.qpos, good.grasps.qpos)
        assert back.grasp_id == good.grasp_id and back.object_path == good.object_path
    (tmp_path / "cut.parquet").write_bytes(data[: len(data) // 2])
    for argv in (
        ["inspect", tmp_path / "cut.parquet"],
        ["eval", tmp_path / "cut.parquet", "--out", tmp_path / "e"],
    ):
        code, err = _run(argv, capsys)
        assert code == 2 and "cut.parquet: not a readable parquet grasp table" in err


def _raw_table(path: Path, **columns) -> Path:
    base = {
        "grasp_id": ["a"],
        "object_id": ["cyl"],
        "object_path": ["x.obj"],
        "object_scale": [1.0],
        "object_pose": [[0, 0, 0, 1, 0, 0, 0]],
        "category": [None],
        "layout": ["dexter29"],
        "grasp": [list(WRAP_QPOS)],
        "pregrasp": [None],
        "squeeze": [None],
        "contacts": [None],
        "instruction": [None],
        "grasp_type": [None],
        "source": ["test"],
    }
    base.update(columns)
    pq.write_table(pa.table(base), path)
    return path


@pytest.mark.parametrize(
    ("columns", "message"),
    [
        ({"object_id": [None]}, "column 'object_id' is null in 1 row(s), first row 0"),
        ({"grasp_id": [None]}, "column 'grasp_id' is null"),
        ({"object_scale": [None]}, "object_scale of row 0 is None"),
        ({"object_scale": [-1.0]}, "object_scale of row 0 is -1.0"),
        (
            {
                k: []
                for k in (
                    "grasp_id",
                    "object_id",
                    "object_path",
                    "object_scale",
                    "object_pose",
                    "category",
                    "layout",
                    "grasp",
                    "pregrasp",
                    "squeeze",
                    "contacts",
                    "instruction",
                    "grasp_type",
                    "source",
                )
            },
            "the grasp table is empty (no rows)",
        ),
    ],
)
def test_tables_with_missing_values_are_named(tmp_path, capsys, columns, message):
    path = _raw_table(tmp_path / "t.parquet", **columns)
    for argv in (["inspect", path], ["eval", path, "--out", tmp_path / "e"]):
        code, err = _run(argv, capsys)
        assert code == 2 and message in err and str(path) in err, (argv, err)
        assert "unsupported layout(s) []" not in err


def test_malformed_recipes_are_named(tmp_path, capsys):
    cases = {
        "objects: [\n": "not a valid YAML recipe",
        "workers: two\n": "workers: expected int, got 'two'",
        "synth:\n  attempts: many\n": "synth.attempts: expected int",
        "objects: 3\n": "objects: expected a mapping",
        "\tbad: tab\n": "not a valid YAML recipe",
    }
    for text, message in cases.items():
        recipe = tmp_path / "r.yaml"
        recipe.write_text(text)
        code, err = _run(["prep", "recipe", recipe, "--out", tmp_path / "o"], capsys)
        assert code == 2 and message in err and str(recipe) in err, (text, err)


def test_a_bug_keeps_its_traceback(monkeypatch, tmp_path, capsys):
    def broken(args):
        return {}["missing"]

    monkeypatch.setattr(inspect_cmd, "run", broken)
    code = main(["inspect", str(tmp_path / "t.parquet")])
    err = capsys.readouterr().err
    assert code == 1 and "Traceback" in err and "internal error: KeyError" in err


def test_environment_failures_are_messages(monkeypatch, tmp_path, capsys):
    for exc, message in (
        (PermissionError(errno.EACCES, "Permission denied", "/data/x"), "/data/x: Permission"),
        (MemoryError(), "out of memory"),
        (OSError(errno.EROFS, "Read-only file system", "/ro/y"), "file system is read-only"),
    ):

        def fail(args, exc=exc):
            raise exc

        monkeypatch.setattr(inspect_cmd, "run", fail)
        code, err = _run(["inspect", tmp_path / "t.parquet"], capsys)
        assert code == 2 and message in err


# -- class 6 and 7: nonsense is refused, messages say what is wrong -------------------------


@pytest.fixture(scope="module")
def default_model():
    return (
        DexterForGraspGeneration.from_pretrained(DEFAULT_MODEL).eval(),
        DexterProcessor.from_pretrained(DEFAULT_MODEL),
    )


def _cloud(offset=(0.0, 0.0, 0.0), scale: float = 1.0) -> np.ndarray:
    mesh = trimesh.creation.cylinder(radius=0.03, height=0.14, sections=32)
    pts, _ = trimesh.sample.sample_surface(mesh, 4000, seed=0)
    return np.asarray(pts) * scale + np.asarray(offset)


def _args(**kw) -> Namespace:
    base = {"object": Path("obj.obj"), "scale": 1.0, "instruction": "hold it", "contact": []}
    return Namespace(**{**base, **kw})


def test_generate_refuses_nonsense_objects_and_requests(default_model):
    model, processor = default_model
    ok = _cloud()
    checks.check_generate_object(_args(), ok, processor, model)  # a real request passes
    checks.check_generate_object(_args(), _cloud((10.0, 0, 0)), processor, model)  # far is fine
    refusals = [
        (_args(), _cloud(scale=1000.0), r"probably in millimetres\. Pass --scale 0\.001"),
        (_args(), _cloud((0, 0, 250.0)), "lies 250 m from its own origin"),
        (_args(instruction="hold the mug " * 8000), ok, "past the model's context of 512"),
        (_args(instruction="   "), ok, "--instruction: is empty"),
        # within the model's contact range, 14 cm from the cylinder's rim
        (_args(contact=["rh_thdistal@0.14,0.08,0.125"]), ok, r"1[34]\.\d cm from the object's"),
    ]
    for args, points, message in refusals:
        with pytest.raises(checks.CliError, match=message):
            checks.check_generate_object(args, points, processor, model)
    # on the surface, and a link without a position, are steering the model can follow
    checks.check_generate_object(
        _args(contact=["rh_thdistal@0.03,0.0,0.0", "rh_ffdistal"]), ok, processor, model
    )


def test_generate_refuses_a_millimetre_mesh_end_to_end(tmp_path, capsys):
    mesh = trimesh.creation.cylinder(radius=30, height=140, sections=32)  # a bottle in mm
    mesh.export(tmp_path / "bottle_mm.obj")
    code, err = _run(_gen(tmp_path / "bottle_mm.obj", tmp_path / "o.parquet"), capsys)
    assert code == 2 and "probably in millimetres" in err and "--scale 0.001" in err
    assert not list(tmp_path.glob("o*"))  # neither the table nor its convex pieces


def test_generate_handles_a_mesh_far_from_its_origin(tmp_path, capsys):
    """The model works in the cloud's centred frame and the evaluation at the object's centre
    of mass, so a mesh 10 m from its origin gets the same grasps, moved with it."""
    shift = np.array([10.0, -3.0, 4.0])
    mesh = trimesh.creation.cylinder(radius=0.03, height=0.14, sections=32)
    mesh.export(tmp_path / "near.obj")
    mesh.apply_translation(shift)
    mesh.export(tmp_path / "far.obj")
    tables = {}
    for name in ("near", "far"):
        out = tmp_path / f"{name}.parquet"
        argv = _gen(tmp_path / f"{name}.obj", out)
        argv[argv.index("--num-samples") + 1] = "3"
        code, err = _run(argv, capsys)
        assert code == 0, err
        tables[name] = read_grasp_table(out)
    near, far = tables["near"].grasps.qpos, tables["far"].grasps.qpos.copy()
    far[:, :3] -= shift
    np.testing.assert_allclose(far, near, atol=1e-5)


def test_outputs_get_ordinary_permissions(cylinder, tmp_path):
    """Atomic writes go through a private temporary; the file they leave is not private."""
    _, table = cylinder
    write_grasp_table(tmp_path / "t.parquet", read_grasp_table(table))
    assert (tmp_path / "t.parquet").stat().st_mode & 0o777 == 0o666 & ~atomic._UMASK
    (tmp_path / "t.parquet").chmod(0o640)  # a replaced file keeps its mode
    write_grasp_table(tmp_path / "t.parquet", read_grasp_table(table))
    assert (tmp_path / "t.parquet").stat().st_mode & 0o777 == 0o640


def test_prep_objects_that_keeps_nothing_fails(tmp_path, capsys):
    meshes = tmp_path / "meshes"
    meshes.mkdir()
    code, err = _run(["prep", "objects", "--mesh-dir", meshes, "--out", tmp_path / "s"], capsys)
    assert code == 2 and "no mesh files" in err
    flat = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], [[0, 1, 2], [1, 3, 2]])
    flat.export(meshes / "flat.obj")
    code, err = _run(["prep", "objects", "--mesh-dir", meshes, "--out", tmp_path / "s"], capsys)
    assert code == 2 and "refused" in err and "holds no object" in err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (
            [
                "generate",
                "--object",
                "{obj}",
                "--instruction",
                "x",
                "--out",
                "{tmp}/o.parquet",
                "--batch-size",
                "0",
            ],
            "--batch-size: must be >= 1, got 0",
        ),
        (["eval", "{table}", "--out", "{tmp}/e", "--timeout", "0"], "--timeout: must be a pos"),
        (["eval", "{table}", "--out", "{tmp}/e", "--delta", "nan"], "--delta: must be a pos"),
        (["eval", "{table}", "--out", "{tmp}/e", "--workers", "0"], "--workers: must be >= 1"),
        (
            ["prep", "synth", "--objects", "{tmp}", "--out", "{tmp}/s", "--attempts", "0"],
            "--attempts: must be >= 1, got 0",
        ),
        (
            ["prep", "synth", "--objects", "{tmp}", "--out", "{tmp}/s", "--timeout", "-1"],
            "--timeout: must be > 0",
        ),
        (
            [
                "prep",
                "contacts",
                "--table",
                "{table}",
                "--out",
                "{tmp}/c.parquet",
                "--threshold",
                "0",
            ],
            "--threshold: must be a positive distance",
        ),
        (
            ["prep", "objects", "--out", "{tmp}/s", "--mesh-dir", "{tmp}", "--mesh-scale", "0"],
            "--mesh-scale: must be a positive number",
        ),
        (["prep", "recipe", "{tmp}/none.yaml", "--out", "{tmp}/r"], "recipe not found"),
        (["train", "--data", "{tmp}/nothing", "--output-dir", "{tmp}/run"], "--data: "),
    ],
)
def test_bad_options_say_what_is_wrong(cylinder, tmp_path, capsys, argv, message):
    obj, table = cylinder
    argv = [a.format(obj=obj, table=table, tmp=tmp_path) for a in argv]
    code, err = _run(argv, capsys)
    assert code == 2 and message in err, err
    assert "range() arg 3" not in err


def test_eval_of_an_empty_table_says_so(tmp_path, capsys):
    path = _raw_table(tmp_path / "t.parquet")
    empty = pq.read_table(path).slice(0, 0)
    pq.write_table(empty, tmp_path / "empty.parquet")
    code, err = _run(["eval", tmp_path / "empty.parquet", "--out", tmp_path / "e"], capsys)
    assert code == 2 and "is empty (no rows): nothing to evaluate" in err
    info = json.dumps({"never": "written"})
    assert not (tmp_path / "e" / "eval_info.json").exists(), info


def test_model_option_names_the_shipped_model_as_default(tmp_path):
    # 'default' means the shipped model in every command's --model, as it does in
    # train.init_from and dexter prep self; any other value is a path
    import argparse
    import importlib

    from dexter_lm.cli import COMMANDS

    data = ["--data", str(tmp_path)]
    out = ["--out", str(tmp_path / "o")]
    commands = (["probe", *data, *out], ["taxonomy", *data, *out], ["results", *data, *out],
                ["demo", *out],
                ["generate", "--object", "o.obj", "--instruction", "x", *out])  # fmt: skip
    for argv in commands:
        parser = argparse.ArgumentParser()
        importlib.import_module(COMMANDS[argv[0]][0]).add_arguments(parser)
        assert parser.parse_args([*argv[1:], "--model", "default"]).model is None, argv
        assert parser.parse_args([*argv[1:], "--model", "runs/m"]).model == Path("runs/m"), argv
