"""Deterministic splits in DextER's Dexonomy structure.

Objects are held out by their **source object** (all scales of a DexGraspNet object go to the
same side), grasp types by name:

| split | object | grasp type |
|---|---|---|
| ``train`` / ``seen_val`` | seen | seen |
| ``unseen_obj`` | held out | seen |
| ``unseen_grasp`` | seen | held out |
| ``unseen_both`` | held out | held out |
| ``unseen_family`` | of a held-out family | any |

``seen_val`` is a seeded random ``val_fraction`` of the seen/seen rows. A grasp without a type
counts as a seen type. Everything depends only on the inputs and ``seed``, not on row order
within an object.

``unseen_family`` holds whole object families out (every object of the family, every grasp
type): the test of shapes the model never saw the like of, beside ``unseen_obj``'s new objects
of known families. A family is the object id without its number (``mug-00003`` → ``mug``, as
:func:`family_of` reads the procedural ids). Its rows leave the other five splits; without
held-out families those five are exactly what they were.
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence

import numpy as np

from data_prep.objects.procedural import family_of
from dexter_lm.dataset.schema import SPLITS  # noqa: F401  (the split names, and their order)


def held_out_objects(object_ids: Sequence[str], fraction: float, seed: int) -> set[str]:
    """A seeded ``fraction`` of the distinct objects (at least one when fraction > 0 and there
    are two or more objects, never all of them)."""
    if not 0 <= fraction < 1:
        raise ValueError(f"unseen_objects: a fraction in [0, 1), got {fraction}")
    ids = sorted(set(object_ids))
    if fraction == 0 or len(ids) < 2:
        return set()
    k = min(len(ids) - 1, max(1, int(round(fraction * len(ids)))))
    order = np.random.default_rng([seed, 7]).permutation(len(ids))
    return {ids[i] for i in order[:k]}


def _require_known(arg: str, wanted: Sequence[str], have: set[str], kind: str) -> None:
    unknown = [w for w in wanted if w not in have]
    if unknown:
        shown = ", ".join(sorted(have)[:20]) + (", …" if len(have) > 20 else "")
        raise ValueError(
            f"{arg}: {unknown[0]!r} is not {kind} of these grasps "
            f"(have {len(have)}: {shown or 'none'})"
        )


def _row_unit(key: str, seed: int) -> float:
    """A uniform number in [0, 1) fixed by the row's key and the seed (order-independent)."""
    return np.random.default_rng([seed, 11, zlib.crc32(key.encode())]).random()


def assign_splits(
    object_ids: Sequence[str],
    grasp_types: Sequence[str | None],
    row_keys: Sequence[str],
    unseen_objects: float = 0.15,
    unseen_grasp_types: Sequence[str] = (),
    val_fraction: float = 0.05,
    seed: int = 0,
    held_out: Sequence[str] = (),
    held_out_families: Sequence[str] = (),
) -> tuple[list[str], set[str]]:
    """Split name per row, and the held-out objects. ``row_keys`` are unique row ids.

    ``held_out`` names the source objects to hold out and then replaces the seeded
    ``unseen_objects`` fraction: a dataset grown with new objects keeps its test rows.
    ``held_out_families`` sends every row of those families to ``unseen_family``; the seeded
    fraction of held-out objects is then drawn from the other families' objects."""
    if not 0 <= val_fraction < 1:
        raise ValueError(f"val_fraction: a fraction in [0, 1), got {val_fraction}")
    if not (len(object_ids) == len(grasp_types) == len(row_keys)):
        raise ValueError("object_ids, grasp_types and row_keys: must have the same length")
    types = {str(t) for t in grasp_types if t is not None}
    _require_known("unseen_grasp_types", unseen_grasp_types, types, "a grasp type")
    held_types = set(unseen_grasp_types)
    held_fams = set(held_out_families)
    if held_fams:
        _require_known(
            "held_out_families", sorted(held_fams), {family_of(o) for o in object_ids}, "a family"
        )
    # the objects outside the held-out families: the pool of unseen_obj and of training
    pool = [o for o in object_ids if family_of(o) not in held_fams]
    if held_fams and not pool:
        raise ValueError("held_out_families: names every family; nothing would be left to train on")
    if held_out:
        present = set(pool)
        in_family = [o for o in held_out if o not in present and o in set(object_ids)]
        if in_family:
            raise ValueError(
                f"held_out: {in_family[0]!r} belongs to a held-out family (held_out_families); "
                "its rows are in unseen_family already"
            )
        _require_known("held_out", held_out, present, "an object")
        held_objs = set(held_out)
        if held_objs == present:
            raise ValueError("held_out: names every object; nothing would be left to train on")
    else:
        held_objs = held_out_objects(pool, unseen_objects, seed)
    out = []
    for oid, gt, key in zip(object_ids, grasp_types, row_keys):
        new_obj, new_type = oid in held_objs, gt in held_types
        if held_fams and family_of(oid) in held_fams:
            out.append("unseen_family")
        elif new_obj and new_type:
            out.append("unseen_both")
        elif new_obj:
            out.append("unseen_obj")
        elif new_type:
            out.append("unseen_grasp")
        else:
            out.append("seen_val" if _row_unit(key, seed) < val_fraction else "train")
    return out, held_objs
