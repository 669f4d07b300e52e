"""``dexter import``: public grasp datasets → a grasp table (parquet)."""

from __future__ import annotations

import argparse
from pathlib import Path

from dexter_lm.grasp.table import write_grasp_table
from dexter_lm.io.dexgraspnet import import_dexgraspnet

DESCRIPTION = """Import a public grasp dataset, in the files it is published as, into a
dexter-lm grasp table (parquet, object frame). Object meshes are referenced relative to the
table, or written beside it when the dataset's meshes must be merged or decomposed first.

Formats:
  dexgraspnet  a DexGraspNet release folder: dataset/<object>.npy + meshdata/<object>/coacd/
               decomposed.obj (the pieces DexGraspNet collides)
  dexonomy | dexgraspbench  (one format, two names)
               DexGraspBench / Dexonomy / BODex grasps in DexGraspBench's layout: a file, a
               folder, or an experiment folder (its graspdata/ is read), each .npy a dict with
               obj_path (an object folder), obj_scale, obj_pose and pregrasp/grasp/
               squeeze_qpos. The object's collision pieces are its urdf/meshes/convex_piece_
               *.obj, as DexGraspBench's simulator uses; relative obj_path values are tried
               against --mesh-root and every folder above each file
  dexgys       DexGYS (Grasp as You Say) train/test_with_guide_v2.1.json; --meshes names
               OakInk's shape folder (metaV2/ + OakInkObjectsV2/<name>/align_ds/, the meshes
               DexGYS's evaluator uses) or the folder above it

Grasp files of DexGraspNet and Dexonomy are pickles: they are read as data only (dicts,
lists, numbers, strings, numpy arrays); a file naming any other code is refused.

Examples:
  dexter import --format dexgraspnet --src ../shared/data/dexgraspnet --out dgn.parquet
  dexter import --format dexonomy --src DexGraspBench/output/example_shadow --out dgb.parquet
  dexter import --format dexgys --src data/dexgys --meshes data/oakink --out gys/dexgys.parquet
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--format",
        required=True,
        choices=["dexgraspnet", "dexgys", "dexonomy", "dexgraspbench"],
        help="source format (dexgraspbench is another name for dexonomy)",
    )
    parser.add_argument("--src", required=True, type=Path, help="dataset folder or file")
    parser.add_argument(
        "--meshes", type=Path, help="dexgys: OakInk's shape folder (or the folder above it)"
    )
    parser.add_argument(
        "--mesh-root",
        type=Path,
        help="dexonomy: the folder relative obj_path values start from (DexGraspBench's "
        "repository root); by default every folder above each grasp file is tried",
    )
    parser.add_argument(
        "--grasp-type", help="dexonomy: grasp type of files that carry no grasp_type key"
    )
    parser.add_argument("--out", required=True, type=Path, help="grasp table to write (.parquet)")
    parser.add_argument("--objects", nargs="*", help="dexgraspnet: only these object ids")


def run(args: argparse.Namespace) -> int:
    # data_prep is imported here, not at the top: each format pays only for its own importer
    if args.format == "dexgraspnet":
        table = import_dexgraspnet(args.src, out_dir=args.out.parent, objects=args.objects)
    elif args.format == "dexgys":
        from data_prep.importers.dexgys import import_dexgys

        if args.meshes is None:
            raise ValueError("--meshes: the dexgys format needs OakInk's shape folder")
        table = import_dexgys(args.src, args.meshes, out_dir=args.out.parent)
    else:
        from data_prep.importers.dexonomy import import_dexonomy

        table = import_dexonomy(
            args.src, out_dir=args.out.parent, mesh_root=args.mesh_root, grasp_type=args.grasp_type
        )
    write_grasp_table(args.out, table)
    print(f"wrote {len(table)} grasps of {len(set(table.object_id))} objects to {args.out}")
    folders = {o["folder"]: o for o in table.extra.get("dexonomy_objects", {}).values()}
    if folders:
        lo, hi = (f(o["dexgraspbench_mass_kg"] for o in folders.values()) for f in (min, max))
        mass = f"{lo:.4g} kg" if f"{lo:.4g}" == f"{hi:.4g}" else f"{lo:.4g}-{hi:.4g} kg"
        print(
            f"{len(folders)} DexGraspBench object folders: collision pieces from urdf/meshes; "
            f"DexGraspBench simulates them at {mass}"
        )
    return 0
