"""``dexter train``: train a DextER model on a dataset on disk (or resume a run)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from dexter_lm.io.paths import check_output_dir
from dexter_lm.training.config import load_config

DESCRIPTION = """Train a DextER grasp model.

  dexter train --config configs/cpu.yaml --data DATA_DIR --output-dir RUN [key=value ...]
  dexter train --output-dir RUN --data DATA_DIR --resume      # continue after a kill

Overrides are section.key=value (sections: model, data, optim, train), e.g. optim.lr=3e-4
train.steps=2000 data.with_contacts=false (the w/o-ER ablation), train.init_from=MODEL (start
from a trained model's weights and processor: fine-tuning, e.g. on `dexter prep self` data with
configs/self_train.yaml; MODEL may be "default"). With --resume and no --config,
the run's own run_config.yaml is used. Checkpoints: RUN/checkpoints/<step>/ and
RUN/checkpoints/last; loss log: RUN/train_log.jsonl. For several processes or GPUs, start it
with `torchrun --nproc_per_node N $(which dexter) train ...` (CPU: gloo) or `accelerate launch
$(which dexter) train ...` with a multi-GPU accelerate config.

DATA_DIR schema: see dexter_lm/training/data.py (grasps/ splits + objects/ point clouds).
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", type=Path, help="run config YAML (configs/*.yaml)")
    parser.add_argument("--data", type=Path, required=True, help="dataset folder (see schema)")
    parser.add_argument("--output-dir", type=Path, required=True, help="run folder")
    parser.add_argument("--resume", action="store_true", help="continue from RUN's last checkpoint")
    parser.add_argument(
        "--stop-after", type=int, default=None, help="stop after this many steps (time boxing)"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="config overrides")


def run(args: argparse.Namespace) -> int:
    config = args.config
    if config is None and args.resume:
        config = args.output_dir / "run_config.yaml"
    if config is not None and not Path(config).is_file():
        raise ValueError(f"--config: {str(config)!r} not found")
    if not args.data.is_dir():
        raise ValueError(f"--data: {str(args.data)!r} is not a dataset folder")
    if args.stop_after is not None and args.stop_after < 1:
        raise ValueError(f"--stop-after: must be >= 1, got {args.stop_after}")
    # a fresh run writes RUN/run_config.yaml (with the overrides applied): never over --config
    written = [] if args.resume else ["run_config.yaml"]
    check_output_dir(
        args.output_dir, "--output-dir", {"--data": args.data, "--config": args.config}, written
    )
    cfg = load_config(config, args.overrides)  # a bad key or value is named here, before torch
    # torch and transformers only once the arguments, the files and the config are checked
    from transformers.utils import logging as hf_logging

    from dexter_lm.training.trainer import train

    hf_logging.set_verbosity_error()
    hf_logging.disable_progress_bar()
    summary = train(
        cfg,
        args.data,
        args.output_dir,
        resume=args.resume,
        stop_after=args.stop_after,
        progress=not args.no_progress,
    )
    print(json.dumps(summary, indent=2))
    return 0
