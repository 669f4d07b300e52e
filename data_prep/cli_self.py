"""``dexter prep self``: a model's own holding grasps on training prompts, as training data."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from dexter_lm.io.paths import check_output_dir, model_path, same_path

DESCRIPTION = """Self-training data: sample a trained model raw (no refinement) on a seeded draw
of the dataset's training prompts, judge every sample with the force protocol, and write a copy
of the dataset whose train split also holds each sample that held (its grasp, its contacts
annotated in MuJoCo, its prompt), --repeat times each. Fine-tune the model on it:

  dexter prep self --model MODEL --data DATA --out DATA_SELF
  dexter train --config configs/self_train.yaml --data DATA_SELF --output-dir RUN \\
      train.init_from=MODEL

(configs/self_train.yaml is the shipped model's configuration with a short fine-tuning
schedule; for another model, use its run_config.yaml with a schedule of that kind.)

The model's answers that hold become its targets, so its probability moves onto the answers it
writes that hold (expert iteration); the data engine's grasps stay in the split. Each holding
sample is also paired with a failed one of its prompt, as the token ids the model wrote, in
OUT/preferences, for preference fine-tuning from the same model:

  dexter train --config configs/self_train.yaml --data DATA_SELF --output-dir RUN \\
      train.init_from=MODEL train.preference_weight=1

--gripper-share asks a share of the prompts for a grasp where a parallel gripper would hold
(the row's own grasp converted to a gripper pose, its type's opposing links steered to the
jaws, as `dexter generate --gripper`); such a sample counts as held only when it holds and its
own opposition is where the gripper's is (`dexter taxonomy`'s within), so the pairs also teach
the model to hold where it is asked to.

Only the train split is read and grown; the held-out splits are copied as they are. The
verdicts are kept in --work (default OUT's sibling .OUT.work) so a killed run judges only what
was left; sampling is redone (it is seeded, so it writes the same samples). MODEL: a model
folder, a run, or "default" (the shipped model).
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--model",
        default="default",
        help="model folder, run or checkpoint; 'default': the shipped model",
    )
    parser.add_argument("--data", type=Path, required=True, help="dataset folder to grow")
    parser.add_argument("--out", type=Path, required=True, help="dataset folder to write")
    parser.add_argument("--rows", type=int, default=800, help="training prompts to sample on (800)")
    parser.add_argument("--samples", type=int, default=8, help="raw samples per prompt (8)")
    parser.add_argument(
        "--repeat", type=int, default=2, help="times each holding sample is added to train (2)"
    )
    parser.add_argument("--seed", type=int, default=0, help="the draw of prompts and samples (0)")
    parser.add_argument(
        "--gripper-share", type=float, default=0.0,
        help="share of the prompts asked for a gripper pose's grasp, of the rows whose grasp "
        "converts to one (0)",
    )  # fmt: skip
    parser.add_argument(
        "--workers", type=int, default=2,
        help="processes for sampling (forked: the same samples as one) and judging (2)",
    )  # fmt: skip
    parser.add_argument(
        "--work",
        type=Path,
        default=None,
        help="folder for the verdicts (resumable); default .OUT.work beside OUT",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")  # fmt: skip


def run(args: argparse.Namespace) -> int:
    for name in ("rows", "samples", "repeat", "workers"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name}: must be >= 1, got {getattr(args, name)}")
    if not (args.data / "grasps").is_dir() or not (args.data / "objects").is_dir():
        raise ValueError(f"--data: {str(args.data)!r} is not a dataset folder (grasps/, objects/)")
    if same_path(args.out, args.data):
        raise ValueError("--out: is the --data folder; write the grown dataset elsewhere")
    if not 0.0 <= args.gripper_share <= 1.0:
        raise ValueError(f"--gripper-share: must be in [0, 1], got {args.gripper_share}")
    check_output_dir(args.out, "--out", {"--data": args.data})
    work = args.work or args.out.with_name(f".{args.out.name}.work")
    # torch, MuJoCo and the model only once the arguments are checked
    from data_prep.self_training import self_samples, write_self_dataset
    from dexter_lm.generation import load_model
    from dexter_lm.generation.loading import trained_with_grasp_types

    model, processor, model_dir = load_model(model_path(args.model))
    found = self_samples(model, processor, args.data, work, rows=args.rows,
                         samples=args.samples, seed=args.seed, workers=args.workers,
                         gripper_share=args.gripper_share,
                         type_phrase=trained_with_grasp_types(model_dir),
                         progress=not args.no_progress)  # fmt: skip
    record = {"model": str(model_dir), "rows": args.rows, "samples": args.samples,
              "seed": args.seed, "repeat": args.repeat, "judged": found.judged,
              "held": found.held, "prompts": found.prompts,
              "prompts_with_hold": found.rows_with_hold, "pairs": len(found.pairs)}  # fmt: skip
    if args.gripper_share > 0:
        record["gripper"] = {"share": args.gripper_share, "prompts": found.gripper_prompts,
                             "judged": found.gripper_judged, "held": found.gripper_held,
                             "held_within": found.gripper_within}  # fmt: skip
    size = write_self_dataset(args.data, args.out, found, args.repeat, record)
    s = found.seconds
    print(json.dumps({**record, "train_rows": size,
                      "seconds": {k: round(v, 1) for k, v in s.items()}}, indent=2))  # fmt: skip
    print(
        f"{found.held} of {found.judged} samples held ({100 * found.held / found.judged:.1f} %, "
        f"{found.rows_with_hold} of {found.prompts} prompts); wrote {args.out} "
        f"(train: {size} rows; {len(found.pairs)} judged pairs in preferences/)"
    )
    if found.gripper_judged:
        g = found.gripper_judged
        print(f"gripper prompts: {found.gripper_prompts}; of their {g} samples "
              f"{found.gripper_held} held ({100 * found.gripper_held / g:.1f} %), "
              f"{found.gripper_within} held where the gripper is "
              f"({100 * found.gripper_within / g:.1f} %)")  # fmt: skip
    if not found.pairs:
        # a model whose samples of one prompt are all alike (e.g. nothing sampled but greedy
        # numeric bins) cannot give a held and a failed answer to the same prompt
        print(
            "no prompt had both a held and a failed sample, so there are no pairs for "
            "train.preference_weight (filtered cloning on the held rows still works)"
        )
    return 0
