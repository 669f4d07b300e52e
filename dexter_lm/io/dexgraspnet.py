"""Import a DexGraspNet release (``dataset/<object>.npy`` + ``meshdata/<object>/coacd/``).

Each ``dataset/<object>.npy`` is an object array of dicts (``scale``, ``qpos``, …): a pickle.
It is read with :func:`dexter_lm.io.safe_pickle.load_npy`, which rebuilds plain data only and
refuses a file that names any other code. The meshes are ``coacd/decomposed.obj`` (CoACD
pieces as ``o`` groups), the pieces DexGraspNet's own validation collides.
"""

from __future__ import annotations

import os
import re
import warnings
from pathlib import Path

import numpy as np

from dexter_lm.grasp.grasp import Grasp, check_joint_limits
from dexter_lm.grasp.layouts import from_dexgraspnet
from dexter_lm.grasp.table import GraspTable
from dexter_lm.hand.model import ShadowHand
from dexter_lm.io.safe_pickle import UnsafePickleError, load_npy


def category_from_object_id(object_id: str) -> str:
    """``core-mug-8570…`` → ``mug``; ``sem-Bottle-4376…`` → ``bottle``; ``ddg-gd_banana_…``
    → ``banana`` (DexGraspNet's ids carry their source dataset, then the category)."""
    parts = object_id.split("-")
    if len(parts) >= 2:
        name = parts[1]
        match = re.match(r"(?:gd_|kit_|ycb_)?([A-Za-z]+)", name)
        if match:
            return match.group(1).lower()
    return object_id.lower()


def _mesh_path(src: Path, object_id: str) -> Path:
    for candidate in (
        src / "meshdata" / object_id / "coacd" / "decomposed.obj",
        src / "meshdata" / object_id / "coacd" / "coacd.obj",
    ):
        if candidate.is_file():
            return candidate
    raise FileNotFoundError(
        f"no mesh for object {object_id!r}: expected "
        f"{src}/meshdata/{object_id}/coacd/decomposed.obj"
    )


def import_dexgraspnet(
    src: str | Path, out_dir: str | Path | None = None, objects: list[str] | None = None
) -> GraspTable:
    """Read every ``dataset/*.npy`` under ``src`` into one grasp table.

    Joint values outside the hand's limits (DexGraspNet's optimiser allows a little slack) are
    kept as given, with one warning per file naming the first offender. ``object_path`` is
    stored relative to ``out_dir`` when given (a table and its meshes move together), else
    absolute.
    """
    src = Path(src)
    files = sorted((src / "dataset").glob("*.npy"))
    if not files:
        raise FileNotFoundError(f"no DexGraspNet grasp files in {src / 'dataset'} (*.npy)")
    if objects:
        wanted = set(objects)
        files = [f for f in files if f.stem in wanted]
        if not files:
            raise ValueError(f"none of the objects {sorted(wanted)} found in {src / 'dataset'}")
    hand = ShadowHand()
    grasps, ids, paths, scales, cats = [], [], [], [], []
    for f in files:
        try:
            records = load_npy(f)  # the release's own format: a pickle, read as data only
        except UnsafePickleError:
            raise
        except ValueError as err:
            raise ValueError(f"not a readable DexGraspNet .npy file: {err}") from err
        if records.dtype != object or records.ndim != 1:
            raise ValueError(
                f"{f}: not a DexGraspNet grasp file: expected a 1-D object array of dicts, "
                f"got {records.dtype} {records.shape}"
            )
        if len(records) == 0:
            warnings.warn(f"{f}: no grasps, skipped", stacklevel=2)
            continue
        try:
            g, s = from_dexgraspnet(list(records))
        except ValueError as err:
            raise ValueError(f"{f}: {err}") from err
        qpos = g.qpos.copy()
        qpos[:, 7:] = check_joint_limits(
            qpos[:, 7:],
            hand.joint_lower,
            hand.joint_upper,
            field_name=f"{f.name} joints",
            mode="warn",
        )
        grasps.append(Grasp(qpos))
        mesh = _mesh_path(src, f.stem)
        if out_dir is not None:
            try:
                mesh_ref = os.path.relpath(mesh.resolve(), Path(out_dir).resolve())
            except ValueError:
                mesh_ref = str(mesh.resolve())
        else:
            mesh_ref = str(mesh.resolve())
        n = len(g)
        ids += [f.stem] * n
        paths += [mesh_ref] * n
        scales.append(s)
        cats += [category_from_object_id(f.stem)] * n
    if not grasps:
        raise ValueError(f"{src}: no grasps found")
    all_grasps = Grasp.concatenate(grasps)
    return GraspTable(
        grasps=all_grasps,
        object_id=ids,
        object_path=paths,
        object_scale=np.concatenate(scales),
        grasp_id=[f"{oid}/{i:05d}" for i, oid in enumerate(ids)],
        category=cats,
        source="dexgraspnet",
    )
