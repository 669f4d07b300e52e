"""Blocks of a text file (README, docs) that a command writes between two marker comments, so
that a figure in the docs is the one the command printed, never typed in by hand."""

from __future__ import annotations

from pathlib import Path

from dexter_lm.io.atomic import atomic_write_text


def check_markers(path: Path, begin: str, end: str, option: str, what: str) -> str:
    """The text of ``path``; a ``ValueError`` naming ``option`` and the file when it is missing
    or lacks the ``begin`` marker followed by the ``end`` one (``what`` names the block)."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{option}: {str(path)!r} not found")
    text = path.read_text(encoding="utf-8")
    if begin not in text or end not in text.split(begin, 1)[1]:
        raise ValueError(f"{option}: {str(path)!r} has no {what} markers ({begin!r} … {end!r})")
    return text


def replace_marked_block(path: Path, begin: str, end: str, block: str) -> None:
    """Write ``block`` between the ``begin`` and ``end`` markers of ``path`` (kept), atomically;
    the caller has checked that both markers are there."""
    path = Path(path)
    head, rest = path.read_text(encoding="utf-8").split(begin, 1)
    _, tail = rest.split(end, 1)
    atomic_write_text(path, f"{head}{begin}\n{block}{end}{tail}")
