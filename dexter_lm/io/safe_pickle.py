"""Read pickled data files without running code from them.

DexGraspNet's ``dataset/<object>.npy`` and Dexonomy / DexGraspBench's grasp ``.npy`` files are
object arrays: a pickle of Python dicts holding numpy arrays. ``np.load(allow_pickle=True)``
hands that pickle to :mod:`pickle`, which calls whatever global the file names, so a crafted
file runs arbitrary code (``os.system``, ``subprocess.Popen``, ``builtins.eval`` …) the moment
it is opened. Every loader of these formats goes through :func:`load_npy` instead.

The restricted unpickler rebuilds only plain data: dicts, lists, tuples, str, bytes, bool,
int, float, complex, None, and numpy arrays, dtypes and scalars. Those need exactly five
globals, each replaced by a checked stand-in rather than the real callable:

- ``numpy.dtype``: built from a type string or a field list, never from an arbitrary object;
- ``numpy.core.multiarray._reconstruct`` (``numpy._core`` in numpy 2): only an empty
  ``ndarray`` of the plain ``ndarray`` class, whose contents the pickle then fills;
- ``numpy.core.multiarray.scalar``: a numpy scalar from a dtype and its raw bytes;
- ``numpy.core.numeric._frombuffer`` (pickle protocol 5): an array from a byte buffer;
- ``builtins.complex`` and ``_codecs.encode(str, "latin1")`` (protocol 0–2 files), Python 2
  module names being read as Python 3 spells them.

``numpy.ndarray`` itself resolves to a token that only ``_reconstruct`` accepts, so a file
cannot call ``ndarray(...)`` on its own. Any other global is refused with a
:class:`UnsafePickleError` (a ``ValueError``) naming the file and the global, before anything
is called. What this does not bound is size: a file can still ask for a large allocation,
which fails with a MemoryError rather than running code.
"""

from __future__ import annotations

import _compat_pickle
import io
import pickle
from pathlib import Path
from typing import Any

import numpy as np
from numpy.lib import format as npy_format

MAX_HEADER_SIZE = 10_000  # numpy's own default cap on a .npy header

# what a real object-array npy file of these datasets may name, numpy 1.x and 2.x spellings
_NUMPY_CORE = ("numpy.core.multiarray", "numpy._core.multiarray")
_NUMPY_NUMERIC = ("numpy.core.numeric", "numpy._core.numeric")


class UnsafePickleError(ValueError):
    """A pickle that names a global outside the plain-data allowlist."""


class _NdarrayToken:
    """Stands for ``numpy.ndarray`` inside a pickle: an argument, never a callable."""

    def __call__(self, *args: Any, **kwargs: Any) -> None:
        raise UnsafePickleError("numpy.ndarray called directly (only _reconstruct may build one)")

    def __repr__(self) -> str:
        return "numpy.ndarray (token)"


_NDARRAY = _NdarrayToken()


def _is_int_tuple(value: Any) -> bool:
    return isinstance(value, tuple) and all(
        isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in value
    )


def _safe_dtype(spec: Any, align: bool = False, copy: bool = False) -> np.dtype:
    # numpy pickles a dtype as dtype(type string, align, copy) then BUILD with its state; a
    # structured dtype's fields arrive through that state, already unpickled as plain data
    if not isinstance(spec, (str, bytes, list, tuple, dict)):
        raise UnsafePickleError(f"numpy.dtype from a {type(spec).__name__}")
    if isinstance(spec, bytes):
        spec = spec.decode("latin1")
    return np.dtype(spec, align=bool(align), copy=bool(copy))


def _safe_reconstruct(subtype: Any, shape: Any, dtype_code: Any) -> np.ndarray:
    # numpy always writes _reconstruct(ndarray, (0,), b'b') and fills the array by BUILD
    if subtype is not _NDARRAY:
        raise UnsafePickleError(f"_reconstruct of {subtype!r} (only numpy.ndarray is rebuilt)")
    if not _is_int_tuple(shape) or int(np.prod(shape)) != 0:
        raise UnsafePickleError(f"_reconstruct with shape {shape!r} (numpy writes an empty one)")
    if isinstance(dtype_code, str):
        dtype_code = dtype_code.encode("latin1")
    if not isinstance(dtype_code, bytes) or len(dtype_code) > 8:
        raise UnsafePickleError(f"_reconstruct with dtype {dtype_code!r}")
    return np.ndarray(shape, dtype=dtype_code.decode("latin1"))


def _safe_scalar(dtype: Any, raw: Any = None) -> Any:
    if not isinstance(dtype, np.dtype):
        raise UnsafePickleError(f"numpy scalar of {type(dtype).__name__} (need a numpy dtype)")
    if dtype.hasobject:
        return raw  # an object scalar is its (already unpickled, plain) value
    if isinstance(raw, str):
        raw = raw.encode("latin1")  # Python 2 pickles carry the bytes as str
    if not isinstance(raw, bytes) or len(raw) != dtype.itemsize:
        raise UnsafePickleError(f"numpy scalar of dtype {dtype} from {type(raw).__name__}")
    return np.frombuffer(raw, dtype=dtype)[0].copy()


