"""The training loop: accelerate for devices and processes, deterministic data, exact resume.

One optimizer step consumes ``train.batch_size`` examples, split over processes and
accumulation micro-steps; which examples is a function of the step alone
(:class:`~dexter_lm.training.data.TrainingStream`), so ``--resume`` needs no sampler state
and continues with the same data and losses as an uninterrupted run. The loss log is JSONL
(``RUN/train_log.jsonl``, one line per logged step); on resume, lines past the checkpoint are
dropped so the log reads as one run.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import resource
import shutil
import time
from pathlib import Path
from typing import Any

import torch
from tqdm.auto import tqdm
from transformers import (
    get_constant_schedule_with_warmup,
    get_cosine_schedule_with_warmup,
    get_linear_schedule_with_warmup,
)

from dexter_lm.io.atomic import atomic_write_text
from dexter_lm.modeling.modeling_dexter import DexterForGraspGeneration, enable_checkpointing
from dexter_lm.modeling.processing_dexter import DexterProcessor
from dexter_lm.training import checkpoint as ckpt
from dexter_lm.training.build import build_model, build_processor
from dexter_lm.training.config import RunConfig
from dexter_lm.training.data import TrainingStream, load_grasps, load_objects
from dexter_lm.training.losses import answer_loss
from dexter_lm.training.preference import (
    PairStream,
    answer_logprobs,
    check_pairs,
    dpo_loss,
    load_pairs,
)

logger = logging.getLogger(__name__)
LOG_NAME = "train_log.jsonl"


def _scheduler(cfg: RunConfig, optimizer: torch.optim.Optimizer):
    o, steps = cfg.optim, cfg.train.steps
    if o.scheduler == "cosine":
        return get_cosine_schedule_with_warmup(optimizer, o.warmup_steps, steps)
    if o.scheduler == "linear":
        return get_linear_schedule_with_warmup(optimizer, o.warmup_steps, steps)
    return get_constant_schedule_with_warmup(optimizer, o.warmup_steps)


def _truncate_log(path: Path, step: int) -> None:
    if not path.exists():
        return
    keep = []
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.strip() and json.loads(line)["step"] <= step:
            keep.append(line)
    atomic_write_text(path, "".join(x + "\n" for x in keep))


def read_log(run_dir: str | Path) -> list[dict[str, Any]]:
    path = Path(run_dir) / LOG_NAME
    if not path.exists():
        return []
    return [json.loads(x) for x in path.read_text(encoding="utf-8").splitlines() if x.strip()]


def peak_memory_mb() -> float:
    if torch.cuda.is_available():
        return torch.cuda.max_memory_allocated() / 2**20
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux


def train(
    cfg: RunConfig,
    data_dir: str | Path,
    output_dir: str | Path,
    *,
    resume: bool = False,
    stop_after: int | None = None,
    progress: bool = True,
    cpu: bool | None = None,
) -> dict[str, Any]:
    """Train (or resume) a run; returns a summary (steps, last loss, throughput, checkpoint).

    ``stop_after``: stop once this many steps are done (time-boxed runs; tests of resume).
    ``cpu``: force CPU (default: CPU unless CUDA is available).
    """
    from accelerate import Accelerator
    from accelerate.utils import set_seed

    if cfg.train.num_threads:
        torch.set_num_threads(cfg.train.num_threads)
    run = Path(output_dir)
    if cpu is None:
        cpu = not torch.cuda.is_available()
    acc = Accelerator(mixed_precision=cfg.train.mixed_precision, cpu=cpu)
    main = acc.is_main_process
    last = ckpt.last_checkpoint(run)
    if resume and last is None:
        raise ValueError(f"--resume: no checkpoint in {run / ckpt.CHECKPOINTS}")
    if not resume and last is not None:
        raise ValueError(
            f"output dir {str(run)!r} already has checkpoints; pass --resume to continue it "
            f"or choose a new --output-dir"
        )

    records = load_grasps(data_dir, cfg.data.split)
    objects = load_objects(data_dir)
    fingerprint = ckpt.data_fingerprint(records.object_ids, records.actions, records.instructions)
    start_step = 0
    if resume:
        state = ckpt.read_training_state(last)
        start_step = int(state["step"])
        _check_same_data(state, fingerprint, len(records), cfg.data.split, data_dir, run)
        processor, model = _load_checkpoint_model(last, cfg)
    elif cfg.train.init_from:
        processor, model = load_init_model(cfg)
        if main:
            processor.save_pretrained(run / "processor")
            cfg.save(run / "run_config.yaml")
        acc.wait_for_everyone()
        set_seed(cfg.train.seed)
    else:
        proc_dir = run / "processor"
        if main:
            build_processor(cfg.model, cfg.data, records, objects).save_pretrained(proc_dir)
            cfg.save(run / "run_config.yaml")
        acc.wait_for_everyone()
        processor = DexterProcessor.from_pretrained(proc_dir)
        set_seed(cfg.train.seed)
        model = build_model(cfg.model, processor)
    if cfg.train.gradient_checkpointing:
        enable_checkpointing(model)
        model.config.use_cache = False
    model.train()
    o = cfg.optim
    optimizer = torch.optim.AdamW(
        model.parameters(), lr=o.lr, betas=tuple(o.betas), eps=o.eps, weight_decay=o.weight_decay
    )
    scheduler = _scheduler(cfg, optimizer)  # not prepared: it must step once per step
    model, optimizer = acc.prepare(model, optimizer)
    if resume:
        sd = last / ckpt.STATE_DIR
        for name, target in (("optimizer.pt", optimizer), ("scheduler.pt", scheduler)):
            try:
                target.load_state_dict(ckpt.load_state(sd / name))
            except (KeyError, TypeError, IndexError) as exc:  # loads, but is not this run's
                raise ValueError(
                    f"checkpoint: {str(sd / name)!r} does not fit this run's "
                    f"model and settings ({type(exc).__name__}: {exc})"
                ) from None
        rng_file = sd / f"rng_state_{acc.process_index}.pt"
        if rng_file.exists():
            ckpt.set_rng_state(ckpt.load_state(rng_file))
    data_info = {"path": str(Path(data_dir).resolve()), "split": cfg.data.split,
                 "rows": len(records), "fingerprint": fingerprint}  # fmt: skip
    stream = TrainingStream(records, objects, processor, cfg.data, cfg.train.seed, train=True)
    pairs, reference = _preference_setup(cfg, data_dir, processor, objects, acc.device)
    log_path = run / LOG_NAME
    if main:
        _truncate_log(log_path, start_step)

    t = cfg.train
    sigma = t.bin_label_sigma
    families = (processor.ids.pos_bins, processor.ids.action_bins)
    end = t.steps if stop_after is None else min(t.steps, int(stop_after))
    bar = tqdm(total=t.steps, initial=start_step, disable=not (progress and main), desc="train")
    tokens_done, t0, loss_value = 0, time.perf_counter(), float("nan")
    saved = last
    for step in range(start_step, end):
        step_loss = torch.zeros((), device=acc.device)
        step_tokens = torch.zeros((), device=acc.device, dtype=torch.long)
        for micro in range(t.grad_accum):
            positions = stream.batch_positions(
                step, t.batch_size, acc.process_index, acc.num_processes, micro, t.grad_accum
            )
            batch = {k: v.to(acc.device) for k, v in stream.batch(positions).items()}
            # with pairs, their loss's backward is the one that syncs the gradients
            sync = micro == t.grad_accum - 1 and pairs is None
            with acc.no_sync(model) if not sync else contextlib.nullcontext():
                with acc.autocast():
                    if sigma > 0:
                        inputs = {k: v for k, v in batch.items() if k != "labels"}
                        logits = model(**inputs).logits
                        loss = answer_loss(logits, batch["labels"], families, sigma)
                    else:
                        loss = model(**batch).loss
                acc.backward(loss / t.grad_accum)
            step_loss += loss.detach() / t.grad_accum
            step_tokens += batch["attention_mask"].sum()
        pref_stats: dict[str, float] = {}
        if pairs is not None:
            pref_stats = _preference_step(acc, model, reference, pairs, t, step)
        grad_norm = None
        if o.grad_clip > 0:
            grad_norm = acc.clip_grad_norm_(model.parameters(), o.grad_clip)
        optimizer.step()
        scheduler.step()
        optimizer.zero_grad(set_to_none=True)
        mean_loss = acc.reduce(step_loss, reduction="mean")
        all_tokens = int(acc.reduce(step_tokens, reduction="sum"))
        tokens_done += all_tokens
        loss_value = float(mean_loss)
        if not math.isfinite(loss_value):
            raise RuntimeError(f"training diverged: loss {loss_value} at step {step + 1}")
        done = step + 1
        bar.update(1)
        bar.set_postfix(loss=f"{loss_value:.4f}")
        if main and (done % t.log_every == 0 or done == t.steps):
            entry = {
                "step": done,
                "loss": loss_value,
                "lr": scheduler.get_last_lr()[0],
                "grad_norm": None if grad_norm is None else float(grad_norm),
                "tokens": all_tokens,
                "elapsed_s": round(time.perf_counter() - t0, 3),
                **pref_stats,
            }
            with log_path.open("a", encoding="utf-8") as f:
                f.write(json.dumps(entry) + "\n")
        if done % t.save_every == 0 or done == t.steps or done == end:
            saved = save_checkpoint(acc, model, processor, optimizer, scheduler, cfg, run, done,
                                    data_info)  # fmt: skip
    bar.close()
    elapsed = time.perf_counter() - t0
    acc.wait_for_everyone()
    with torch.no_grad():  # per-rank fingerprint of the weights: ranks must agree
        checksum = sum(float(p.double().sum()) for p in acc.unwrap_model(model).parameters())
    return {
        "param_checksum": checksum,
        "process_index": acc.process_index,
        "steps_done": end,
        "start_step": start_step,
        "loss": loss_value,
        "tokens_per_s": tokens_done / elapsed if elapsed > 0 else float("nan"),
        "elapsed_s": elapsed,
        "peak_memory_mb": peak_memory_mb(),
        "checkpoint": str(saved) if saved is not None else None,
        "num_processes": acc.num_processes,
    }


def _preference_setup(cfg: RunConfig, data_dir, processor, objects, device):
    """The pair stream and the frozen reference model (``train.init_from``) of a run with
    ``train.preference_weight`` > 0; (None, None) otherwise."""
    if cfg.train.preference_weight <= 0:
        return None, None
    pairs = load_pairs(data_dir)
    check_pairs(pairs, processor, objects, f"the run's model ({cfg.train.init_from})")
    _, reference = load_init_model(cfg)
    reference.requires_grad_(False)
    reference.eval()
    return PairStream(pairs, objects, processor, cfg.train.seed), reference.to(device)


def _preference_step(acc, model, reference, pairs: PairStream, t, step: int) -> dict[str, float]:
    """One step's DPO loss on its pairs, backpropagated (weighted); returns what to log."""
    batch = pairs.batch(step, t.preference_batch, acc.process_index, acc.num_processes)
    batch = {k: v.to(acc.device) for k, v in batch.items()}
    inputs = {k: v for k, v in batch.items() if k != "labels"}
    with torch.no_grad():
        ref = answer_logprobs(reference(**inputs).logits, batch["labels"])
    with acc.autocast():
        policy = answer_logprobs(model(**inputs).logits, batch["labels"])
        loss, stats = dpo_loss(policy, ref, t.preference_beta)
    acc.backward(t.preference_weight * loss)
    value = float(acc.reduce(loss.detach(), reduction="mean"))
    if not math.isfinite(value):
        raise RuntimeError(f"training diverged: preference loss {value} at step {step + 1}")
    return {"preference_loss": value, **stats}


