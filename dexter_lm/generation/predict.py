"""predict_grasps: point cloud + instruction (+ steering contacts) → K grasps in the object frame.

The prompt (and any forced steering prefix) is encoded once per object with batch 1; its KV
cache is then repeated for a batch of samples, and the answer is decoded token by token with the
grammar mask, temperature and top-p. Tokens the grammar forces once the last action bin is out
(``<|action_end|>``, ``<|im_end|>``) are appended without running the model.

Steering (DextER's Steer-k): the user's contacts are forced as the start of the contact section.
A contact with a position forces the link and its three position bins; a link-only contact
forces the link and lets the model choose the position. A model with contact patches chooses
each contact's patch (where on the link it touches) itself, steered or not. Positions are in
the object frame and must lie inside the grasp tokenizer's range (ValueError otherwise, never
clipped).
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from transformers import TopPLogitsWarper

from dexter_lm.generation.grammar import (
    ACTIONS,
    AFTER_LINK,
    PATCH,
    POS1,
    POS2,
    GraspGrammar,
)
from dexter_lm.grasp.grasp import Grasp
from dexter_lm.grasp.layouts import from_layout
from dexter_lm.modeling.modeling_dexter import DexterForGraspGeneration
from dexter_lm.modeling.processing_dexter import BinSlotTracker, DexterProcessor
from dexter_lm.threads import auto_threads, torch_threads

FREE = -1  # a slot of the steering schedule the model fills


@dataclass
class GraspPrediction:
    """K sampled grasps of one object, in the object frame."""

    grasps: Grasp  # (K, 29) dexter29
    actions: np.ndarray  # (K, D) in the processor's layout, object frame
    contacts: list[list[tuple[str, np.ndarray | None]]]  # per grasp, object frame
    token_ids: list[list[int]]  # per grasp, the answer ids
    centre: np.ndarray  # (3,) object centre the model worked around
    stats: dict[str, Any] = field(default_factory=dict)
    raw_grasps: Grasp | None = None  # the model's own, when ``grasps`` were refined


def parse_contacts(
    contacts: Sequence[Any] | None,
) -> list[tuple[str, np.ndarray | None]]:
    """Steering contacts as (link, xyz or None): accepts tuples, dicts {link, point} or
    strings ``"rh_thdistal"`` / ``"rh_thdistal@x,y,z"``."""
    out: list[tuple[str, np.ndarray | None]] = []
    for i, c in enumerate(contacts or []):
        if isinstance(c, str):
            link, _, rest = c.partition("@")
            xyz = None
            if rest:
                try:
                    xyz = np.array([float(v) for v in rest.split(",")])
                except ValueError:
                    raise ValueError(f"contacts[{i}]: bad position in {c!r}") from None
                if xyz.shape != (3,):
                    raise ValueError(f"contacts[{i}]: position needs 3 values, got {c!r}")
            out.append((link.strip(), xyz))
        elif isinstance(c, dict):
            p = c.get("point")
            out.append((c.get("link"), None if p is None else np.asarray(p, dtype=np.float64)))
        elif isinstance(c, (tuple, list)) and len(c) == 2:
            out.append((c[0], None if c[1] is None else np.asarray(c[1], dtype=np.float64)))
        else:
            raise ValueError(f"contacts[{i}]: expected (link, xyz|None), got {c!r}")
    return out


def steering_schedule(
    processor: DexterProcessor, contacts: Sequence[tuple[str, np.ndarray | None]], centre
) -> list[int]:
    """Token ids forced at the start of the answer; FREE marks slots the model samples. An
    actions-first answer writes its action block before the contacts: the model writes it
    freely, and the steered contacts open the contact block after it."""
    gt = processor.grasp_tokenizer
    ids = processor.ids
    schedule = [ids.contact_start]
    if gt.actions_first:
        schedule = [ids.action_start] + [FREE] * gt.action_dim + [ids.action_end] + schedule
    centred = processor.centre_contacts(contacts, centre)
    seen: set[str] = set()
    for i, (link, xyz) in enumerate(centred):
        if link not in processor.spec.links:
            raise ValueError(f"contacts[{i}]: unknown hand link {link!r}")
        if link in seen:
            raise ValueError(f"contacts[{i}]: link {link!r} given twice")
        seen.add(link)
        schedule.append(ids.links[processor.spec.links.index(link)])
        if xyz is None:
            schedule += [FREE] * ids.after_link
        else:
            lo, hi = gt.stats.contact_min, gt.stats.contact_max
            outside = (xyz < lo) | (xyz > hi)
            if outside.any():
                ax = int(np.argmax(outside))
                raise ValueError(
                    f"contacts[{i}] ({link}): position {np.round(xyz + centre, 4).tolist()} "
                    f"(object frame) is outside the model's contact range on "
                    f"{'xyz'[ax]}: [{lo[ax] + centre[ax]:.4f}, {hi[ax] + centre[ax]:.4f}]"
                )
            bins = gt.positions_to_bins(xyz[None], clip=False)[0]
            schedule += [ids.pos_bins[int(b)] for b in bins]
            if ids.patches:
                schedule.append(FREE)
    return schedule


def predict_grasps(
    model: DexterForGraspGeneration,
    processor: DexterProcessor,
    points: Any,
    instruction: str,
    contacts: Sequence[Any] | None = None,
    num_samples: int = 8,
    temperature: float = 1.0,
    top_p: float = 1.0,
    *,
    batch_size: int = 32,
    constrained: bool = True,
    seed: int | None = 0,
    max_new_tokens: int | None = None,
    max_contacts: int | None = None,
    num_threads: int | None = None,
    normals: Any = None,
    action_temperature: float | None = None,
    examples: Sequence[Sequence[int]] | None = None,
    position_temperature: float | None = None,
) -> GraspPrediction:
    """Sample ``num_samples`` grasps for one object cloud ``points`` (P, 3) in the object frame.

    ``temperature=0`` is greedy. ``constrained=False`` samples without the grammar (for
    ablations): rows that fail to parse are then dropped and counted in ``stats``.
    ``max_contacts`` caps the contact section (default: every link at most once).
    ``num_threads``: torch threads while sampling; None picks one thread for a small model on
    CPU (more only spin-wait), 0 leaves torch's setting. ``normals`` (P, 3): the cloud's unit
    normals, for a model that reads them (estimated from the cloud when not given).
    ``action_temperature``: the temperature of the action bins alone (None: ``temperature``;
    0: the most likely bin), so that contacts can be sampled for variety while the pose that
    realises them is decoded precisely; ``position_temperature`` likewise for the contact
    position bins and patches (the link tokens keep ``temperature``). ``examples``: for a model with
    retrieval in context, one retrieved grasp's token ids per sample
    (:meth:`DexterProcessor.example_ids`); each sample is then prompted with its own.
    """
    threads = auto_threads(model) if num_threads is None else num_threads
    kwargs = dict(
        batch_size=batch_size, constrained=constrained, max_new_tokens=max_new_tokens,
        max_contacts=max_contacts, normals=normals, action_temperature=action_temperature,
        position_temperature=position_temperature,
    )  # fmt: skip
    with torch_threads(threads), torch.inference_mode():
        if examples is None:
            return _sample(model, processor, points, instruction, contacts, num_samples,
                           temperature, top_p, seed=seed, **kwargs)  # fmt: skip
        if len(examples) != num_samples:
            raise ValueError(f"examples: {len(examples)} for {num_samples} samples")
        parts = [
            _sample(model, processor, points, instruction, contacts, 1, temperature, top_p,
                    seed=None if seed is None else int(np.random.SeedSequence([seed, j])
                                                       .generate_state(1)[0]),
                    example=list(ex), **kwargs)
            for j, ex in enumerate(examples)
        ]  # fmt: skip
        return concat_predictions(parts)


def _sample(
    model: DexterForGraspGeneration,
    processor: DexterProcessor,
    points: Any,
    instruction: str,
    contacts: Sequence[Any] | None,
    num_samples: int,
    temperature: float,
    top_p: float,
    *,
    batch_size: int,
    constrained: bool,
    seed: int | None,
    max_new_tokens: int | None,
    max_contacts: int | None,
    normals: Any = None,
    action_temperature: float | None = None,
    example: list[int] | None = None,
    position_temperature: float | None = None,
) -> GraspPrediction:
    if num_samples < 1:
        raise ValueError(f"num_samples: must be >= 1, got {num_samples}")
    if temperature < 0:
        raise ValueError(f"temperature: must be >= 0, got {temperature}")
    split = {"action_temperature": action_temperature,
             "position_temperature": position_temperature}  # fmt: skip
    for name, value in split.items():
        if value is not None and value < 0:
            raise ValueError(f"{name}: must be >= 0, got {value}")
        if value is not None and not constrained:
            raise ValueError(f"{name}: needs constrained decoding (the grammar knows which "
                             "tokens are bins)")  # fmt: skip
    per_kind = action_temperature is not None or position_temperature is not None
    t_act = temperature if action_temperature is None else action_temperature
    t_pos = temperature if position_temperature is None else position_temperature
    if not 0 < top_p <= 1:
        raise ValueError(f"top_p: must be in (0, 1], got {top_p}")
    with_contacts = processor.with_contacts
    steer = parse_contacts(contacts)
    if steer and not with_contacts:
        raise ValueError("contacts: this model was trained without contacts (w/o-ER)")
    model.eval()
    device = model.device
    rng = np.random.default_rng(seed)
    gen = torch.Generator(device="cpu")
    gen.manual_seed(int(rng.integers(2**31)))
    pts, centre = processor.prepare_points(points, rng, normals=normals)
    prompt = processor.prompt_ids(instruction, example)
    schedule = steering_schedule(processor, steer, centre) if steer else []
    head = schedule[: schedule.index(FREE)] if FREE in schedule else list(schedule)
    ids = torch.tensor([prompt + head], dtype=torch.long, device=device)
    numeric = {}
    if processor.bin_features:
        sl, va = processor.bin_slots(prompt + head)
        numeric = {"bin_slots": torch.tensor([sl], device=device),
                   "bin_values": torch.tensor([va], device=device)}  # fmt: skip
    out = model(
        input_ids=ids,
        points=torch.from_numpy(pts)[None].to(device),
        use_cache=True,
        logits_to_keep=1,
        **numeric,
    )
    prompt_cache, prompt_logits = out.cache, out.logits[:, -1].float()
    pointer = model.pointer
    prompt_memory = out.pointer_memory
    d = processor.grasp_tokenizer.action_dim
    per_contact = 1 + processor.ids.after_link
    limit = max_new_tokens or (3 + per_contact * len(processor.spec.links) + d + 3)
    top_p_warp = TopPLogitsWarper(top_p) if top_p < 1 else None

    all_ids: list[list[int]] = []
    for start in range(0, num_samples, batch_size):
        b = min(batch_size, num_samples - start)
        cache = copy.deepcopy(prompt_cache)
        cache.batch_repeat_interleave(b)
        logits = prompt_logits.expand(b, -1)
        grammar = GraspGrammar(
            processor.ids,
            logits.shape[-1],
            d,
            b,
            with_contacts=with_contacts,
            max_contacts=max_contacts,
            actions_first=processor.grasp_tokenizer.actions_first,
            device="cpu",
        )
        grammar.force(head)
        tracker = BinSlotTracker(processor, b, prompt + head) if processor.bin_features else None
        pointer_kw = {}
        if pointer is not None:  # the pointer reads the tokens so far; its memory per row
            window = torch.tensor([prompt + head] * b, dtype=torch.long, device=device)
            memory = tuple(m.repeat_interleave(b, dim=0) for m in prompt_memory)
            written = pointer.tracker(window) if pointer.relative else None
        steps: list[torch.Tensor] = []  # (b,) sampled ids per step
        ended = torch.zeros(b, dtype=torch.bool)
        tail: list[int] = []
        for t in range(len(head), limit):
            scores = logits.float().cpu()
            if constrained:
                scores = scores.masked_fill(~grammar.allowed(), float("-inf"))
            if t < len(schedule) and schedule[t] != FREE:
                tok = torch.full((b,), schedule[t], dtype=torch.long)
            elif per_kind:
                st = grammar.state
                temp = torch.full(st.shape, float(temperature))
                temp[st == ACTIONS] = t_act
                temp[(st == AFTER_LINK) | (st == POS1) | (st == POS2) | (st == PATCH)] = t_pos
                tok = _sample_rows(scores, temp, top_p_warp, gen)
            elif temperature == 0:
                tok = scores.argmax(-1)
            else:
                scores = scores / temperature
                if top_p_warp is not None:
                    scores = top_p_warp(None, scores)
                tok = torch.multinomial(scores.softmax(-1), 1, generator=gen)[:, 0]
            steps.append(tok)
            if constrained:
                grammar.step(tok)
                if bool(grammar.rest_forced.all()):
                    # the rest is forced: append it without running the model
                    tail = grammar.forced_rest
                    break
            else:
                ended |= tok == processor.ids.im_end
                if bool(ended.all()):
                    break
            numeric = {}
            if tracker is not None:
                sl, va = tracker.step(tok)
                numeric = {
                    "bin_slots": sl[:, None].to(device),
                    "bin_values": va[:, None].to(device),
                }
            if pointer is not None:
                window = torch.cat([window, tok[:, None].to(device)], dim=1)
                pointer_kw = {"pointer_memory": memory,
                              "pointer_state": pointer.state(window[:, -3:])[:, -1:]}  # fmt: skip
                if pointer.relative:
                    written.step(tok)
                    pointer_kw["pointer_contacts"] = pointer.contacts(window, 1, written)
            logits = model(input_ids=tok[:, None].to(device), cache=cache, use_cache=True,
                           **numeric, **pointer_kw).logits  # fmt: skip
            logits = logits[:, -1]
        sampled = torch.stack(steps, 1).tolist() if steps else [[] for _ in range(b)]
        all_ids += [list(head) + row + tail for row in sampled]
    return _decode(processor, all_ids, centre, [xyz is not None for _, xyz in steer])


def concat_predictions(parts: list[GraspPrediction]) -> GraspPrediction:
    """Predictions of one object (same centre), one after another."""
    stats = {k: sum(p.stats[k] for p in parts) for k in ("sampled", "parsed", "failed_to_parse")}
    return GraspPrediction(
        grasps=Grasp(np.concatenate([p.grasps.qpos for p in parts])),
        actions=np.concatenate([p.actions for p in parts]),
        contacts=[c for p in parts for c in p.contacts],
        token_ids=[t for p in parts for t in p.token_ids],
        centre=parts[0].centre,
        stats=stats,
    )


def _sample_rows(scores: torch.Tensor, temp: torch.Tensor, top_p_warp, gen) -> torch.Tensor:
    """One token per row at that row's temperature (0: the most likely token)."""
    greedy = scores.argmax(-1)
    hot = temp > 0
    if not bool(hot.any()):
        return greedy
    s = scores[hot] / temp[hot, None]
    if top_p_warp is not None:
        s = top_p_warp(None, s)
    out = greedy.clone()
    out[hot] = torch.multinomial(s.softmax(-1), 1, generator=gen)[:, 0]
    return out


