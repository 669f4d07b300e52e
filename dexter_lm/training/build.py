"""Build a processor and a fresh model for a run from its config and training data."""

from __future__ import annotations

import numpy as np

from dexter_lm.grasp.taxonomy import grasp_type_phrase
from dexter_lm.hand.patches import LinkPatches
from dexter_lm.hand.templates import TEMPLATES
from dexter_lm.modeling.configuration_dexter import DexterConfig
from dexter_lm.modeling.modeling_dexter import DexterForGraspGeneration
from dexter_lm.modeling.processing_dexter import DexterProcessor, fit_grasp_tokenizer
from dexter_lm.retrieval import RetrievalIndex
from dexter_lm.tokenizer.grasp_tokenizer import GraspTokenizer
from dexter_lm.tokenizer.spec import TokenizerSpec, load_spec
from dexter_lm.tokenizer.text_tokenizer import (
    build_prompt,
    load_text_tokenizer,
    train_text_tokenizer,
)
from dexter_lm.training.augment import random_rotation, rotate_contacts, rotate_pose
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
        if data_cfg.grasp_type_prompt > 0:  # the type sentences, so each is a few tokens
            texts += [build_prompt(grasp_type_phrase(t), spec) for t in TEMPLATES]
        tokenizer = train_text_tokenizer(texts, vocab_size=model_cfg.text_vocab_size, spec=spec)
    # the w/o-ER ablation of a patch config has no contacts to place: no patches (as it has no
    # pointer), so "the same config with data.with_contacts=false" is its twin
    use_patches = model_cfg.contact_patches and data_cfg.with_contacts
    patches = LinkPatches.build(model_cfg.contact_patches) if use_patches else None
    grasp_tok = fit_statistics(model_cfg, data_cfg, records, objects, spec, patches=patches)
    return DexterProcessor(
        tokenizer,
        grasp_tok,
        num_points=model_cfg.num_points,
        num_visual_tokens=model_cfg.num_visual_tokens,
        spec=spec,
        with_contacts=data_cfg.with_contacts,
        point_features="xyz_normal" if model_cfg.point_normals else "xyz",
        retrieval=build_index(records, objects) if model_cfg.retrieval else None,
        bin_features=model_cfg.numeric_bins,
        patches=patches,
    )


def build_index(records: GraspRecords, objects: ObjectClouds) -> RetrievalIndex:
    """The retrieval index of a run: its training split's objects and grasps."""
    if records.grasp_types is None:
        types = [None] * len(records)
    else:
        types = records.grasp_types
    return RetrievalIndex.build(
        records.object_ids, records.actions, records.contacts, types,
        {o: objects.points[o] for o in set(records.object_ids)}, objects.centres,
    )  # fmt: skip


# rotations drawn per training row when fitting the statistics of an augmented run
AUGMENT_DRAWS = 4


def fit_statistics(
    model_cfg: ModelConfig,
    data_cfg: DataConfig,
    records: GraspRecords,
    objects: ObjectClouds,
    spec: TokenizerSpec,
    seed: int = 0,
    patches: LinkPatches | None = None,
) -> GraspTokenizer:
    """The grasp tokenizer's statistics, fitted on the training split as training writes it:
    in the centred frame, turned as the augmentation turns it, and, for anchored tokens, with
    the contact positions dropped as training drops them (the residual is measured from the
    contacts an answer actually carries)."""
    rng = np.random.default_rng(seed)
    draws = AUGMENT_DRAWS if data_cfg.rotation_augment != "none" else 1
    actions, points, rows = [], [], []
    for _ in range(draws):
        for i, oid in enumerate(records.object_ids):
            c = objects.centres[oid]
            a = np.array(records.actions[i], dtype=np.float64)
            a[:3] -= c
            cs = [
                (link, None if x is None else np.asarray(x) - c) for link, x in records.contacts[i]
            ]
            rot = random_rotation(rng, data_cfg.rotation_augment)
            if rot is not None:
                a, cs = rotate_pose(a, rot), rotate_contacts(cs, rot)
            points += [x for _, x in cs if x is not None]
            if data_cfg.position_dropout > 0:
                keep = rng.random(len(cs)) >= data_cfg.position_dropout
                cs = [(link, x if k else None) for (link, x), k in zip(cs, keep)]
            actions.append(a)
            rows.append(cs if data_cfg.with_contacts else [])
    if not points:  # w/o-ER data without contacts: any non-degenerate range will do
        points = [np.zeros(3), np.ones(3) * 0.1]
    zero = np.zeros((len(actions), 3))
    return fit_grasp_tokenizer(
        np.stack(actions), np.stack(points), zero, np.zeros((len(points), 3)),
        model_cfg.action_layout if records.layout == "dexter29" else records.layout, spec,
        anchored_contacts=rows, patches=patches,
        actions_first=model_cfg.actions_first and data_cfg.with_contacts,
    )  # fmt: skip


def model_config(model_cfg: ModelConfig, processor: DexterProcessor) -> DexterConfig:
    """The model config of a run: its ``model`` section's sizes, the processor's token ids."""
    text = model_cfg.text_config(processor.vocab_size, processor.ids.pad, processor.ids.im_end)
    return DexterConfig(
        point_config=model_cfg.point_config(),
        text_config=text,
        vision_pad_token_id=processor.vision_pad_id,
        num_bin_slots=processor.num_bin_slots if processor.bin_features else 0,
        **(pointer_fields(model_cfg, processor) if model_cfg.contact_pointer else {}),
    )


def pointer_fields(model_cfg: ModelConfig, processor: DexterProcessor) -> dict:
    """The contact pointer's part of the model config: the position bins' range (the
    processor's centred frame) and the token ids it reads and writes. None without contacts
    in the answer (the w/o-ER ablation of a pointer config has nothing to point at)."""
    if not processor.with_contacts:
        return {}
    stats = processor.grasp_tokenizer.stats
    return {
        "pointer_sigma": float(model_cfg.pointer_sigma),
        "pointer_relative": bool(model_cfg.pointer_relative),
        "pointer_pos_bin_ids": [int(i) for i in processor.ids.pos_bins],
        "pointer_link_ids": [int(i) for i in processor.ids.links],
        "pointer_bin_lo": [float(v) for v in stats.contact_min],
        "pointer_bin_hi": [float(v) for v in stats.contact_max],
    }


def build_model(model_cfg: ModelConfig, processor: DexterProcessor) -> DexterForGraspGeneration:
    """A freshly initialised model (seed torch first for a reproducible init)."""
    if model_cfg.pretrained_lm:
        cfg = model_config(model_cfg, processor)
        model = DexterForGraspGeneration.from_text_pretrained(
            model_cfg.pretrained_lm,
            cfg.point_config,
            vocab_size=processor.vocab_size,
            vision_pad_token_id=processor.vision_pad_id,
            **(pointer_fields(model_cfg, processor) if model_cfg.contact_pointer else {}),
        )
    else:
        model = DexterForGraspGeneration(model_config(model_cfg, processor))
    model.config.text_config._attn_implementation = model_cfg.attn_implementation
    model.set_attn_implementation(model_cfg.attn_implementation)
    return model
