"""``dexter export``: a grasp table → another tool's layout (DexGraspBench)."""

from __future__ import annotations

import argparse
from pathlib import Path

from data_prep.importers.dexonomy import export_dexonomy
from dexter_lm.grasp.table import read_grasp_table
from eval.derive import DeriveRule

DESCRIPTION = """Write a grasp table in another tool's layout, so that tool can judge the grasps.

Formats:
  dexonomy | dexgraspbench  (one format, two names)
               DexGraspBench's layout (also read by `dexter import --format dexonomy`):
               OUT/graspdata/<object>/scaleXXX_pose000/<i>.npy, one grasp per file
               (obj_path, obj_scale, obj_pose, pregrasp/grasp/squeeze_qpos in the world, the
               hand root and Menagerie joints of DexGraspBench's Shadow Hand), and
               OUT/objects/<object>/ object folders (urdf/meshes/convex_piece_*.obj,
               mesh/coacd.obj, mesh/simplified.obj, info/simplified.json, urdf/coacd.xml)

Grasps without pregrasp/squeeze get them from `dexter eval`'s derive rule, so DexGraspBench
replays the stages our force protocol would. Objects imported from DexGraspBench folders point
back to those folders (--copy-objects writes new ones). OUT gets the whole export or nothing.

To judge with DexGraspBench, export into its output folder (exp_name "dexter", hand shadow):
  dexter export --format dexonomy grasps.parquet --out DexGraspBench/output/dexter_shadow
  cd DexGraspBench && python src/main.py task=eval exp_name=dexter hand=shadow
  python src/main.py task=stat exp_name=dexter hand=shadow
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("table", type=Path, help="grasp table (.parquet)")
    parser.add_argument(
        "--format",
        required=True,
        choices=["dexonomy", "dexgraspbench"],
        help="target layout (dexgraspbench is another name for dexonomy)",
    )
    parser.add_argument(
        "--out", required=True, type=Path, help="export folder (its graspdata/ and objects/)"
    )
    parser.add_argument(
        "--relative-to",
        type=Path,
        help="write obj_path relative to this folder (DexGraspBench's repository root, which "
        "it resolves relative paths against); default: absolute paths",
    )
    parser.add_argument(
        "--copy-objects",
        action="store_true",
        help="write every object folder, even for objects imported from DexGraspBench folders",
    )
    parser.add_argument(
        "--delta",
        type=float,
        default=0.1,
        help="squeeze step of the derive rule for grasps without stages (0.1, as dexter eval)",
    )


def run(args: argparse.Namespace) -> int:
    if args.out.resolve() == args.table.resolve() or args.out.is_file():
        raise ValueError(f"--out: {args.out} is a file; export to a folder")
    table = read_grasp_table(args.table)
    report = export_dexonomy(
        table,
        args.out,
        relative_to=args.relative_to,
        copy_objects=args.copy_objects,
        rule=DeriveRule(delta=args.delta),
    )
    print(
        f"wrote {report.grasps} grasps of {len(set(table.object_id))} objects to "
        f"{report.grasp_dir}; object folders: {report.objects_written} written to "
        f"{report.object_dir}, {report.objects_reused} reused"
    )
    if report.stages_derived:
        print(f"pregrasp/squeeze derived for {report.stages_derived} grasps (dexter eval's rule)")
    return 0
