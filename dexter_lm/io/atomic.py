"""Atomic file writes: a reader sees the old file or the whole new one, never half of it.

Every file the project writes goes through :func:`atomic_path` (or the text / bytes / JSON
helpers built on it): the content is written to a uniquely named temporary file in the same
folder (``.NAME.XXXX.tmp``; unique, so two processes writing the same path cannot collide),
then renamed over ``path``. If writing fails (an exception, a full disk, Ctrl-C), the
temporary file is removed and ``path`` is left as it was.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any


def _read_umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


_UMASK = _read_umask()  # read once, at import: os.umask can only be read by setting it


@contextlib.contextmanager
def atomic_path(path: str | Path, suffix: str = ".tmp") -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on a clean exit it replaces ``path``.

    ``suffix`` lets writers that infer a format from the name (``.obj``, ``.parquet``) keep
    it. The parent folder is created if needed."""
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(errno.EISDIR, "is a folder, not a file", str(path))
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    # mkstemp makes the file private (0600); the result gets the mode a plain open() would
    # give it (or keeps the one of the file it replaces)
    os.fchmod(fd, path.stat().st_mode & 0o7777 if path.exists() else 0o666 & ~_UMASK)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        os.replace(tmp, path)
    except OSError as err:
        if err.filename is None or str(err.filename).startswith(str(tmp)):
            # name the file the user asked for, not the temporary one (already removed)
            raise OSError(err.errno, err.strerror or str(err), str(path)) from err
        raise
    finally:
        tmp.unlink(missing_ok=True)


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def atomic_write_text(path: str | Path, text: str) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


def atomic_write_json(path: str | Path, data: Any, indent: int | None = 2) -> Path:
    """``data`` as JSON (a trailing newline), written atomically."""
    return atomic_write_text(path, json.dumps(data, indent=indent) + "\n")