def _check_same_data(
    state: dict, fingerprint: str, rows: int, split: str, data_dir, run: Path
) -> None:
    """Refuse to resume a run on another dataset than the one it was trained on."""
    was = state.get("data")
    if was is None:
        logger.warning("checkpoint predates dataset fingerprints: --data is not checked")
        return
    if was.get("fingerprint") != fingerprint:
        raise ValueError(
            f"--resume: {str(run)!r} was trained on another dataset (split {was.get('split')!r} "
            f"of {was.get('path')!r}: {was.get('rows')} rows, fingerprint "
            f"{was.get('fingerprint')}); --data {str(data_dir)!r} split {split!r} has {rows} "
            f"rows, fingerprint {fingerprint}. Resume with the run's own dataset, or train a "
            "new --output-dir"
        )


def load_init_model(cfg: RunConfig) -> tuple[DexterProcessor, DexterForGraspGeneration]:
    """``train.init_from``'s processor and model, or a ValueError saying why they do not fit
    this run: its model section must be the one the model was trained with (the weights'
    shapes and the tokens' meanings follow from it), and its answers must carry contacts
    exactly when this run's do."""
    import dataclasses

    import yaml

    from dexter_lm.generation.loading import resolve_model_dir
    from dexter_lm.io.paths import model_path

    src = cfg.train.init_from
    try:
        model_dir = resolve_model_dir(model_path(src))
    except ValueError as exc:
        raise ValueError(f"train.init_from: {str(exc).removeprefix('--model: ')}") from None
    saved = model_dir / "run_config.yaml"
    if saved.is_file():
        theirs = (yaml.safe_load(saved.read_text(encoding="utf-8")) or {}).get("model") or {}
        ours = dataclasses.asdict(cfg.model)
        for key in ours:
            if key in theirs and theirs[key] != ours[key] and key != "attn_implementation":
                raise ValueError(
                    f"train.init_from: {str(model_dir)!r} was trained with model.{key}="
                    f"{theirs[key]!r}, this run has {ours[key]!r}; use its run_config.yaml"
                )
    processor = DexterProcessor.from_pretrained(model_dir)
    if processor.with_contacts != cfg.data.with_contacts:
        raise ValueError(
            f"train.init_from: {str(model_dir)!r} was trained with data.with_contacts="
            f"{str(processor.with_contacts).lower()}, this run has "
            f"{str(cfg.data.with_contacts).lower()}"
        )
    model = DexterForGraspGeneration.from_pretrained(
        model_dir, attn_implementation=cfg.model.attn_implementation
    )
    return processor, model


