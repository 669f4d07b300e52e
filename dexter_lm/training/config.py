"""Typed run configuration: dataclasses validated in ``__post_init__``, loaded from YAML and
overridden from the command line with ``section.key=value``.

A run config has four sections (``model``, ``data``, ``optim``, ``train``); a YAML file may give
any subset of keys; an unknown key is an error that names it.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from dexter_lm.io.atomic import atomic_write_text

ATTN_IMPLEMENTATIONS = ("sdpa", "eager")
MIXED_PRECISION = ("no", "bf16", "fp16")
SCHEDULERS = ("cosine", "linear", "constant")
ACTION_LAYOUTS = ("dexter29", "anchored29", "solved29")
ROTATION_AUGMENT = ("none", "z", "so3")


def _require(cond: bool, name: str, value: Any, what: str) -> None:
    if not cond:
        raise ValueError(f"{name}: {what}, got {value!r}")


@dataclass
class ModelConfig:
    """The model and its processor. Default: Qwen2 from scratch sized for 2 CPU cores."""

    hidden_size: int = 256
    num_layers: int = 4
    num_heads: int = 4
    num_kv_heads: int = 4
    intermediate_size: int = 768
    max_position_embeddings: int = 512
    text_vocab_size: int = 2048  # BPE trained on the dataset's instructions (spec tokens incl.)
    pretrained_lm: str | None = None  # local HF causal-LM folder to start from instead
    num_points: int = 1024  # processor samples each cloud to this many points
    num_visual_tokens: int = 64
    group_size: int = 32
    point_dims: list[int] = field(default_factory=lambda: [64, 128])
    point_hidden: int = 256
    coord_scale: float = 10.0
    attn_implementation: str = "sdpa"
    # the action tokens' layout: "dexter29" (the paper's: palm position in the object frame)
    # or "anchored29" (rotation, joints, then the position relative to the written contacts)
    # or "solved29" (joints, then rotation and position both relative to the pose the written
    # contacts and joints solve to)
    action_layout: str = "dexter29"
    # the point encoder reads each point's unit surface normal beside its position
    point_normals: bool = False
    # retrieval in context: the prompt shows a grasp of the training object nearest in shape
    retrieval: bool = False
    # numbers as numbers: bin tokens' embeddings also carry their value and slot
    numeric_bins: bool = False
    # the contact pointer: contact positions may be copied from the input points (attention
    # over the cloud), so a written contact lies on the surface the model read
    contact_pointer: bool = False
    pointer_sigma: float = 0.003  # metres: the copy's spread around a point
    # the pointer also scores each point by its distances to the contacts written before it
    pointer_relative: bool = False
    # contact patches (0: none): each contact also names which of this many regions of its
    # link's surface touches, and the solved layout fits the palm pose point to point
    contact_patches: int = 0
    # the answer writes the action block (the hand's shape, for a solved layout its joints)
    # before the contacts, so the contact points are drawn for a hand already shaped
    actions_first: bool = False

    def __post_init__(self) -> None:
        _require(isinstance(self.actions_first, bool), "model.actions_first",
                 self.actions_first, "expected true or false")  # fmt: skip
        for name in (
            "hidden_size", "num_layers", "num_heads", "num_kv_heads", "intermediate_size",
            "max_position_embeddings", "num_points", "num_visual_tokens", "group_size",
            "point_hidden",
        ):  # fmt: skip
            v = getattr(self, name)
            _require(isinstance(v, int) and v >= 1, f"model.{name}", v, "expected an int >= 1")
        _require(
            self.hidden_size % self.num_heads == 0,
            "model.hidden_size",
            self.hidden_size,
            f"must be divisible by model.num_heads ({self.num_heads})",
        )
        _require(
            self.num_heads % self.num_kv_heads == 0,
            "model.num_kv_heads",
            self.num_kv_heads,
            f"must divide model.num_heads ({self.num_heads})",
        )
        _require(
            isinstance(self.pointer_sigma, (int, float)) and 0 < self.pointer_sigma < 0.05,
            "model.pointer_sigma", self.pointer_sigma, "expected metres in (0, 0.05)",
        )  # fmt: skip
        _require(
            self.num_visual_tokens <= self.num_points,
            "model.num_visual_tokens",
            self.num_visual_tokens,
            f"must be <= model.num_points ({self.num_points})",
        )
        _require(
            self.attn_implementation in ATTN_IMPLEMENTATIONS,
            "model.attn_implementation",
            self.attn_implementation,
            f"expected one of {ATTN_IMPLEMENTATIONS}",
        )
        _require(self.coord_scale > 0, "model.coord_scale", self.coord_scale, "must be > 0")
        _require(
            self.action_layout in ACTION_LAYOUTS,
            "model.action_layout",
            self.action_layout,
            f"expected one of {ACTION_LAYOUTS}",
        )
        _require(
            isinstance(self.contact_patches, int) and self.contact_patches >= 0,
            "model.contact_patches", self.contact_patches, "expected an int >= 0",
        )  # fmt: skip
        _require(
            self.contact_patches == 0 or self.action_layout == "solved29",
            "model.contact_patches", self.contact_patches,
            "contact patches need model.action_layout: solved29",
        )  # fmt: skip
        self.point_dims = [int(d) for d in self.point_dims]
        _require(
            bool(self.point_dims) and min(self.point_dims) >= 1,
            "model.point_dims",
            self.point_dims,
            "expected a non-empty list of ints >= 1",
        )

    def point_config(self) -> dict[str, Any]:
        """The point encoder's part of the model config (``DexterPointEncoderConfig``)."""
        return {
            "num_tokens": self.num_visual_tokens,
            "group_size": self.group_size,
            "pointnet_dims": list(self.point_dims),
            "hidden_size": self.point_hidden,
            "coord_scale": self.coord_scale,
            "in_features": 6 if self.point_normals else 3,
        }

    def text_config(
        self,
        vocab_size: int | None = None,
        pad_token_id: int | None = None,
        eos_token_id: int | None = None,
    ) -> dict[str, Any]:
        """The LM's part of the model config: a Qwen2 of this size (the only place the default
        LM size is written down; ``DexterConfig``'s default is built from it)."""
        out = {
            "model_type": "qwen2",
            "vocab_size": self.text_vocab_size if vocab_size is None else vocab_size,
            "hidden_size": self.hidden_size,
            "intermediate_size": self.intermediate_size,
            "num_hidden_layers": self.num_layers,
            "num_attention_heads": self.num_heads,
            "num_key_value_heads": self.num_kv_heads,
            "max_position_embeddings": self.max_position_embeddings,
            "tie_word_embeddings": True,
            "rope_parameters": {"rope_type": "default", "rope_theta": 10000.0},
        }
        if pad_token_id is not None:
            out["pad_token_id"] = pad_token_id
        if eos_token_id is not None:
            out["eos_token_id"] = eos_token_id
        return out


