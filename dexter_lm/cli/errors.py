"""Which failures are the user's (a message, exit code 2) and which are bugs (a traceback, 1).

A command reports a bad input, option or environment by raising ``ValueError`` (or
:class:`CliError`) with a message that names the file or option; the checks in
:mod:`dexter_lm.cli.checks` and the readers do so. Beyond those, some failures are the
machine's or the input's whatever the code: an ``OSError`` (a full disk, a folder where a file
was expected, no permission), memory exhausted, or a file format library refusing a corrupt
file. Everything else is a bug, and keeps its traceback so it can be fixed.
"""

from __future__ import annotations

import errno
import pickle
import zipfile

from dexter_lm.parallel import BackendError, WorkerLost

# format errors of libraries that read user files, by class name (importing each library just
# to name its exception class would slow every command down)
_FORMAT_ERRORS = {"SafetensorError", "YAMLError", "ScannerError", "ParserError", "DecodeError",
                  "HeaderTooLarge"}  # fmt: skip

_OS_HINTS = {
    errno.ENOSPC: "the disk is full: free some space and rerun (nothing half-written was kept)",
    errno.EDQUOT: "the disk quota is exhausted: free some space and rerun",
    errno.EROFS: "the file system is read-only: choose an output on a writable disk",
    errno.EACCES: "permission denied: choose a path you may write, or fix its permissions",
    errno.EISDIR: "a folder is in the way where a file was expected",
    errno.ENOTDIR: "a file is in the way where a folder was expected",
}


class CliError(Exception):
    """A user-facing error: printed without a traceback, exit code 2."""


def user_message(err: BaseException) -> str | None:
    """The message to print for a failure the user can fix, or None for an internal bug."""
    if isinstance(err, (CliError, ValueError, FileNotFoundError)):
        return str(err)
    if isinstance(err, OSError):
        return _os_message(err)
    if isinstance(err, (WorkerLost, BackendError)):
        return str(err)
    if isinstance(err, MemoryError):
        return (
            "out of memory: the input is too large for this machine (a huge mesh or table, "
            "or a too large --batch-size / --num-samples)"
        )
    if isinstance(err, (pickle.UnpicklingError, EOFError, zipfile.BadZipFile)):
        return f"a file is truncated or not in the expected format ({type(err).__name__}: {err})"
    if any(cls.__name__ in _FORMAT_ERRORS for cls in type(err).__mro__):
        return f"a file is corrupt or not in the expected format ({type(err).__name__}: {err})"
    return None


def _os_message(err: OSError) -> str:
    where = " -> ".join(str(f) for f in (err.filename, err.filename2) if f is not None)
    what = err.strerror or str(err)
    hint = _OS_HINTS.get(err.errno or -1)
    text = f"{where}: {what}" if where else what
    return f"{text} ({hint})" if hint else text
