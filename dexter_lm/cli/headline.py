"""The README's headline block: the two marker comments ``dexter results --readme`` writes
between. Kept apart from the results driver so that ``dexter results`` checks a README before
it imports the driver's heavy dependencies."""

from __future__ import annotations

from pathlib import Path

from dexter_lm.io.marked_block import check_markers

HEADLINE_BEGIN = "<!-- dexter results: headline (written by `dexter results --readme`) -->"
HEADLINE_END = "<!-- end of headline -->"


def check_headline_markers(path: Path) -> str:
    """The text of ``path``; a ``ValueError`` naming it when it lacks the two markers."""
    return check_markers(path, HEADLINE_BEGIN, HEADLINE_END, "--readme", "headline")