@dataclass
class DataConfig:
    """What is read and how each example is built (see ``training/data.py`` for the schema)."""

    split: str = "train"
    with_contacts: bool = True  # False: the paper's w/o-ER ablation (actions only)
    # share of training examples whose contacts are written in a random order, the rest in the
    # order the dataset stores them (the data engine's: the links' order, palm, fingers, thumb);
    # true / false are 1 / 0. Unsteered, a model mostly writes the order it saw most; the
    # shuffled share teaches it to go on after a steering contact that comes first out of
    # that order
    shuffle_contacts: bool | float = 1.0
    position_dropout: float = 0.5  # per contact, training only
    # examples turned about the object's centre, cloud, contacts and grasp together (the
    # force and gravity protocols push along all six axes, so a turned grasp is as valid):
    # "z" about the vertical, "so3" any rotation, "none" as stored
    rotation_augment: str = "none"
    # share of training examples whose instruction names the row's grasp type with the fixed
    # sentence generation appends for --grasp-type (dexter_lm.grasp.taxonomy); 0: never
    grasp_type_prompt: float = 0.0

    def __post_init__(self) -> None:
        _require(bool(self.split), "data.split", self.split, "expected a split name")
        self.shuffle_contacts = float(self.shuffle_contacts)
        _require(
            0.0 <= self.shuffle_contacts <= 1.0,
            "data.shuffle_contacts",
            self.shuffle_contacts,
            "expected true, false or a share in [0, 1]",
        )
        _require(
            0.0 <= self.grasp_type_prompt <= 1.0,
            "data.grasp_type_prompt",
            self.grasp_type_prompt,
            "expected a share in [0, 1]",
        )
        _require(
            0.0 <= self.position_dropout <= 1.0,
            "data.position_dropout",
            self.position_dropout,
            "expected a probability in [0, 1]",
        )
        _require(
            self.rotation_augment in ROTATION_AUGMENT,
            "data.rotation_augment",
            self.rotation_augment,
            f"expected one of {ROTATION_AUGMENT}",
        )


