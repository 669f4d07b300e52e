"""Finding and loading a trained model: one helper for every command and driver."""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

from transformers.utils import logging as hf_logging

from dexter_lm.modeling import DexterForGraspGeneration, DexterProcessor

MODEL_CONFIG = "config.json"


def default_model_dir() -> Path:
    """The shipped default model's folder (package data)."""
    return Path(str(files("dexter_lm").joinpath("default_model")))


def resolve_model_dir(path: str | Path | None) -> Path:
    """A run folder (its last checkpoint), a checkpoint folder or a model folder → the folder
    holding the model's ``config.json``; None → the shipped default model."""
    if path is None:
        default = default_model_dir()
        if not (default / MODEL_CONFIG).is_file():
            raise ValueError("--model: not given and no default model is installed")
        return default
    path = Path(path)
    if not path.exists():
        raise ValueError(f"--model: {str(path)!r} does not exist")
    for cand in (
        path,
        path / "pretrained_model",
        path / "checkpoints" / "last" / "pretrained_model",
    ):
        if (cand / MODEL_CONFIG).is_file():
            return cand
    raise ValueError(
        f"--model: no DextER model ({MODEL_CONFIG}) in {str(path)!r}, its pretrained_model/ "
        "or its checkpoints/last/pretrained_model/"
    )


def load_model(
    path: str | Path | None = None,
) -> tuple[DexterForGraspGeneration, DexterProcessor, Path]:
    """(model in eval mode, its processor, the folder they came from) for ``path`` as
    :func:`resolve_model_dir` reads it. transformers' info logs and progress bars are silenced:
    a user of the CLI sees only what went wrong."""
    model_dir = resolve_model_dir(path)
    hf_logging.set_verbosity_error()
    hf_logging.disable_progress_bar()
    processor = DexterProcessor.from_pretrained(model_dir)
    model = DexterForGraspGeneration.from_pretrained(model_dir).eval()
    return model, processor, model_dir


def trained_with_grasp_types(model_dir: Path) -> bool:
    """Whether the model's run config put grasp types into training prompts."""
    import yaml

    path = Path(model_dir) / "run_config.yaml"
    try:
        cfg = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    except (OSError, yaml.YAMLError):
        return False
    share = (cfg.get("data") or {}).get("grasp_type_prompt", 0.0)
    return isinstance(share, (int, float)) and share > 0
