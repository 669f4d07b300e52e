"""DexterForGraspGeneration: point encoder + projector + any HF causal LM, prefix attention.

Forward pass (nanoGPT style, shapes in comments):

    points (B, P, 3) ──► point encoder ──► (B, N, C) ──► projector ──► (B, N, H)
    input_ids (B, L) with N × <|vision_pad|> per row ──► embeddings (B, L, H)
    visual tokens scattered into the <|vision_pad|> rows; prefix mask (B, 1, L, L)
    ──► LM body ──► lm_head ──► logits (B, L, V), loss on labels != -100
    with the contact pointer (optional): the rows where a position bin comes next get the
    log-probabilities of the LM's bins mixed with a copy from the points (contact_pointer.py)

Only a chunk that contains the visual tokens needs the prefix mask; later decoding steps are
plain causal (each new token sees all earlier ones anyway), so the LM's own 2-D mask is used.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn
from transformers import AutoModelForCausalLM, GenerationMixin, PreTrainedModel
from transformers.activations import ACT2FN
from transformers.cache_utils import Cache
from transformers.utils import ModelOutput

from dexter_lm.modeling.configuration_dexter import DexterConfig, DexterPointEncoderConfig
from dexter_lm.modeling.contact_pointer import NO_AXIS, ContactPointer
from dexter_lm.modeling.point_encoder import build_point_encoder
from dexter_lm.modeling.prefix_mask import prefix_attention_mask


@dataclass
class DexterOutput(ModelOutput):
    loss: torch.Tensor | None = None
    logits: torch.Tensor | None = None
    cache: Cache | None = None
    # the contact pointer's keys and point coordinates, from the chunk that read the points;
    # pass them back (repeated per sample) with each later decoding step
    pointer_memory: tuple[torch.Tensor, torch.Tensor] | None = None
    hidden_states: tuple[torch.Tensor, ...] | None = None
    attentions: tuple[torch.Tensor, ...] | None = None


class DexterProjector(nn.Module):
    """Two-layer MLP from the point encoder's width to the LM's (LLaVA's projector)."""

    def __init__(self, in_dim: int, out_dim: int, act: str):
        super().__init__()
        self.linear_1 = nn.Linear(in_dim, out_dim)
        self.act = ACT2FN[act]
        self.linear_2 = nn.Linear(out_dim, out_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.linear_2(self.act(self.linear_1(x)))


class BinEmbedding(nn.Module):
    """What a bin token adds to its id's embedding: its slot (contact axis x/y/z, or action
    field 0..D-1; slot 0 is "not a bin") and its value v in [0, 1] as Fourier features
    sin/cos(2^k pi v), k < ``frequencies`` — enough octaves to tell neighbouring bins apart."""

    def __init__(self, num_slots: int, frequencies: int, hidden: int) -> None:
        super().__init__()
        self.slot = nn.Embedding(num_slots, hidden)
        self.value = nn.Linear(2 * frequencies + 1, hidden)
        self.register_buffer(
            "freqs", torch.pi * 2.0 ** torch.arange(frequencies, dtype=torch.float32),
            persistent=False,
        )  # fmt: skip

    def forward(self, slots: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
        """(B, L) slots and values → (B, L, H), zero where the slot is 0."""
        angles = values.float()[..., None] * self.freqs  # (B, L, F)
        feats = torch.cat([angles.sin(), angles.cos(), values.float()[..., None]], dim=-1)
        is_bin = (slots > 0).unsqueeze(-1)
        return torch.where(is_bin, self.slot(slots) + self.value(feats), 0.0)


class DexterPreTrainedModel(PreTrainedModel):
    config: DexterConfig
    config_class = DexterConfig
    base_model_prefix = "dexter"
    main_input_name = "input_ids"
    supports_gradient_checkpointing = True
    _supports_sdpa = True
    _supports_flash_attn = False
    _supports_flex_attn = False
    _supports_attention_backend = True
    _no_split_modules = ["Qwen2DecoderLayer"]

    def _init_weights(self, module: nn.Module) -> None:
        std = getattr(self.config.text_config, "initializer_range", 0.02)
        if isinstance(module, nn.Linear):
            nn.init.normal_(module.weight, mean=0.0, std=std)
            if module.bias is not None:
                nn.init.zeros_(module.bias)
        elif isinstance(module, nn.Embedding):
            nn.init.normal_(module.weight, mean=0.0, std=std)
        elif isinstance(module, nn.LayerNorm):
            nn.init.ones_(module.weight)
            nn.init.zeros_(module.bias)
        else:
            super()._init_weights(module)


class DexterForGraspGeneration(DexterPreTrainedModel, GenerationMixin):
    """Point cloud + prompt → next-token logits over text, link, bin and delimiter tokens."""

    _tied_weights_keys = {
        "language_model.lm_head.weight": "language_model.model.embed_tokens.weight"
    }

    def __init__(self, config: DexterConfig):
        super().__init__(config)
        self.point_encoder = build_point_encoder(config.point_config)
        self.projector = DexterProjector(
            self.point_encoder.out_dim, config.text_config.hidden_size, config.projector_hidden_act
        )
        self.language_model = AutoModelForCausalLM.from_config(config.text_config)
        self.bin_embedding = (
            BinEmbedding(
                config.num_bin_slots, config.bin_frequencies, config.text_config.hidden_size
            )
            if config.num_bin_slots
            else None
        )
        self.pointer = (
            ContactPointer(
                config.text_config.hidden_size,
                config.pointer_dim,
                config.pointer_sigma,
                list(config.pointer_bin_lo),
                list(config.pointer_bin_hi),
                list(config.pointer_pos_bin_ids),
                list(config.pointer_link_ids),
                config.text_config.vocab_size,
                float(config.point_config.coord_scale),
                relative=bool(config.pointer_relative),
            )
            if config.contact_pointer
            else None
        )
        self.post_init()

    # -- plumbing the HF helpers expect -----------------------------------------------------

    def get_input_embeddings(self) -> nn.Module:
        return self.language_model.get_input_embeddings()

    def set_input_embeddings(self, value: nn.Module) -> None:
        self.language_model.set_input_embeddings(value)

    def get_output_embeddings(self) -> nn.Module:
        return self.language_model.get_output_embeddings()

    def set_output_embeddings(self, value: nn.Module) -> None:
        self.language_model.set_output_embeddings(value)

    def get_decoder(self) -> nn.Module:
        return self.language_model.get_decoder()

    # -- the model ----------------------------------------------------------------------------

    def encode_points(self, points: torch.Tensor) -> torch.Tensor:
        """(B, P, 3) centred points → (B, N, H) visual tokens in the LM's embedding space."""
        return self.projector(self.point_encoder(points))

    def merge_visual_tokens(
        self, input_ids: torch.Tensor, inputs_embeds: torch.Tensor, visual: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Scatter ``visual`` (B, N, H) into the <|vision_pad|> rows; returns (embeds, is_vis)."""
        is_vis = input_ids == self.config.vision_pad_token_id  # (B, L)
        counts = is_vis.sum(dim=1)
        n = visual.shape[1]
        if visual.shape[0] != input_ids.shape[0] or bool((counts != n).any()):
            raise ValueError(
                f"input_ids: each row needs {n} <|vision_pad|> tokens (id "
                f"{self.config.vision_pad_token_id}) for {visual.shape[0]} point clouds of "
                f"{n} visual tokens; got {counts.tolist()} in {input_ids.shape[0]} rows"
            )
        embeds = inputs_embeds.masked_scatter(is_vis.unsqueeze(-1), visual.to(inputs_embeds.dtype))
        return embeds, is_vis

    def forward(
        self,
        input_ids: torch.LongTensor | None = None,
        points: torch.Tensor | None = None,
        attention_mask: torch.Tensor | None = None,
        visual_features: torch.Tensor | None = None,
        position_ids: torch.LongTensor | None = None,
        cache: Cache | None = None,
        inputs_embeds: torch.Tensor | None = None,
        labels: torch.LongTensor | None = None,
        use_cache: bool | None = None,
        logits_to_keep: int = 0,
        bin_slots: torch.LongTensor | None = None,
        bin_values: torch.Tensor | None = None,
        pointer_memory: tuple[torch.Tensor, torch.Tensor] | None = None,
        pointer_state: torch.LongTensor | None = None,
        pointer_contacts: tuple[torch.Tensor, torch.Tensor] | None = None,
        **kwargs,
    ) -> DexterOutput:
        """``points`` (B, P, 3) in the processor's centred frame, or ``visual_features``
        (B, N, H) already encoded by :meth:`encode_points`; ``labels`` (B, L), -100 = no loss.

        The loss is next-token cross-entropy: ``logits[:, t]`` predicts ``labels[:, t + 1]``.
        With ``labels``, the contact pointer mixes its copy in only at rows whose next label
        counts (the loss is the same; the other rows' logits are the LM's own).

        With the contact pointer, the chunk that reads ``points`` returns ``pointer_memory``;
        later chunks (decoding with a cache) pass it back with ``pointer_state`` (B, L, 3), the
        :func:`~dexter_lm.modeling.contact_pointer.pointer_state` of their tokens, which needs
        the tokens before the chunk (a chunk that starts the sequence computes its own), and,
        for the relative pointer, ``pointer_contacts``, its ``contacts(ids, L)`` of the whole
        sequence so far.
        """
        if input_ids is None and inputs_embeds is None:
            raise ValueError("forward: pass input_ids or inputs_embeds")
        if inputs_embeds is None:
            inputs_embeds = self.get_input_embeddings()(input_ids)  # (B, L, H)
        if self.bin_embedding is not None:
            if bin_slots is None or bin_values is None:
                raise ValueError("forward: this model reads bin_slots and bin_values (the "
                                 "processor's bin_features) beside input_ids")  # fmt: skip
            inputs_embeds = inputs_embeds + self.bin_embedding(bin_slots, bin_values).to(
                inputs_embeds.dtype
            )
        mask = attention_mask
        if points is not None and visual_features is not None:
            raise ValueError("forward: pass points or visual_features, not both")
        if points is not None or visual_features is not None:
            if input_ids is None:
                raise ValueError("forward: points need input_ids to find the <|vision_pad|> rows")
            if cache is not None and cache.get_seq_length() > 0:
                raise ValueError("forward: points must come with the first chunk (empty cache)")
            if points is not None:
                tokens, centres = self.point_encoder(points, return_centres=True)
                visual = self.projector(tokens)
            else:
                if self.pointer is not None:
                    raise ValueError("forward: this model's contact pointer reads the points; "
                                     "pass points, not visual_features")  # fmt: skip
                visual = visual_features
            inputs_embeds, is_vis = self.merge_visual_tokens(input_ids, inputs_embeds, visual)
            mask = prefix_attention_mask(is_vis, attention_mask, dtype=inputs_embeds.dtype)
        if position_ids is None and attention_mask is not None and attention_mask.ndim == 2:
            # left padding (batched prompts of unequal length) must not shift positions
            past = cache.get_seq_length() if cache is not None else 0
            full = attention_mask.long().cumsum(-1) - 1
            position_ids = full[:, past : past + inputs_embeds.shape[1]].clamp(min=0)
        out = self.get_decoder()(
            inputs_embeds=inputs_embeds,
            attention_mask=mask,
            position_ids=position_ids,
            cache=cache,
            use_cache=use_cache,
            **kwargs,
        )
        hidden = out.last_hidden_state  # (B, L, H)
        if self.pointer is not None:
            if points is not None:
                vis = hidden[is_vis].view(hidden.shape[0], -1, hidden.shape[-1])
                pointer_memory = self.pointer.memory(points, centres, vis)
            if pointer_memory is None:
                raise ValueError("forward: a later decoding chunk needs the pointer_memory the "
                                 "first chunk returned")  # fmt: skip
            # what the pointer reads off the tokens needs the whole sequence: a chunk that
            # continues a cached one must bring it
            whole = input_ids is not None and (
                cache is None or cache.get_seq_length() <= input_ids.shape[1]
            )
            if pointer_state is None:
                if not whole:
                    raise ValueError("forward: a later decoding chunk needs its pointer_state")
                pointer_state = self.pointer.state(input_ids)
            if self.pointer.relative and pointer_contacts is None:
                if not whole:
                    raise ValueError("forward: a later decoding chunk needs its pointer_contacts")
                pointer_contacts = self.pointer.contacts(input_ids, input_ids.shape[1])
            if labels is not None:
                # a row whose next token carries no loss (the prompt, a retrieved example's
                # contacts in it) needs no copy: the loss is the same without one
                scored = F.pad(labels[:, 1:] != -100, (0, 1), value=False)
                pointer_state = pointer_state.clone()
                pointer_state[..., 0] = torch.where(
                    scored.to(pointer_state.device), pointer_state[..., 0], NO_AXIS
                )
        if labels is None and logits_to_keep:
            hidden = hidden[:, -logits_to_keep:]
            if pointer_state is not None:
                pointer_state = pointer_state[:, -logits_to_keep:]
            if pointer_contacts is not None:
                pointer_contacts = (pointer_contacts[0], pointer_contacts[1][:, -logits_to_keep:])
        logits = self.get_output_embeddings()(hidden)  # (B, L, V)
        if self.pointer is not None:
            logits = self.pointer(hidden, logits, pointer_state, pointer_memory, pointer_contacts)
        loss = None
        if labels is not None:
            loss = F.cross_entropy(
                logits[:, :-1].float().reshape(-1, logits.shape[-1]),
                labels[:, 1:].reshape(-1).to(logits.device),
                ignore_index=-100,
            )
        return DexterOutput(
            loss=loss,
            logits=logits,
            cache=out.cache if use_cache else None,
            pointer_memory=pointer_memory if self.pointer is not None else None,
            hidden_states=getattr(out, "hidden_states", None),
            attentions=getattr(out, "attentions", None),
        )

    def prepare_inputs_for_generation(self, *args, is_first_iteration: bool = False, **kwargs):
        points = kwargs.pop("points", None)
        inputs = super().prepare_inputs_for_generation(
            *args, is_first_iteration=is_first_iteration, **kwargs
        )
        if is_first_iteration or not kwargs.get("use_cache", True):
            inputs["points"] = points
        return inputs

    @classmethod
    def from_text_pretrained(
        cls,
        text_model_dir: str,
        point_config: DexterPointEncoderConfig | dict | None,
        vocab_size: int,
        vision_pad_token_id: int,
        **config_kwargs,
    ) -> DexterForGraspGeneration:
        """Start from a local pretrained causal LM (e.g. Qwen2.5-0.5B) with a grown vocabulary.

        New embedding rows are drawn from a Gaussian with the existing rows' mean and covariance
        (``resize_token_embeddings(mean_resizing=True)``), so the new tokens start "typical".
        """
        lm = AutoModelForCausalLM.from_pretrained(text_model_dir)
        if vocab_size < lm.get_input_embeddings().weight.shape[0]:
            raise ValueError(
                f"vocab_size: {vocab_size} is smaller than the pretrained model's "
                f"{lm.get_input_embeddings().weight.shape[0]}"
            )
        lm.resize_token_embeddings(vocab_size, mean_resizing=True)
        config = DexterConfig(
            point_config=point_config,
            text_config=lm.config,
            vision_pad_token_id=vision_pad_token_id,
            **config_kwargs,
        )
        model = cls(config)
        model.language_model.load_state_dict(lm.state_dict())
        return model


def enable_checkpointing(model: PreTrainedModel) -> None:
    """Activation (gradient) checkpointing on every LM layer, across transformers versions."""
    kwargs = {"use_reentrant": False}
    if hasattr(model, "activation_checkpointing_enable"):  # transformers >= 5.x
        model.activation_checkpointing_enable(kwargs)
    else:
        model.gradient_checkpointing_enable(gradient_checkpointing_kwargs=kwargs)
