"""No code runs from a data file: crafted pickles against every loader of pickled grasp files.

Each attack, if it ran, would create a marker file (or call os.system / subprocess / eval with
that effect); every test asserts the marker is absent and the error names the file and the
global it refused.
"""

from __future__ import annotations

import io
import os
import pickle
import subprocess

import numpy as np
import pytest

from data_prep.importers import import_dexgraspnet, import_dexonomy
from dexter_lm.cli import main
from dexter_lm.io.safe_pickle import UnsafePickleError, load_npy, safe_loads


class _System:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


class _Popen(_System):
    def __reduce__(self):
        return (subprocess.Popen, (["touch", str(self.marker)],))


class _Eval(_System):
    def __reduce__(self):
        return (eval, (f"open({str(self.marker)!r}, 'w').close()",))


class _RawObjectArray:
    """An object array whose contents are forged raw bytes (pointers) instead of objects."""

    def __reduce__(self):
        rebuild, args, state = np.array([1, 2], dtype=object).__reduce__()
        return rebuild, args, (*state[:4], b"\x00" * 16)


ATTACKS = {"os.system": _System, "subprocess.Popen": _Popen, "builtins.eval": _Eval}
REFUSED = {"os.system": r"(posix|nt)\.system", "subprocess.Popen": r"subprocess\.Popen",
           "builtins.eval": r"(builtins|__builtin__)\.eval"}  # fmt: skip


def _evil_npy(path, payload, kind: str = "dexonomy"):
    """A file in the dataset's own layout with the payload nested where data would be."""
    if kind == "dexonomy":
        rec = {"obj_path": "objs/x", "obj_scale": np.float64(0.06), "obj_pose": np.zeros(7),
               "grasp_qpos": np.zeros(29, np.float32), "note": [payload]}  # fmt: skip
        np.save(path, rec, allow_pickle=True)
    else:
        np.save(path, np.array([{"scale": 0.1, "qpos": {"WRJTx": payload}}], dtype=object))


@pytest.mark.parametrize("attack", list(ATTACKS))
@pytest.mark.parametrize("protocol", [2, 3, 4, 5])
def test_safe_loads_refuses_code(tmp_path, attack, protocol):
    marker = tmp_path / "pwned"
    data = pickle.dumps({"grasp": [ATTACKS[attack](marker)]}, protocol=protocol)
    with pytest.raises(UnsafePickleError, match=f"evil.npy: refused to load: .*{REFUSED[attack]}"):
        safe_loads(data, "evil.npy")
    assert not marker.exists()


