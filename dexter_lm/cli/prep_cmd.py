"""``dexter prep STEP``: the data engine, one step per subcommand."""

from __future__ import annotations

import argparse
import importlib

STEPS: dict[str, tuple[str, str]] = {
    "objects": ("data_prep.cli_objects", "procedural families or a mesh folder → object store"),
    "synth": ("data_prep.cli_synth", "synthesize grasps that pass the force-protocol test"),
    "contacts": ("data_prep.cli_contacts", "annotate per-link contact points in MuJoCo"),
    "build": ("data_prep.cli_build", "grasp tables + objects → HF dataset with splits"),
    "recipe": ("data_prep.cli_recipe", "all of the above from one configs/data_*.yaml"),
    "self": ("data_prep.cli_self", "a model's own holding grasps added to train (fine-tuning)"),
    "gallery": ("data_prep.cli_gallery", "a picture of a grid of procedural objects"),
    "compare": ("data_prep.cli_compare", "synthesis runs side by side: yield per grasp type"),
}

DESCRIPTION = (
    "The data engine. Steps, in order:\n"
    + "\n".join(f"  {name:9s} {help_text}" for name, (_, help_text) in STEPS.items())
    + "\n\nRun `dexter prep STEP --help` for each step's options."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("step", choices=list(STEPS), help="which step to run")
    parser.add_argument("args", nargs=argparse.REMAINDER, help="the step's own options")


def run(args: argparse.Namespace) -> int:
    module = importlib.import_module(STEPS[args.step][0])
    sub = argparse.ArgumentParser(
        prog=f"dexter prep {args.step}",
        description=getattr(module, "DESCRIPTION", STEPS[args.step][1]),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    module.add_arguments(sub)
    return int(module.run(sub.parse_args(args.args)) or 0)
