"""Input checks the commands share: refuse, before any work, what would fail late or silently.

- Outputs never overwrite inputs (:mod:`dexter_lm.io.paths`, which every command uses): here
  ``dexter generate``'s ``--out`` and the convex pieces it writes beside it.
- A model folder is readable before a model is built from it (:func:`check_model_files`): a
  truncated ``model.safetensors`` or a broken ``config.json`` is named.
- ``dexter generate``'s object and request make sense (:func:`check_generate_object`): a mesh
  in millimetres (the units rule of ``dexter prep objects``), a mesh absurdly far from its own
  origin, an instruction longer than the model's context, a steering point off the surface.

Every refusal is a :class:`~dexter_lm.cli.CliError` naming the option and the file, so the
command exits with code 2 and one line, not a traceback.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from dexter_lm.cli.errors import CliError
from dexter_lm.geometry.units import MM_DIAGONAL, bbox_diagonal, looks_like_millimetres
from dexter_lm.io.paths import check_output_file, model_path, same_path

# An object frame whose origin lies this far from the object is not one: positions that far
# out lose the precision contacts need in the single-precision meshes of the simulator.
FAR_FROM_ORIGIN_M = 100.0
# A steering contact is a point on the object's surface; one farther than this from every
# surface point cannot be touched by the link it names.
STEER_MAX_OFF_SURFACE_M = 0.02


# -- models -------------------------------------------------------------------------------------


def model_option(value: str) -> Path | None:
    """``--model``'s argparse type: a path, or None for ``default`` (the shipped model), the
    name ``train.init_from`` and ``dexter prep self`` take for it too."""
    return model_path(value)


def model_folder(path: Path | None) -> Path | None:
    """The folder holding the model's ``config.json`` among the places ``--model`` may point
    at (the model, its run's ``pretrained_model/`` or ``checkpoints/last/pretrained_model/``;
    None: the shipped default), or None when there is none (the loader then says so)."""
    if path is None:
        from importlib.resources import files

        cands = [Path(str(files("dexter_lm").joinpath("default_model")))]
    else:
        path = Path(path)
        cands = [path, path / "pretrained_model", path / "checkpoints/last/pretrained_model"]
    return next((c for c in cands if (c / "config.json").is_file()), None)


def check_model_files(path: Path | None, option: str = "--model") -> None:
    """The model folder's ``config.json`` parses and each weights file is complete."""
    from dexter_lm.training.checkpoint import check_weights

    folder = model_folder(path)
    if folder is None:
        return
    for name in ("config.json", "dexter_processor.json", "grasp_tokenizer.json"):
        f = folder / name
        if f.is_file():
            try:
                json.loads(f.read_text(encoding="utf-8"))
            except (UnicodeDecodeError, json.JSONDecodeError) as exc:
                raise CliError(f"{option}: {str(f)!r} is not valid JSON ({exc})") from None
    weights = sorted(folder.glob("*.safetensors"))
    if not weights:
        raise CliError(f"{option}: no model weights (*.safetensors) in {str(folder)!r}")
    for w in weights:
        try:
            check_weights(w)
        except ValueError as exc:
            raise CliError(f"{option}: {exc}") from None


# -- dexter generate ----------------------------------------------------------------------------


def check_generate_files(args: Any, mesh_suffixes: Sequence[str]) -> None:
    """Before anything is loaded: ``--out`` (and the convex pieces written beside it) is not
    the ``--object``, and the model's files are readable."""
    out = Path(args.out)
    check_output_file(out, "--out", {"--object": args.object})
    if out.suffix.lower() != ".parquet":
        raise CliError(f"--out: {str(out)!r} should be a .parquet grasp table")
    if Path(args.object).suffix.lower() in mesh_suffixes:
        check_mesh_readable(Path(args.object), "--object")
        side = out.with_name(out.stem + ".convex.obj")
        if same_path(side, Path(args.object)):
            raise CliError(
                f"--out: the convex pieces are written beside it as {str(side)!r}, which is "
                "the --object input; choose another --out name"
            )
    check_model_files(args.model)


def check_mesh_readable(path: Path, option: str) -> None:
    """The mesh file parses into triangles with finite vertices (a malformed OBJ or STL is
    named here rather than failing deep inside a mesh library)."""
    import warnings

    import trimesh

    if path.suffix.lower() == ".obj":
        from dexter_lm.geometry.convex_obj import load_convex_pieces

        try:
            load_convex_pieces(path)  # the reader the simulator's pieces go through
        except ValueError as exc:
            raise CliError(f"{option}: {exc}") from None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            mesh = trimesh.load(path, force="mesh")
    except Exception as exc:  # trimesh raises many types for unreadable files
        raise CliError(f"{option}: {str(path)!r} is not a readable mesh "
                       f"({type(exc).__name__}: {exc})") from None  # fmt: skip
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise CliError(f"{option}: {str(path)!r} has no triangles")
    if not np.isfinite(mesh.vertices).all():
        raise CliError(f"{option}: {str(path)!r} has non-finite (NaN/inf) vertex coordinates")