@dataclass
class OptimConfig:
    """AdamW + warmup + schedule; defaults are the paper's Table 6."""

    lr: float = 1e-4
    betas: list[float] = field(default_factory=lambda: [0.9, 0.95])
    eps: float = 1e-8
    weight_decay: float = 1e-10
    warmup_steps: int = 1000
    scheduler: str = "cosine"
    grad_clip: float = 1.0

    def __post_init__(self) -> None:
        _require(self.lr > 0, "optim.lr", self.lr, "must be > 0")
        self.betas = [float(b) for b in self.betas]
        _require(
            len(self.betas) == 2 and all(0 <= b < 1 for b in self.betas),
            "optim.betas",
            self.betas,
            "expected two values in [0, 1)",
        )
        _require(self.eps > 0, "optim.eps", self.eps, "must be > 0")
        _require(self.weight_decay >= 0, "optim.weight_decay", self.weight_decay, "must be >= 0")
        _require(self.warmup_steps >= 0, "optim.warmup_steps", self.warmup_steps, "must be >= 0")
        _require(
            self.scheduler in SCHEDULERS,
            "optim.scheduler",
            self.scheduler,
            f"expected one of {SCHEDULERS}",
        )
        _require(self.grad_clip >= 0, "optim.grad_clip", self.grad_clip, "must be >= 0 (0: off)")


@dataclass
class TrainConfig:
    steps: int = 100_000
    batch_size: int = 64  # global (all processes, all accumulation micro-steps)
    grad_accum: int = 1
    mixed_precision: str = "bf16"
    gradient_checkpointing: bool = True
    seed: int = 0
    log_every: int = 10
    save_every: int = 1000
    keep_checkpoints: int = 0  # 0: keep all
    num_threads: int = 0  # torch intra-op threads per process; 0: leave torch's default
    # bin tokens learn from soft, ordinal targets: a Gaussian of this width (in bins) over the
    # neighbouring bins of the same kind (HL-Gauss), so a guess one bin off costs less than one
    # a hundred bins off; 0: plain one-hot cross-entropy
    bin_label_sigma: float = 0.0
    # start from a trained model instead of fresh weights (fine-tuning): a model folder, a run
    # or checkpoint folder, or "default" for the shipped model. Its processor (text tokenizer,
    # bin statistics, patches) is kept, since its weights are tied to those token meanings, so
    # the model section must describe that model (checked against its run_config.yaml)
    init_from: str | None = None
    # preference fine-tuning (DPO) on the dataset's judged pairs of the init model's own answers
    # (``dexter prep self`` writes them): the weight of that loss beside the answer loss (0: off),
    # its beta (how far from the init model, the reference, the policy may move: smaller is
    # farther), and the pairs per optimizer step
    preference_weight: float = 0.0
    preference_beta: float = 0.1
    preference_batch: int = 8

    def __post_init__(self) -> None:
        for name in ("steps", "batch_size", "grad_accum", "log_every", "save_every",
                     "preference_batch"):  # fmt: skip
            v = getattr(self, name)
            _require(isinstance(v, int) and v >= 1, f"train.{name}", v, "expected an int >= 1")
        _require(
            self.mixed_precision in MIXED_PRECISION,
            "train.mixed_precision",
            self.mixed_precision,
            f"expected one of {MIXED_PRECISION}",
        )
        _require(
            self.batch_size % self.grad_accum == 0,
            "train.batch_size",
            self.batch_size,
            f"must be divisible by train.grad_accum ({self.grad_accum})",
        )
        _require(
            self.keep_checkpoints >= 0, "train.keep_checkpoints", self.keep_checkpoints, ">= 0"
        )
        _require(self.num_threads >= 0, "train.num_threads", self.num_threads, "must be >= 0")
        _require(self.bin_label_sigma >= 0, "train.bin_label_sigma", self.bin_label_sigma, ">= 0")
        _require(
            self.init_from is None or (isinstance(self.init_from, str) and self.init_from),
            "train.init_from", self.init_from, "expected a model folder or 'default'",
        )  # fmt: skip
        _require(self.preference_weight >= 0, "train.preference_weight", self.preference_weight,
                 ">= 0")  # fmt: skip
        _require(self.preference_beta > 0, "train.preference_beta", self.preference_beta, "> 0")
        _require(
            self.preference_weight == 0 or self.init_from is not None,
            "train.preference_weight", self.preference_weight,
            "needs train.init_from: the pairs are the init model's answers, and it is the "
            "reference the loss measures against",
        )  # fmt: skip


@dataclass
class RunConfig:
    model: ModelConfig = field(default_factory=ModelConfig)
    data: DataConfig = field(default_factory=DataConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    def __post_init__(self) -> None:
        _require(
            self.optim.warmup_steps <= self.train.steps,
            "optim.warmup_steps",
            self.optim.warmup_steps,
            f"must be <= train.steps ({self.train.steps})",
        )

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_dict(), sort_keys=False)

    def save(self, path: str | Path) -> None:
        atomic_write_text(path, self.to_yaml())


