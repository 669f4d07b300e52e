"""Output paths that never destroy an input: the checks every command with an output runs.

A command refuses, before any work, an output that is one of its inputs (``--object x.obj --out
x.obj``), a report file that would land on an input, a folder where a file is written or a
file where a folder is, and an output folder nested in an input folder (or holding it) where
that would mix or delete files. Each refusal is a ``ValueError`` naming the option and the
path, which the CLI prints as one line with exit code 2.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

SHIPPED_MODEL = "default"  # the name --model, train.init_from and prep self take for it


def model_path(value: str | Path | None) -> Path | None:
    """A model argument as a path, or None (the shipped model) for ``default`` or nothing."""
    return None if value is None or str(value) == SHIPPED_MODEL else Path(value)


def same_path(a: Path, b: Path) -> bool:
    """Whether ``a`` and ``b`` are the same file or folder (links and ``..`` resolved)."""
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
    except OSError:
        pass
    return a.resolve() == b.resolve()


def _inside(child: Path, parent: Path) -> bool:
    child, parent = child.resolve(), parent.resolve()
    return child == parent or parent in child.parents


def check_output_file(
    path: Path, option: str, inputs: Mapping[str, Path | Sequence[Path] | None]
) -> None:
    """``path`` may be written as a file: it is no folder and none of ``inputs``."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{option}: {str(path)!r} is a folder; give a file name inside it")
    if path.parent.exists() and not path.parent.is_dir():
        raise ValueError(f"{option}: {str(path.parent)!r} is a file, not a folder")
    for name, value in inputs.items():
        for inp in _paths(value):
            if same_path(path, inp):
                raise ValueError(
                    f"{option}: {str(path)!r} is the {name} input ({str(inp)!r}); writing it "
                    "would destroy the input. Choose another output file"
                )


def check_output_dir(
    path: Path,
    option: str,
    inputs: Mapping[str, Path | Sequence[Path] | None],
    writes: Iterable[str] = (),
) -> None:
    """``path`` may be used as an output folder: it is no file, none of the folder ``inputs``
    is it, and none of the files it ``writes`` (names relative to it) is an input."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"{option}: {str(path)!r} is a file; the output is a folder")
    for name, value in inputs.items():
        for inp in _paths(value):
            if same_path(path, inp):
                raise ValueError(
                    f"{option}: {str(path)!r} is the {name} input; writing into it would mix "
                    "outputs with the input. Choose another output folder"
                )
            for rel in writes:
                if same_path(path / rel, inp):
                    raise ValueError(
                        f"{option}: {str(path / rel)!r} would be written over the {name} "
                        f"input ({str(inp)!r}). Choose another output folder"
                    )


def check_not_nested(path: Path, option: str, other: Path, other_option: str) -> None:
    """Refuse an output folder inside an input folder or holding it (a rerun would read its
    own outputs as inputs, or write over them)."""
    if _inside(Path(path), Path(other)) or _inside(Path(other), Path(path)):
        raise ValueError(
            f"{option}: {str(path)!r} and {other_option} {str(other)!r} overlap (one holds "
            "the other); choose an output folder outside the input"
        )


def _paths(value: Path | Sequence[Path] | None) -> list[Path]:
    if value is None:
        return []
    if isinstance(value, (str, os.PathLike)):
        return [Path(value)]
    return [Path(v) for v in value if v is not None]