@pytest.mark.parametrize("attack", list(ATTACKS))
def test_every_loader_refuses_code(tmp_path, attack, capsys):
    marker = tmp_path / "pwned"
    payload = ATTACKS[attack](marker)
    (tmp_path / "dgn" / "dataset").mkdir(parents=True)
    dgn_file = tmp_path / "dgn" / "dataset" / "core-mug-0001.npy"
    _evil_npy(dgn_file, payload, "dexgraspnet")
    (tmp_path / "dgb").mkdir()
    dgb_file = tmp_path / "dgb" / "0.npy"
    _evil_npy(dgb_file, payload)
    with pytest.raises(ValueError, match=f"{dgn_file.name}: refused to load"):
        load_npy(dgn_file)
    with pytest.raises(ValueError, match=f"{dgn_file.name}: refused to load: .*{REFUSED[attack]}"):
        import_dexgraspnet(tmp_path / "dgn")
    with pytest.raises(ValueError, match=f"{dgb_file.name}: refused to load: .*{REFUSED[attack]}"):
        import_dexonomy(tmp_path / "dgb", out_dir=tmp_path)
    for fmt, src in (("dexgraspnet", tmp_path / "dgn"), ("dexonomy", tmp_path / "dgb")):
        out = tmp_path / f"{fmt}.parquet"
        assert main(["import", "--format", fmt, "--src", str(src), "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert "refused to load" in err and "Traceback" not in err and not out.exists()
    assert not marker.exists()


def _raw_pickle(*ops: bytes) -> bytes:
    """Protocol-2 bytes from opcodes (what a hand-crafted file could hold)."""
    return b"\x80\x02" + b"".join(ops) + b"."


def test_numpy_names_cannot_be_abused(tmp_path):
    # numpy.ndarray is a token, not a callable: ndarray((10**9,)) must not run
    direct = _raw_pickle(b"cnumpy\nndarray\n", b"(K\x05tR")
    with pytest.raises(ValueError, match="numpy.ndarray called directly"):
        safe_loads(direct, "a.npy")
    # _reconstruct builds a plain, empty ndarray only
    for sub, shape in (
        (b"cnumpy\ndtype\n", b"(K\x00t"),
        (b"cnumpy\nndarray\n", b"(J\x00\xca\x9a;t"),
    ):
        bad = _raw_pickle(b"cnumpy.core.multiarray\n_reconstruct\n(", sub, shape, b"C\x01bt", b"R")
        with pytest.raises(UnsafePickleError, match="_reconstruct"):
            safe_loads(bad, "b.npy")
    # an object array whose state is raw bytes (pointers) is refused by numpy's own check
    with pytest.raises(ValueError, match="c.npy: not a readable pickle .*not returning list"):
        safe_loads(pickle.dumps(_RawObjectArray()), "c.npy")
    # an unknown global anywhere, even an innocuous-looking one, is refused before it is called
    with pytest.raises(UnsafePickleError, match="collections.OrderedDict"):
        safe_loads(pickle.dumps({"a": __import__("collections").OrderedDict()}), "d.npy")


@pytest.mark.parametrize("protocol", [0, 1, 2, 3, 4, 5])
def test_plain_data_round_trips_exactly(protocol):
    data = {
        "obj_pose": np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]),
        "obj_scale": np.float64(0.06),
        "obj_path": "assets/example_object/core_bottle_523c",
        "grasp_qpos": np.arange(29, dtype=np.float32),
        "joints": np.asfortranarray(np.arange(6.0).reshape(2, 3)),
        "n": np.int64(3),
        "fields": np.zeros(2, dtype=[("a", "<f4"), ("b", "<i2")]),
        "records": np.array([{"scale": 0.1, "qpos": {"WRJTx": 0.5}}], dtype=object),
        "misc": [1, 2.5, None, True, (3, "x"), b"raw", 1 + 2j],
    }
    back = safe_loads(pickle.dumps(data, protocol=protocol))
    assert back.keys() == data.keys()
    for key, value in data.items():
        assert type(back[key]) is type(value), key
        if isinstance(value, np.ndarray):
            assert back[key].dtype == value.dtype and back[key].shape == value.shape, key
            assert back[key].flags.f_contiguous == value.flags.f_contiguous, key
            if value.dtype != object:
                np.testing.assert_array_equal(back[key], value)
        else:
            assert back[key] == value, key
    assert back["records"][0] == {"scale": 0.1, "qpos": {"WRJTx": 0.5}}


def test_load_npy_reads_numeric_arrays_without_pickles_and_refuses_junk(tmp_path):
    np.save(tmp_path / "a.npy", np.arange(6.0).reshape(2, 3))
    np.testing.assert_array_equal(load_npy(tmp_path / "a.npy"), np.arange(6.0).reshape(2, 3))
    (tmp_path / "junk.npy").write_bytes(b"garbage")
    with pytest.raises(ValueError, match="junk.npy: not a .npy file"):
        load_npy(tmp_path / "junk.npy")
    buf = io.BytesIO()
    np.save(buf, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    (tmp_path / "cut.npy").write_bytes(buf.getvalue()[:-5])
    with pytest.raises(ValueError, match="cut.npy: not a readable pickle"):
        load_npy(tmp_path / "cut.npy")
    with pytest.raises(ValueError, match="missing.npy: cannot read"):
        load_npy(tmp_path / "missing.npy")


def test_real_release_files_load_as_with_numpy(dexgraspnet_dir):
    """The restricted loader reads the real (trusted) DexGraspNet files exactly as numpy does."""
    for f in sorted((dexgraspnet_dir / "dataset").glob("*.npy")):
        ours, theirs = load_npy(f), np.load(f, allow_pickle=True)
        assert ours.shape == theirs.shape and len(ours) > 200
        for a, b in zip(ours, theirs):
            assert a["scale"] == b["scale"] and a["qpos"] == b["qpos"]
