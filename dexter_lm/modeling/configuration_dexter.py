"""Configuration of the DextER grasp generator: a point encoder and a causal LM, composed.

``DexterConfig`` is a composite :class:`~transformers.PreTrainedConfig` (the LLaVA pattern):
``point_config`` describes the point-cloud encoder (:class:`DexterPointEncoderConfig`) and
``text_config`` any HF causal LM config (a small Qwen2 by default). The token ids the model needs
(``vision_pad_token_id``) come from the processor's text tokenizer when the model is built.
"""

from __future__ import annotations

from huggingface_hub.dataclasses import strict
from transformers import AutoConfig, PreTrainedConfig
from transformers.configuration_utils import SubConfigSpec

from dexter_lm.training.config import ModelConfig

# The default LM: the training config's default size (a Qwen2 small enough to train from
# scratch on 2 CPU cores), so that the size is written down in one place.
DEFAULT_TEXT_CONFIG = {k: v for k, v in ModelConfig().text_config().items() if k != "model_type"}

POINT_ENCODER_TYPES = ("pointnet_groups",)


@strict
class DexterPointEncoderConfig(PreTrainedConfig):
    """The from-scratch point encoder: FPS centres, k-NN groups, a mini-PointNet per group.

    ``num_tokens`` groups become ``num_tokens`` visual tokens of width ``hidden_size``.
    Coordinates enter multiplied by ``coord_scale`` (metres → roughly unit range for objects of
    ~10 cm); the scale is a fixed constant, so the object's metric size stays visible.
    ``encoder_type`` names the implementation in ``point_encoder.POINT_ENCODERS`` (the place to
    plug in a pretrained encoder such as PartField or Uni3D).
    """

    model_type = "dexter_point_encoder"
    base_config_key = "point_config"

    encoder_type: str = "pointnet_groups"
    num_tokens: int = 64
    group_size: int = 32
    coord_scale: float = 10.0
    pointnet_dims: list[int] | tuple[int, ...] = (64, 128)
    hidden_size: int = 256
    initializer_range: float = 0.02
    # features per input point: 3 (xyz) or 6 (xyz and the unit surface normal)
    in_features: int = 3

    def __post_init__(self, **kwargs):
        if self.encoder_type not in POINT_ENCODER_TYPES:
            raise ValueError(
                f"point_config.encoder_type: unknown {self.encoder_type!r}; "
                f"known: {POINT_ENCODER_TYPES}"
            )
        for name in ("num_tokens", "group_size", "hidden_size"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"point_config.{name}: must be >= 1, got {getattr(self, name)}")
        if self.in_features not in (3, 6):
            raise ValueError(f"point_config.in_features: 3 or 6, got {self.in_features}")
        if not self.coord_scale > 0:
            raise ValueError(f"point_config.coord_scale: must be > 0, got {self.coord_scale}")
        self.pointnet_dims = [int(d) for d in self.pointnet_dims]
        if not self.pointnet_dims or min(self.pointnet_dims) < 1:
            raise ValueError(f"point_config.pointnet_dims: invalid {self.pointnet_dims}")
        super().__post_init__(**kwargs)


@strict
class DexterConfig(PreTrainedConfig):
    """Composite config of :class:`DexterForGraspGeneration`.

    ``vision_pad_token_id``: id of ``<|vision_pad|>``; the prompt carries ``num_visual_tokens``
    of them, replaced by the point encoder's tokens. ``projector_hidden_act``: activation of the
    two-layer MLP from the point encoder's width to the LM's.
    """

    model_type = "dexter"
    sub_configs_defaults = {
        "point_config": DexterPointEncoderConfig,
        "text_config": SubConfigSpec(
            config_class=AutoConfig, model_type="qwen2", init_kwargs=dict(DEFAULT_TEXT_CONFIG)
        ),
    }

    point_config: dict | PreTrainedConfig | None = None
    text_config: dict | PreTrainedConfig | None = None
    vision_pad_token_id: int = 0
    projector_hidden_act: str = "gelu"
    tie_word_embeddings: bool = True
    # numbers as numbers: a bin token's input embedding also carries its value (Fourier
    # features of the bin's place in its range) and its slot (which contact axis or action
    # field it is), so neighbouring bins share what they learn; 0 slots: off
    num_bin_slots: int = 0
    bin_frequencies: int = 8
    # the contact pointer (modeling/contact_pointer.py): contact-position bins may be copied
    # from the input points. Off when ``pointer_pos_bin_ids`` is empty; the bins' range per
    # axis (the processor's centred frame, metres), the ids of the position-bin and link
    # tokens, the copy kernel's width (metres) and the attention width come with it
    pointer_dim: int = 64
    pointer_sigma: float = 0.003
    pointer_pos_bin_ids: list | None = None
    pointer_link_ids: list | None = None
    pointer_bin_lo: list | None = None
    pointer_bin_hi: list | None = None
    pointer_relative: bool = False  # also score points by their distances to earlier contacts

    def __post_init__(self, **kwargs):
        super().__post_init__(**kwargs)
        if self.num_bin_slots < 0 or self.bin_frequencies < 1:
            raise ValueError(f"num_bin_slots / bin_frequencies: invalid ({self.num_bin_slots}, "
                             f"{self.bin_frequencies})")  # fmt: skip
        if self.pointer_pos_bin_ids:
            if not (self.pointer_link_ids and self.pointer_bin_lo and self.pointer_bin_hi):
                raise ValueError(
                    "pointer_*: the contact pointer needs pointer_link_ids, "
                    "pointer_bin_lo and pointer_bin_hi beside pointer_pos_bin_ids"
                )
            if len(self.pointer_bin_lo) != 3 or len(self.pointer_bin_hi) != 3:
                raise ValueError("pointer_bin_lo / pointer_bin_hi: three values (x, y, z)")
            if not self.pointer_sigma > 0 or self.pointer_dim < 1:
                raise ValueError(f"pointer_sigma / pointer_dim: invalid ({self.pointer_sigma}, "
                                 f"{self.pointer_dim})")  # fmt: skip
        if self.vision_pad_token_id < 0:
            raise ValueError(f"vision_pad_token_id: must be >= 0, got {self.vision_pad_token_id}")
        self.tie_word_embeddings = bool(getattr(self.text_config, "tie_word_embeddings", False))

    @property
    def contact_pointer(self) -> bool:
        return bool(self.pointer_pos_bin_ids)

    @property
    def num_visual_tokens(self) -> int:
        return int(self.point_config.num_tokens)
