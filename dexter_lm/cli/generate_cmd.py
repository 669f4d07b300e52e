"""``dexter generate``: sample grasps for one object and instruction into a grasp table."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from dexter_lm.cli import checks
from dexter_lm.cli.sampling_args import add_temperature_arguments, temperature_options

DESCRIPTION = """Generate grasps with a trained DextER model.

  dexter generate --model RUN_OR_MODEL_DIR --object mug.obj --instruction "hold the mug by its
      handle" --num-samples 16 --out grasps.parquet
  ... --contact rh_thdistal@0.01,0.0,0.05 --contact rh_ffdistal      # steering (Steer-k)
  ... --grasp-type Tripod                                   # a Feix grasp type by name
  ... --grasp-type Tripod --gripper 0,0,0.05,1,0,0,0,0.04   # where a parallel gripper holds it
  ... --gripper-table grippers.parquet --gripper-row g000012    # a `dexter convert` row

--object: a mesh (obj/stl/ply/glb/off; surface-sampled with --cloud-points points) or a point
cloud .npy (P, 3) / .npz with a `points` array, in metres in the object frame (times --scale).
--model: a folder with the model and processor (pretrained_model/), a checkpoint folder or a
run folder (its last checkpoint). Contacts are link[@x,y,z] in the object frame (metres); a
position outside the model's contact range is an error. The output is a grasp table (parquet)
that `dexter eval` reads.

