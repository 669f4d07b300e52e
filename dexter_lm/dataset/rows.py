"""Rows of a dataset split as evaluation inputs: a seeded draw of rows, and a grasp table whose
grasp i sits on row i's object.

The probe, ``dexter results``, ``dexter taxonomy`` and ``dexter prep self`` all draw their
rows here, so one seed names the same rows in each of them.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence

import numpy as np

from dexter_lm.dataset.objects import ObjectCloud
from dexter_lm.grasp.grasp import Grasp
from dexter_lm.grasp.table import GraspTable


def draw_rows(split, n: int, seed: int) -> list[dict]:
    """``n`` rows of ``split`` (a ``datasets.Dataset`` or a list of rows) drawn with ``seed``,
    in the split's order; all of them when it has fewer."""
    idx = np.random.default_rng(seed).permutation(len(split))[:n]
    return [split[int(i)] for i in sorted(idx)]


def check_row_objects(
    rows: Sequence[dict], objects: Mapping[str, ObjectCloud], where: str = ""
) -> None:
    """ValueError (prefixed with ``where``) naming the objects ``rows`` name that ``objects``
    does not hold."""
    missing = sorted({r["object_id"] for r in rows} - set(objects))
    if missing:
        raise ValueError(f"{where}rows name objects the dataset's objects/ does not hold: "
                         f"{missing[:5]}")  # fmt: skip


def rows_table(
    rows: Sequence[dict],
    qpos: np.ndarray,
    objects: Mapping[str, ObjectCloud],
    source: str,
    contacts=None,
    grasp_types: Sequence[str | None] | None = None,
    grasp_ids: Sequence[str] | None = None,
) -> GraspTable:
    """A grasp table of ``qpos``, grasp i on dataset row ``rows[i]``'s object, with that row's
    id, category, instruction and grasp type (``grasp_types`` / ``grasp_ids`` in their place
    when given: several samples of one row need ids of their own)."""
    check_row_objects(rows, objects)
    # absolute paths: a written table resolves a relative one against its own folder, while a
    # dataset built before its paths were stored absolute holds them relative to the build's
    # working folder
    paths = [os.path.abspath(objects[r["object_id"]].mesh_path) for r in rows]
    types = [r.get("grasp_type") for r in rows] if grasp_types is None else list(grasp_types)
    return GraspTable(
        grasps=Grasp(np.asarray(qpos)),
        object_id=[r["object_id"] for r in rows],
        object_path=paths,
        object_scale=np.array([objects[r["object_id"]].scale for r in rows]),
        grasp_id=[r["grasp_id"] for r in rows] if grasp_ids is None else list(grasp_ids),
        category=[r.get("category") for r in rows],
        contacts=contacts,
        instruction=[r["instruction"] for r in rows],
        grasp_type=types,
        source=source,
    )
