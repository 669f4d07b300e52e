"""Build a processor and a fresh model for a run from its config and training data."""

from __future__ import annotations

import numpy as np

from dexter_lm.modeling.configuration_dexter import DexterConfig
from dexter_lm.modeling.modeling_dexter import DexterForGraspGeneration
from dexter_lm.modeling.processing_dexter import DexterProcessor, fit_grasp_tokenizer
from dexter_lm.tokenizer.spec import load_spec
from dexter_lm.tokenizer.text_tokenizer import (
    build_prompt,
    load_text_tokenizer,
    train_text_tokenizer,
)
from dexter_lm.training.config import DataConfig, ModelConfig
from dexter_lm.training.data import GraspRecords, ObjectClouds


def build_processor(
    model_cfg: ModelConfig, data_cfg: DataConfig, records: GraspRecords, objects: ObjectClouds
) -> DexterProcessor:
    """Text tokenizer (BPE on the prompts, or the pretrained LM's) + statistics fitted on the
    training split in the centred frame."""
    spec = load_spec()
    if model_cfg.pretrained_lm:
        tokenizer = load_text_tokenizer(model_cfg.pretrained_lm, spec)
    else:
        texts = sorted({build_prompt(i, spec) for ins in records.instructions for i in ins})
        tokenizer = train_text_tokenizer(texts, vocab_size=model_cfg.text_vocab_size, spec=spec)
    centres = np.stack([objects.centres[o] for o in records.object_ids])
    pts, owners = [], []
    for i, cs in enumerate(records.contacts):
        for _, xyz in cs:
            if xyz is not None:
                pts.append(xyz)
                owners.append(i)
    if not pts:  # w/o-ER data without contacts: any non-degenerate range will do
        pts, owners = [np.zeros(3), np.ones(3) * 0.1], [0, 0]
    grasp_tok = fit_grasp_tokenizer(
        records.actions, np.stack(pts), centres, centres[owners], records.layout, spec
    )
    return DexterProcessor(
        tokenizer,
        grasp_tok,
        num_points=model_cfg.num_points,
        num_visual_tokens=model_cfg.num_visual_tokens,
        spec=spec,
        with_contacts=data_cfg.with_contacts,
    )


def model_config(model_cfg: ModelConfig, processor: DexterProcessor) -> DexterConfig:
    """The model config of a run: its ``model`` section's sizes, the processor's token ids."""
    text = model_cfg.text_config(processor.vocab_size, processor.ids.pad, processor.ids.im_end)
    return DexterConfig(
        point_config=model_cfg.point_config(),
        text_config=text,
        vision_pad_token_id=processor.vision_pad_id,
    )


def build_model(model_cfg: ModelConfig, processor: DexterProcessor) -> DexterForGraspGeneration:
    """A freshly initialised model (seed torch first for a reproducible init)."""
    if model_cfg.pretrained_lm:
        cfg = model_config(model_cfg, processor)
        model = DexterForGraspGeneration.from_text_pretrained(
            model_cfg.pretrained_lm,
            cfg.point_config,
            vocab_size=processor.vocab_size,
            vision_pad_token_id=processor.vision_pad_id,
        )
    else:
        model = DexterForGraspGeneration(model_config(model_cfg, processor))
    model.config.text_config._attn_implementation = model_cfg.attn_implementation
    model.set_attn_implementation(model_cfg.attn_implementation)
    return model