def check_generate_object(
    args: Any, points: np.ndarray, processor: Any = None, model: Any = None
) -> None:
    """The object cloud (after ``--scale``), the instruction and the steering contacts."""
    diag = bbox_diagonal(points)
    if looks_like_millimetres(diag):
        raise CliError(
            f"--object: {str(args.object)!r} is {diag:.3g} m across (after --scale "
            f"{args.scale:g}): no hand-held object is over {MM_DIAGONAL:g} m, so the mesh is "
            "probably in millimetres. Pass --scale 0.001 (or the factor from its unit to "
            "metres); the grasps are written in the mesh's own units"
        )
    centre = (points.min(0) + points.max(0)) / 2
    far = float(np.linalg.norm(centre))
    if far > FAR_FROM_ORIGIN_M:
        raise CliError(
            f"--object: {str(args.object)!r} lies {far:.4g} m from its own origin; the grasps "
            f"are written in the object's frame, which must be near the object (within "
            f"{FAR_FROM_ORIGIN_M:g} m). Move the mesh to its origin first (e.g. `dexter prep "
            "objects --mesh-dir`, which centres it)"
        )
    if processor is not None:
        check_instruction(args.instruction, processor, model)
    check_steering(args.contact, points, processor)


def answer_budget(processor: Any) -> int:
    """Most tokens an answer takes: the sampler's own bound (contact section with every link,
    the action bins and the closing tokens; ``dexter_lm.generation.predict``)."""
    return 3 + 4 * len(processor.spec.links) + processor.grasp_tokenizer.action_dim + 3


def check_instruction(instruction: str, processor: Any, model: Any = None) -> None:
    """The prompt and the longest answer fit the model's context (its position range)."""
    if not instruction.strip():
        raise CliError("--instruction: is empty; say what the grasp is for")
    context = _context_length(model)
    if context is None:
        return
    prompt = len(processor.prompt_ids(instruction))
    need = prompt + answer_budget(processor)
    if need > context:
        overhead = prompt - _text_tokens(processor, instruction)  # template and point tokens
        room = context - answer_budget(processor) - overhead
        raise CliError(
            f"--instruction: {len(instruction):,} characters make a prompt of {prompt:,} tokens; "
            f"with the answer ({answer_budget(processor)} tokens at most) that is {need:,}, past "
            f"the model's context of {context:,} tokens. Shorten it to about "
            f"{max(room, 0):,} tokens"
        )


def _context_length(model: Any) -> int | None:
    config = getattr(model, "config", None)
    text = getattr(config, "text_config", None)
    value = getattr(text, "max_position_embeddings", None)
    return int(value) if value else None


def _text_tokens(processor: Any, instruction: str) -> int:
    return len(processor.tokenizer.encode(instruction, add_special_tokens=False))


def check_steering(contacts: Sequence[str], points: np.ndarray, processor: Any = None) -> None:
    """Every steering contact with a position lies on (near) the object's surface cloud.

    A position outside the model's contact range is left to the sampler, which refuses it
    with that range (a distance from the surface would not say what the model can do)."""
    from scipy.spatial import cKDTree

    from dexter_lm.generation.predict import parse_contacts

    steer = [(link, xyz) for link, xyz in parse_contacts(contacts) if xyz is not None]
    if processor is not None and steer:
        stats, centre = processor.grasp_tokenizer.stats, processor.object_centre(points)
        lo, hi = stats.contact_min + centre, stats.contact_max + centre
        steer = [(k, x) for k, x in steer if np.all((x >= lo) & (x <= hi))]
    if not steer:
        return
    tree = cKDTree(np.asarray(points, dtype=np.float64))
    for link, xyz in steer:
        dist, k = tree.query(np.asarray(xyz, dtype=np.float64))
        if dist > STEER_MAX_OFF_SURFACE_M:
            near = np.round(np.asarray(points[k], dtype=np.float64), 4).tolist()
            raise CliError(
                f"--contact {link}@{','.join(f'{v:g}' for v in xyz)}: {100 * dist:.1f} cm from "
                f"the object's surface (nearest surface point {near}); a steering contact is a "
                f"point on the surface (within {100 * STEER_MAX_OFF_SURFACE_M:g} cm), in the "
                "object frame, in metres"
            )


def warn(message: str) -> None:
    print(f"warning: {message}", file=sys.stderr)
