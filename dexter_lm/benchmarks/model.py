"""Model benchmarks: generation grasps/s against a same-run matmul roofline; training tokens/s
and peak memory. Run ``python -m dexter_lm.benchmarks.model`` (prints one JSON object).

The model is the default architecture (configs/cpu.yaml sizes), untrained, on a synthetic
dataset: speed does not depend on the weights, except through sequence length, so the contact
section is capped at ``max_contacts`` (a trained model writes a handful).
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from transformers.utils import logging as hf_logging

from dexter_lm.generation.predict import predict_grasps
from dexter_lm.training.build import build_model, build_processor
from dexter_lm.training.config import config_from_dict
from dexter_lm.training.data import load_grasps, load_objects
from dexter_lm.training.synthetic import make_synthetic_dataset
from dexter_lm.training.trainer import train


def matmul_roofline(threads: int, n: int = 1024, repeats: int = 10) -> float:
    """Measured fp32 GEMM FLOP/s on ``threads`` threads (the CPU's practical peak)."""
    torch.set_num_threads(threads)
    a, b = torch.randn(n, n), torch.randn(n, n)
    a @ b
    t = time.perf_counter()
    for _ in range(repeats):
        a @ b
    return 2 * n**3 * repeats / (time.perf_counter() - t)


def decode_flops_per_token(model, context: int) -> float:
    """Forward FLOPs of one decoded token: 2 × matmul weights (lm_head included) + attention."""
    cfg = model.config.text_config
    lm = model.language_model
    body = sum(p.numel() for n, p in lm.model.layers.named_parameters() if p.ndim == 2)
    head = lm.get_output_embeddings().weight.numel()
    attention = 4 * cfg.num_hidden_layers * context * cfg.hidden_size
    return 2.0 * (body + head) + attention


def _default_setup(data_dir: Path, overrides: dict[str, Any] | None = None):
    make_synthetic_dataset(data_dir, num_objects=6, grasps_per_object=16, points_per_object=2048)
    cfg = config_from_dict(
        overrides
        or {
            "train": {
                "steps": 6,
                "batch_size": 16,
                "mixed_precision": "no",
                "gradient_checkpointing": False,
                "save_every": 1000,
                "log_every": 1,
            },
            "optim": {"warmup_steps": 1},
        }  # fmt: skip
    )
    records, objects = load_grasps(data_dir), load_objects(data_dir)
    processor = build_processor(cfg.model, cfg.data, records, objects)
    torch.manual_seed(0)
    return cfg, build_model(cfg.model, processor).eval(), processor, objects


def bench_generation(
    threads: int = 2, batch_size: int = 32, num_samples: int = 64, max_contacts: int = 4
) -> dict[str, Any]:
    torch.set_num_threads(threads)
    with tempfile.TemporaryDirectory() as tmp:
        _, model, processor, objects = _default_setup(Path(tmp) / "data")
    cloud = next(iter(objects.points.values())).astype(np.float64)
    kw = dict(batch_size=batch_size, max_contacts=max_contacts, seed=0, num_threads=threads)
    predict_grasps(model, processor, cloud, "pick it up", num_samples=batch_size, **kw)  # warm
    t = time.perf_counter()
    pred = predict_grasps(model, processor, cloud, "pick it up", num_samples=num_samples, **kw)
    seconds = time.perf_counter() - t
    n_prompt = len(processor.prompt_ids("pick it up"))
    answer_len = float(np.mean([len(a) for a in pred.token_ids]))
    ctx = n_prompt + answer_len / 2
    flops = decode_flops_per_token(model, int(ctx)) * answer_len * num_samples
    peak = matmul_roofline(threads)
    return {
        "threads": threads,
        "batch_size": batch_size,
        "num_samples": num_samples,
        "params_M": round(sum(p.numel() for p in model.parameters()) / 1e6, 3),
        "answer_tokens": round(answer_len, 1),
        "prompt_tokens": n_prompt,
        "seconds": round(seconds, 3),
        "grasps_per_s": round(num_samples / seconds, 2),
        "achieved_gflops": round(flops / seconds / 1e9, 2),
        "matmul_roofline_gflops": round(peak / 1e9, 2),
        "roofline_fraction": round(flops / seconds / peak, 4),
        "parsed": pred.stats["parsed"],
    }


def bench_training(threads: int = 2, steps: int = 6, batch_size: int = 16) -> dict[str, Any]:
    torch.set_num_threads(threads)
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp) / "data"
        cfg, _, _, _ = _default_setup(data)
        cfg.train.steps, cfg.train.batch_size = steps, batch_size
        summary = train(cfg, data, Path(tmp) / "run", progress=False)
    return {
        "threads": threads,
        "steps": steps,
        "batch_size": batch_size,
        "tokens_per_s": round(summary["tokens_per_s"], 1),
        "seconds_per_step": round(summary["elapsed_s"] / steps, 3),
        "peak_memory_mb": round(summary["peak_memory_mb"], 1),
    }


def main() -> None:
    hf_logging.set_verbosity_error()
    hf_logging.disable_progress_bar()
    # On a shared machine two threads contend with other jobs (OpenMP spin-waits), so both
    # thread counts are reported, with the load average they ran under.
    out = {
        "load_average_1min": round(os.getloadavg()[0], 2),
        "generation": [bench_generation(threads=t) for t in (1, 2)],
        "training": [bench_training(threads=t) for t in (1, 2)],
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