def _load_checkpoint_model(last: Path, cfg: RunConfig):
    """The checkpoint's processor and model, or a ValueError naming what is unreadable."""
    model_dir = last / ckpt.MODEL_DIR
    weights = model_dir / "model.safetensors"
    if not weights.is_file():
        raise ValueError(f"checkpoint: {str(weights)!r} is missing")
    ckpt.check_weights(weights)
    try:
        processor = DexterProcessor.from_pretrained(model_dir)
        model = DexterForGraspGeneration.from_pretrained(
            model_dir, attn_implementation=cfg.model.attn_implementation
        )
    except (OSError, ValueError, KeyError) as exc:  # a truncated config or tokenizer file
        raise ValueError(
            f"checkpoint: cannot load the model in {str(model_dir)!r} ({exc})"
        ) from None
    return processor, model


def save_checkpoint(
    acc, model, processor, optimizer, scheduler, cfg, run: Path, step: int, data: dict | None = None
) -> Path:
    """Every rank writes its RNG state; the main process writes the rest and renames.
    ``data``: the training split's fingerprint, checked on ``--resume``."""
    tmp = ckpt.tmp_dir(run, step)
    try:
        return _save_checkpoint(acc, model, processor, optimizer, scheduler, cfg, run, step, data)
    except BaseException:
        # a failed save (a full disk, Ctrl-C) leaves the previous checkpoint as it was and no
        # half-written one behind
        if acc.is_main_process:
            shutil.rmtree(tmp, ignore_errors=True)
        raise