SECTIONS = {"model": ModelConfig, "data": DataConfig, "optim": OptimConfig, "train": TrainConfig}


def _coerce(value: Any, annotation: Any, name: str) -> Any:
    """``value`` converted to the field's annotated type (from YAML or a CLI string)."""
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        if value is None or (isinstance(value, str) and value.lower() in ("none", "null")):
            if len(args) < len(typing.get_args(annotation)):
                return None
        if len(args) == 1:
            return _coerce(value, args[0], name)
        for arg in args:  # the first type that takes the value, in the order written
            try:
                return _coerce(value, arg, name)
            except ValueError:
                pass
        kinds = " or ".join({bool: "true/false", int: "an integer", float: "a number",
                             str: "a string"}.get(a, str(a)) for a in args)  # fmt: skip
        raise ValueError(f"{name}: expected {kinds}, got {value!r}")
    if origin is list:
        (item,) = typing.get_args(annotation)
        if isinstance(value, str):
            value = yaml.safe_load(value)
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"{name}: expected a list, got {value!r}")
        return [_coerce(v, item, f"{name}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, str) and annotation is float:
        try:
            value = float(value)  # YAML 1.1 reads "3e-4" as a string
        except ValueError:
            raise ValueError(f"{name}: expected a number, got {value!r}") from None
    if isinstance(value, str) and annotation is not str:
        value = yaml.safe_load(value)
    if annotation is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{name}: expected true/false, got {value!r}")
        return value
    if annotation is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            raise ValueError(f"{name}: expected an integer, got {value!r}")
        return value
    if annotation is float:
        if isinstance(value, str):
            try:
                value = float(value)
            except ValueError:
                raise ValueError(f"{name}: expected a number, got {value!r}") from None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{name}: expected a number, got {value!r}")
        return float(value)
    if annotation is str:
        if not isinstance(value, str):
            raise ValueError(f"{name}: expected a string, got {value!r}")
        return value
    return value


def _section_from_dict(section: str, data: Any) -> Any:
    cls = SECTIONS[section]
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ValueError(f"{section}: expected a mapping, got {data!r}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for key, value in data.items():
        if key not in fields:
            raise ValueError(f"{section}.{key}: unknown key; known: {', '.join(fields)}")
        kwargs[key] = _coerce(value, hints[key], f"{section}.{key}")
    return cls(**kwargs)


def config_from_dict(data: dict[str, Any]) -> RunConfig:
    if not isinstance(data, dict):
        raise ValueError(f"config: expected a mapping of sections, got {type(data).__name__}")
    unknown = [k for k in data if k not in SECTIONS]
    if unknown:
        raise ValueError(f"config: unknown section {unknown[0]!r}; known: {', '.join(SECTIONS)}")
    return RunConfig(**{s: _section_from_dict(s, data.get(s)) for s in SECTIONS})


def apply_overrides(data: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """``["optim.lr=3e-4", "train.steps=10"]`` applied onto a config dict (values as YAML)."""
    out: dict[str, Any] = {}
    for k, v in data.items():
        if v is not None and not isinstance(v, dict):
            raise ValueError(f"{k}: expected a mapping of keys, got {v!r}")
        out[k] = dict(v or {})
    for item in overrides:
        key, sep, value = item.partition("=")
        parts = key.strip().split(".")
        if not sep or len(parts) != 2 or not all(parts):
            raise ValueError(f"override {item!r}: expected section.key=value, e.g. optim.lr=3e-4")
        section, name = parts
        if section not in SECTIONS:
            raise ValueError(f"override {item!r}: unknown section {section!r}")
        out.setdefault(section, {})[name] = value
    return out


def load_config(path: str | Path | None = None, overrides: list[str] | None = None) -> RunConfig:
    """A RunConfig from a YAML file (None: all defaults) with ``key=value`` overrides."""
    data: dict[str, Any] = {}
    if path is not None:
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
        except OSError as exc:
            raise ValueError(f"config {str(p)!r}: cannot read ({exc})") from None
        try:
            data = yaml.safe_load(text) or {}
        except yaml.YAMLError as exc:
            raise ValueError(f"config {str(p)!r}: invalid YAML ({exc})") from None
        if not isinstance(data, dict):
            raise ValueError(f"config {str(p)!r}: expected a mapping of sections")
    return config_from_dict(apply_overrides(data, overrides or []))