def _decode(
    processor: DexterProcessor, answers: list[list[int]], centre, pinned: Sequence[bool] = ()
) -> GraspPrediction:
    """Answers → grasps; ``pinned`` marks the steering contacts whose points the user gave (the
    patch fit pins them)."""
    actions, contacts, kept, failed = [], [], [], 0
    for a in answers:
        a = a[: a.index(processor.ids.im_end) + 1] if processor.ids.im_end in a else a
        try:
            g = processor.decode(a, centre, pinned)
        except ValueError:
            failed += 1
            continue
        actions.append(g.action)
        contacts.append(g.contacts)
        kept.append(a)
    layout = processor.data_layout.name
    if actions:
        act = np.stack(actions)
        # a quantized quaternion is never exactly zero, but guard: Grasp rejects zero norms
        q = act[:, 3:7] if layout != "dexgys28" else None
        if q is not None:
            tiny = np.linalg.norm(q, axis=1) < 1e-6
            act[tiny, 3:7] = [1.0, 0.0, 0.0, 0.0]
        grasps = from_layout(act, layout)
    else:
        act = np.zeros((0, processor.grasp_tokenizer.action_dim))
        grasps = Grasp(np.zeros((0, 29)))
    return GraspPrediction(
        grasps=grasps,
        actions=act,
        contacts=contacts,
        token_ids=kept,
        centre=centre,
        stats={"sampled": len(answers), "parsed": len(kept), "failed_to_parse": failed},
    )
