"""The ``dexter`` command: one entry point, one subcommand per job.

Subcommand modules are imported only when their subcommand runs, so ``dexter --help`` stays
fast and a job's heavy imports (torch, MuJoCo) are paid only by that job. The CLI is the
application layer: it may reach into ``eval`` and ``data_prep``; the library ``dexter_lm``
itself does not.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import traceback

from dexter_lm.cli.errors import CliError, user_message

__all__ = ["COMMANDS", "CliError", "build_parser", "main"]

# name → (module with ``add_arguments(parser)`` and ``run(args) -> int``, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("dexter_lm.cli.demo_cmd", "the whole system on unseen objects, with a report"),
    "import": ("dexter_lm.cli.import_cmd", "import a public grasp dataset into a grasp table"),
    "export": ("dexter_lm.cli.export_cmd", "write a grasp table in DexGraspBench's layout"),
    "inspect": ("dexter_lm.cli.inspect_cmd", "summarise a grasp table (contacts, penetration)"),
    "prep": ("dexter_lm.cli.prep_cmd", "data engine: objects, synth, contacts, build"),
    "train": ("dexter_lm.cli.train_cmd", "train a DextER grasp model (or --resume a run)"),
    "generate": ("dexter_lm.cli.generate_cmd", "generate grasps for an object + instruction"),
    "convert": ("dexter_lm.cli.convert_cmd", "dexterous grasps to parallel-gripper poses"),
    "taxonomy": ("dexter_lm.cli.taxonomy_cmd", "measure generation from gripper poses and types"),
    "eval": ("eval.cli", "evaluate grasps in MuJoCo simulation"),
    "bench": ("dexter_lm.cli.bench_cmd", "run every benchmark, print one JSON object"),
    "probe": ("dexter_lm.cli.probe_cmd", "measure a model quickly on fixed rows (minutes)"),
    "results": ("dexter_lm.cli.results_cmd", "regenerate the results tables (docs/results.md)"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dexter",
        description="dexter-lm: language- and contact-steerable dexterous grasps for the "
        "Shadow Hand. Run `dexter COMMAND --help` for each command.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(_module=module)
        # arguments are added lazily in main() for the chosen command only
    return parser


def main(argv: list[str] | None = None) -> int:
    # MuJoCo picks its GL backend when first imported: offscreen EGL unless the user chose
    os.environ.setdefault("MUJOCO_GL", "egl")
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    if argv and argv[0] in COMMANDS:
        module = importlib.import_module(COMMANDS[argv[0]][0])
        sub = argparse.ArgumentParser(
            prog=f"dexter {argv[0]}",
            description=getattr(module, "DESCRIPTION", COMMANDS[argv[0]][1]),
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        module.add_arguments(sub)
        args = sub.parse_args(argv[1:])
        return _run(argv[0], module, args)
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    return 0


def _run(command: str, module, args: argparse.Namespace) -> int:
    """Run a command: its own failures (bad input, a full disk) are one line naming the file
    or option and exit code 2; anything else is a bug, printed with its traceback, exit 1
    (see :mod:`dexter_lm.cli.errors`)."""
    try:
        return int(module.run(args) or 0)
    except KeyboardInterrupt:
        print(f"dexter {command}: interrupted", file=sys.stderr)
        return 130
    except Exception as err:
        message = user_message(err)
        if message is None:
            traceback.print_exc()
            print(f"dexter {command}: internal error: {type(err).__name__}: {err} (a bug: "
                  "please report it with the traceback above)", file=sys.stderr)  # fmt: skip
            return 1
        print(f"dexter {command}: error: {message}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