def _safe_frombuffer(buf: Any, dtype: Any, shape: Any, order: Any) -> np.ndarray:
    if not isinstance(dtype, np.dtype) or dtype.hasobject:
        raise UnsafePickleError(f"_frombuffer with dtype {dtype!r}")
    if not isinstance(buf, (bytes, bytearray)) or not _is_int_tuple(shape) or order not in "CF":
        raise UnsafePickleError("_frombuffer with a malformed buffer, shape or order")
    return np.frombuffer(bytes(buf), dtype=dtype).reshape(shape, order=order).copy(order="K")


def _safe_encode(text: Any, encoding: Any = "utf-8") -> bytes:
    # protocol-2 pickles written by Python 3 spell bytes as _codecs.encode(str, "latin1")
    if not isinstance(text, str) or encoding not in ("latin1", "latin-1"):
        raise UnsafePickleError(f"_codecs.encode({type(text).__name__}, {encoding!r})")
    return text.encode("latin1")


_ALLOWED: dict[tuple[str, str], Any] = {
    ("numpy", "ndarray"): _NDARRAY,
    ("numpy", "dtype"): _safe_dtype,
    ("builtins", "complex"): complex,
    ("_codecs", "encode"): _safe_encode,
    **{(m, "_reconstruct"): _safe_reconstruct for m in _NUMPY_CORE},
    **{(m, "scalar"): _safe_scalar for m in _NUMPY_CORE},
    **{(m, "_frombuffer"): _safe_frombuffer for m in _NUMPY_NUMERIC},
}


class RestrictedUnpickler(pickle.Unpickler):
    """An unpickler that resolves only the plain-data globals listed in this module."""

    def __init__(self, file: io.BufferedIOBase, source: str) -> None:
        super().__init__(file, encoding="latin1")  # numpy's choice for Python 2 numeric data
        self.source = source

    def find_class(self, module: str, name: str) -> Any:
        # Python 2 names (protocol < 3: __builtin__, commands …) as Python 3 spells them
        if (module, name) in _compat_pickle.NAME_MAPPING:
            module, name = _compat_pickle.NAME_MAPPING[(module, name)]
        module = _compat_pickle.IMPORT_MAPPING.get(module, module)
        try:
            return _ALLOWED[(module, name)]
        except KeyError:
            raise UnsafePickleError(
                f"{self.source}: refused to load: the pickle names {module}.{name}, which is "
                "code, not data (a data file may hold only dicts, lists, strings, numbers and "
                "numpy arrays; nothing from it was run)"
            ) from None

    def persistent_load(self, pid: Any) -> Any:
        raise UnsafePickleError(f"{self.source}: refused to load: persistent id {pid!r}")


def safe_loads(data: bytes, source: str = "<bytes>") -> Any:
    """Unpickle ``data`` with :class:`RestrictedUnpickler`; ``source`` names it in errors."""
    try:
        return RestrictedUnpickler(io.BytesIO(data), source).load()
    except UnsafePickleError as err:
        if str(err).startswith(source):
            raise
        raise UnsafePickleError(f"{source}: refused to load: {err}") from None
    except Exception as err:  # noqa: BLE001 - a truncated or malformed pickle, any kind
        raise ValueError(f"{source}: not a readable pickle ({type(err).__name__}: {err})") from err


def load_npy(path: str | Path) -> np.ndarray:
    """A ``.npy`` file as an array; an object array is unpickled with the restricted unpickler.

    Numeric arrays are read by numpy with pickles disabled. Raises ``ValueError`` naming the
    file for anything that is not a well-formed ``.npy`` of plain data, and
    :class:`UnsafePickleError` (a ``ValueError``) for a pickle that names code.
    """
    path = Path(path)
    try:
        with path.open("rb") as fh:
            try:
                version = npy_format.read_magic(fh)
                if version == (1, 0):
                    header = npy_format.read_array_header_1_0(fh, max_header_size=MAX_HEADER_SIZE)
                elif version in ((2, 0), (3, 0)):
                    header = npy_format.read_array_header_2_0(fh, max_header_size=MAX_HEADER_SIZE)
                else:
                    raise ValueError(f"unknown .npy format version {version}")
            except (ValueError, EOFError) as err:
                raise ValueError(f"{path}: not a .npy file ({err})") from err
            shape, fortran, dtype = header
            if not dtype.hasobject:
                fh.seek(0)
                return np.load(fh, allow_pickle=False)
            payload = fh.read()
    except OSError as err:
        raise ValueError(f"{path}: cannot read ({err.strerror or err})") from err
    array = safe_loads(payload, str(path))
    if not isinstance(array, np.ndarray) or array.shape != tuple(shape):
        got = array.shape if isinstance(array, np.ndarray) else type(array).__name__
        raise ValueError(f"{path}: the pickle holds {got}, the header says shape {shape}")
    return array