def _save_checkpoint(acc, model, processor, optimizer, scheduler, cfg, run, step, data) -> Path:
    tmp = ckpt.tmp_dir(run, step)
    if acc.is_main_process:
        if tmp.exists():
            shutil.rmtree(tmp)
        (tmp / ckpt.STATE_DIR).mkdir(parents=True)
        model_dir = tmp / ckpt.MODEL_DIR
        unwrapped = acc.unwrap_model(model)
        unwrapped.save_pretrained(model_dir, safe_serialization=True)
        processor.save_pretrained(model_dir)
        processor.grasp_tokenizer.stats.save(model_dir / "stats.json")
        cfg.save(model_dir / "run_config.yaml")
        sd = tmp / ckpt.STATE_DIR
        ckpt.save_state(optimizer.state_dict(), sd / "optimizer.pt")
        ckpt.save_state(scheduler.state_dict(), sd / "scheduler.pt")
        ckpt.write_json(
            sd / "training_state.json",
            {
                "step": step,
                "samples_seen": step * cfg.train.batch_size,
                "seed": cfg.train.seed,
                "num_processes": acc.num_processes,
                "data": data,
            },
        )
    acc.wait_for_everyone()
    ckpt.save_state(ckpt.rng_state(), tmp / ckpt.STATE_DIR / f"rng_state_{acc.process_index}.pt")
    acc.wait_for_everyone()
    final = ckpt.step_dir(run, step)
    if acc.is_main_process:
        final = ckpt.finalize(run, step, cfg.train.keep_checkpoints)
    acc.wait_for_everyone()
    return final
