"""The README's headline block: the two marker comments ``dexter results --readme`` writes
between. Kept apart from the results driver so that ``dexter results`` checks a README before
it imports the driver's heavy dependencies."""

from __future__ import annotations

from pathlib import Path

HEADLINE_BEGIN = "<!-- dexter results: headline (written by `dexter results --readme`) -->"
HEADLINE_END = "<!-- end of headline -->"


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


def check_headline_markers(path: Path) -> str:
    """The text of ``path``; a ``ValueError`` naming it when it lacks the two markers."""
    return check_markers(path, HEADLINE_BEGIN, HEADLINE_END, "--readme", "headline")


def replace_marked_block(path: Path, begin: str, end: str, block: str) -> None:
    """Write ``block`` between the ``begin`` and ``end`` markers of ``path`` (kept), atomically;
    the caller has checked that both markers are there."""
    from dexter_lm.io.atomic import atomic_write_text

    path = Path(path)
    head, rest = path.read_text(encoding="utf-8").split(begin, 1)
    _, tail = rest.split(end, 1)
    atomic_write_text(path, f"{head}{begin}\n{block}{end}{tail}")