Refinement (on by default; --no-refine keeps the model's own grasps): each sampled grasp is
fitted to the contacts it wrote (and the steering contacts) on the object cloud and, for a
mesh, settled on its exact geometry and, unsteered, polished. A point-cloud --object gets the
cloud fit only. --candidates C samples C refined grasps for each one written and keeps the best
by the force closure (Q1) of its settled contacts (no simulation; a mesh and refinement
needed), for C times the sampling and refinement time. What each step does and why:
docs/refinement.md.

Grasp types and gripper poses (docs/taxonomy.md): --grasp-type NAME appends the fixed sentence
" Use a NAME grasp." to the instruction (a model trained with data.grasp_type_prompt > 0 reads
it) and records NAME as each grasp's grasp_type, which `dexter eval`'s type fidelity checks;
an unknown name is an error listing the 19 known ones. --gripper x,y,z,qw,qx,qy,qz,width is a
parallel-gripper grasp in the object frame (closing axis = the rotation's x, from the thumb's
or palm's jaw to the other): the type's reference link (the thumb tip, or the palm for a palm
type) is steered to where the first jaw meets the object, and the type's opposing fingertips
side by side around where the second does (thumb and index without --grasp-type). Refinement
keeps steered links on their points.

Collision geometry: MuJoCo collides every mesh as its convex hull, so a plain mesh (no convex
pieces in it) is first split into convex pieces (its convex parts as their hulls, the rest by
CoACD, cached per machine; seconds to a minute the first time). The pieces are written next to
--out as OUT_STEM.convex.obj and the table points there, so `dexter eval` collides the same
geometry. An OBJ of `o`/`g` groups is taken as convex pieces already (DexGraspNet's
decomposed.obj, `dexter prep objects`' convex.obj). --no-decompose collides the mesh as one hull.
"""

MESH_SUFFIXES = (".obj", ".stl", ".ply", ".glb", ".gltf", ".off")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--model", type=checks.model_option, default=None,
        help="model, checkpoint or run dir (default, or 'default': the shipped model)",
    )  # fmt: skip
    parser.add_argument("--object", type=Path, required=True, help="mesh or point cloud file")
    parser.add_argument("--instruction", required=True, help="what the grasp is for")
    parser.add_argument(
        "--contact", action="append", default=[], help="steering contact link[@x,y,z]"
    )
    parser.add_argument(
        "--grasp-type",
        default=None,
        help='a Feix grasp type to ask for ("Tripod"; see docs/taxonomy.md): appends " Use a '
        'Tripod grasp." to the instruction and records the type in the table',
    )
    parser.add_argument(
        "--gripper",
        default=None,
        metavar="X,Y,Z,QW,QX,QY,QZ,WIDTH",
        help="a parallel-gripper pose (object frame, metres): the grasp's opposing links are "
        "steered to where its jaws meet the object",
    )
    parser.add_argument(
        "--gripper-table",
        type=Path,
        default=None,
        help="take the gripper pose from this `dexter convert` table (.parquet / .json); its "
        "row's grasp type is used unless --grasp-type is given",
    )
    parser.add_argument(
        "--gripper-row", default="0", help="grasp_id or index of the --gripper-table row (0)"
    )
    parser.add_argument("--num-samples", type=int, default=8)
    parser.add_argument("--out", type=Path, required=True, help="output grasp table (.parquet)")
    add_temperature_arguments(parser)
    parser.add_argument("--top-p", type=float, default=1.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--scale", type=float, default=1.0, help="object scale (mesh × scale)")
    parser.add_argument("--cloud-points", type=int, default=10000, help="points sampled on a mesh")
    parser.add_argument(
        "--threads",
        type=int,
        default=0,
        help="torch threads for sampling (0: automatic, one thread for a small model on CPU, "
        "where more only spin-wait; refinement's fit runs on one, see --refine-workers)",
    )
    parser.add_argument(
        "--unconstrained", action="store_true", help="sample without the grammar (ablation)"
    )
    parser.add_argument(
        "--refine",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="fit each grasp to its contacts and settle it on the mesh (default: on)",
    )
    parser.add_argument(
        "--refine-workers",
        type=int,
        default=None,
        help="processes refinement shares the grasps out over (default: up to 2, the cores "
        "there are; the grasps are the same with any number, only the time changes)",
    )
    parser.add_argument(
        "--candidates",
        type=int,
        default=1,
        help="refined samples per output grasp, the best kept by Q1 (needs a mesh; default: 1)",
    )
    parser.add_argument(
        "--decompose",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="split a plain mesh into convex pieces for the simulator (default: on)",
    )


def load_object_points(path: Path, scale: float, n: int, seed: int) -> np.ndarray:
    if not path.is_file():
        raise FileNotFoundError(f"--object: {str(path)!r} not found")
    if not scale > 0:
        raise ValueError(f"--scale: must be > 0, got {scale}")
    suffix = path.suffix.lower()
    if suffix == ".npy":
        try:
            pts = np.load(path, allow_pickle=False)
        except ValueError as exc:
            raise ValueError(f"--object: {str(path)!r} is not a plain .npy array ({exc})") from None
    elif suffix == ".npz":
        with np.load(path, allow_pickle=False) as z:
            if "points" not in z:
                raise ValueError(f"--object: {str(path)!r} has no 'points' array ({list(z)})")
            pts = z["points"]
    elif suffix in MESH_SUFFIXES:
        import trimesh

        mesh = trimesh.load(path, force="mesh")
        if mesh.is_empty or len(mesh.faces) == 0:
            raise ValueError(f"--object: {str(path)!r} has no faces")
        pts, _ = trimesh.sample.sample_surface(mesh, n, seed=seed)
    else:
        raise ValueError(f"--object: unsupported file type {suffix!r} (mesh, .npy or .npz)")
    pts = np.asarray(pts, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"--object: expected points of shape (P, 3), got {pts.shape}")
    return pts * scale


def collision_mesh(path: Path, out: Path, decompose: bool) -> Path:
    """The OBJ the simulator collides for mesh ``path``: the file itself when it holds convex
    pieces (or ``decompose`` is off), else its convex pieces written to ``OUT_STEM.convex.obj``."""
    # the mesh libraries (scipy, trimesh, CoACD) only for a mesh --object, never for --help
    from data_prep.objects.convex import faces_on_hull
    from dexter_lm.geometry.convex_obj import load_convex_pieces

    is_obj = path.suffix.lower() == ".obj"
    # a part-labelled OBJ (a mug's `o body`, `o handle`) has groups too: only groups that are
    # each convex are taken as the simulator's pieces
    if is_obj and (not decompose or all(faces_on_hull(v, f) for v, f in load_convex_pieces(path))):
        return path
    import trimesh

    from data_prep.objects.convex import convex_pieces, default_cache_dir, write_convex_obj

    mesh = trimesh.load(path, force="mesh")
    if decompose:
        print(f"decomposing {path.name} into convex pieces (cached in {default_cache_dir()})",
              file=sys.stderr)  # fmt: skip
    try:
        # without decompose a non-OBJ mesh still becomes an OBJ (its hull) the evaluator reads
        pieces = convex_pieces(mesh, convex=None if decompose else True)
    except ValueError as err:
        raise ValueError(f"--object: {err}") from None
    target = out.with_name(out.stem + ".convex.obj")
    target.parent.mkdir(parents=True, exist_ok=True)
    write_convex_obj(target, pieces)
    return target


def check_arguments(args: argparse.Namespace) -> bool:
    """Every check that needs no model or mesh, before the heavy imports: a user learns of a
    typo in seconds. Returns whether --object is a mesh."""
    if not args.object.is_file():
        raise FileNotFoundError(f"--object: {str(args.object)!r} not found")
    suffix = args.object.suffix.lower()
    if suffix not in MESH_SUFFIXES + (".npy", ".npz"):
        raise ValueError(f"--object: unsupported file type {suffix!r} (mesh, .npy or .npz)")
    if not args.scale > 0:
        raise ValueError(f"--scale: must be > 0, got {args.scale}")
    if args.refine_workers is not None and args.refine_workers < 1:
        raise ValueError(f"--refine-workers: must be >= 1, got {args.refine_workers}")
    for name in ("num_samples", "candidates", "batch_size", "cloud_points"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')}: must be >= 1, got {getattr(args, name)}")
    if args.threads < 0:
        raise ValueError(f"--threads: must be >= 0, got {args.threads}")
    temperature_options(args, constrained=not args.unconstrained)
    if not 0 < args.top_p <= 1:
        raise ValueError(f"--top-p: must be in (0, 1], got {args.top_p}")
    is_mesh = suffix in MESH_SUFFIXES
    if args.candidates > 1 and not (args.refine and is_mesh):
        raise ValueError("--candidates: ranking needs refinement and a mesh --object (it scores "
                         "the settled contacts on the mesh)")  # fmt: skip
    if args.model is not None and not args.model.exists():
        raise ValueError(f"--model: {str(args.model)!r} does not exist")
    if args.grasp_type is not None:
        from dexter_lm.hand.templates import get_template

        try:
            get_template(args.grasp_type)
        except ValueError as err:
            raise ValueError(f"--grasp-type: {err}") from None
    if args.gripper is not None and args.gripper_table is not None:
        raise ValueError("--gripper: give either --gripper or --gripper-table, not both")
    if args.gripper is not None:
        parse_gripper(args.gripper)
    if args.gripper_table is not None and not args.gripper_table.is_file():
        raise FileNotFoundError(f"--gripper-table: {str(args.gripper_table)!r} not found")
    return is_mesh


def parse_gripper(text: str) -> np.ndarray:
    """``x,y,z,qw,qx,qy,qz,width`` → 8 floats (ValueError naming --gripper)."""
    try:
        values = np.array([float(v) for v in text.split(",")])
    except ValueError:
        raise ValueError(f"--gripper: {text!r} is not 8 comma-separated numbers") from None
    if values.shape != (8,) or not np.isfinite(values).all():
        raise ValueError(f"--gripper: expected x,y,z,qw,qx,qy,qz,width (8 finite numbers), got "
                         f"{text!r}")  # fmt: skip
    if np.linalg.norm(values[3:7]) < 1e-6 or values[7] < 0:
        raise ValueError(f"--gripper: the quaternion must be non-zero and the width >= 0 in "
                         f"{text!r}")  # fmt: skip
    return values


def gripper_arguments(args: argparse.Namespace):
    """(GripperPose or None, grasp type or None) from --gripper / --gripper-table and
    --grasp-type (a table row's type stands in when --grasp-type is not given)."""
    from dexter_lm.grasp.gripper_table import gripper_from_row, pick_row, read_gripper_table
    from dexter_lm.grasp.opposition import GripperPose
    from dexter_lm.grasp.taxonomy import known_grasp_type

    if args.gripper is not None:
        return GripperPose.from_vector(parse_gripper(args.gripper)), args.grasp_type
    if args.gripper_table is None:
        return None, args.grasp_type
    try:
        row = pick_row(read_gripper_table(args.gripper_table), args.gripper_row,
                       args.gripper_table)  # fmt: skip
    except ValueError as err:
        raise ValueError(f"--gripper-table: {err}") from None
    row_type = row.get("grasp_type")
    return gripper_from_row(row), args.grasp_type or (
        row_type if known_grasp_type(row_type) else None
    )


def run(args: argparse.Namespace) -> int:
    is_mesh = check_arguments(args)
    checks.check_generate_files(args, MESH_SUFFIXES)  # outputs spare inputs; files readable
    # torch, transformers and the model only once the arguments and files are checked
    from dexter_lm.generation import GenerationOptions, GraspObject, generate_grasps, load_model
    from dexter_lm.generation.loading import trained_with_grasp_types
    from dexter_lm.geometry.convex_obj import load_convex_pieces
    from dexter_lm.grasp.table import GraspTable, write_grasp_table

    model, processor, model_dir = load_model(args.model)
    points = load_object_points(args.object, args.scale, args.cloud_points, args.seed)
    checks.check_generate_object(args, points, processor, model)  # units, placement, prompt
    gripper, grasp_type = gripper_arguments(args)
    if grasp_type is not None and not trained_with_grasp_types(model_dir):
        print(f"note: {model_dir} was trained without grasp types in its prompts "
              "(data.grasp_type_prompt 0), so it reads the type's sentence as unseen text; "
              "the type is still recorded, and --gripper steering still applies",
              file=sys.stderr)  # fmt: skip
    collide = collision_mesh(args.object, args.out, args.decompose) if is_mesh else None
    pieces = load_convex_pieces(collide, args.scale) if collide and args.refine else None
    options = GenerationOptions(
        num_samples=args.num_samples,
        candidates=args.candidates,
        refine=args.refine,
        **temperature_options(args, constrained=not args.unconstrained),
        top_p=args.top_p,
        seed=args.seed,
        batch_size=args.batch_size,
        constrained=not args.unconstrained,
        num_threads=args.threads or None,
    )
    refiner = None
    if args.refine:
        from dexter_lm.refinement import GraspRefiner, default_workers

        refiner = GraspRefiner(workers=args.refine_workers or default_workers())
    result = generate_grasps(
        model, processor, GraspObject(points, pieces=pieces), args.instruction, args.contact,
        options, refiner, grasp_type=grasp_type, gripper=gripper,
    )  # fmt: skip
    pred = result.grasps
    n = len(pred.grasps)
    if n == 0:
        raise ValueError("no sampled sequence parsed into a grasp (try without --unconstrained)")
    table = GraspTable(
        grasps=pred.grasps,
        object_id=[args.object.stem] * n,
        object_path=[str(collide.resolve()) if collide else ""] * n,
        object_scale=np.full(n, args.scale),
        contacts=[[(l, p) for l, p in cs if p is not None] for cs in pred.contacts],
        instruction=[args.instruction] * n,
        grasp_type=[grasp_type] * n,
        source="dexter-lm",
        extra={
            "model": str(model_dir),
            "steering": list(args.contact),
            "refined": pred.stats.get("refine"),
            "candidates": args.candidates,
            "grasp_type": grasp_type,
            "gripper": None if gripper is None else gripper.to_vector().tolist(),
        },
    )
    write_grasp_table(args.out, table)
    if not is_mesh:
        note = "a point-cloud --object has no mesh, so `dexter eval` cannot simulate these grasps"
        print(
            f"note: {note}; pass the object's convex-pieces OBJ to simulate them", file=sys.stderr
        )
    elif not args.decompose:
        print("note: `dexter eval` collides this mesh as one convex hull (--no-decompose)",
              file=sys.stderr)  # fmt: skip
    seconds = result.seconds["sample"]
    refine_seconds = result.seconds.get("refine")
    # "seconds" and "grasps_per_s" are the sampling's; the totals add refinement
    total = seconds + (refine_seconds or 0.0)
    print(
        json.dumps(
            {
                "out": str(args.out),
                "grasps": n,
                "sampled": pred.stats["sampled"],
                "parsed": pred.stats["parsed"],
                "seconds": round(seconds, 3),
                "grasps_per_s": round(n / seconds, 2) if seconds > 0 else None,
                "refine": pred.stats.get("refine"),
                "refine_seconds": None if refine_seconds is None else round(refine_seconds, 3),
                "total_seconds": round(total, 3),
                "total_grasps_per_s": round(n / total, 2) if total > 0 else None,
            }
        )
    )
    return 0
