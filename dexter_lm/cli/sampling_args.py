"""The sampling temperatures of every command that generates (generate, demo, results,
taxonomy, probe): one set of flags, one set of defaults (those of
:class:`~dexter_lm.generation.GenerationOptions`)."""

from __future__ import annotations

import argparse

from dexter_lm.grasp.constants import LINK_TEMPERATURE, NUMERIC_TEMPERATURE, RAW_LINK_TEMPERATURE


def add_temperature_arguments(parser: argparse.ArgumentParser) -> None:
    """``--temperature``, ``--action-temperature`` and ``--position-temperature``."""
    parser.add_argument(
        "--temperature", type=float, default=None,
        help="temperature of the link tokens (which links touch, how many) and of any "
        "numeric token of a refined answer whose own temperature is not set (0: greedy; "
        f"default {RAW_LINK_TEMPERATURE:g} raw, {LINK_TEMPERATURE:g} refined: a contact set "
        "drawn nearer the most likely one holds more often, and the samples of a prompt still "
        "differ)",
    )  # fmt: skip
    parser.add_argument(
        "--action-temperature", type=float, default=NUMERIC_TEMPERATURE,
        help="temperature of the action bins alone (the joints and the palm pose; 0: the most "
        "likely bin, a more precise raw pose for the contacts written; default: --temperature "
        "for grasps that are refined, which start from the sample, and 0 for grasps that are "
        "not, for which the sample is the grasp)",
    )  # fmt: skip
    parser.add_argument(
        "--position-temperature", type=float, default=NUMERIC_TEMPERATURE,
        help="temperature of the contact positions (and contact patches) alone, as for "
        "--action-temperature (the same default)",
    )  # fmt: skip


def temperature_options(args: argparse.Namespace, constrained: bool = True) -> dict:
    """The validated temperatures as :class:`~dexter_lm.generation.GenerationOptions` fields.
    Unconstrained decoding has no bins to tell apart, so it refuses the numeric ones."""
    out = {}
    for name in ("temperature", "action_temperature", "position_temperature"):
        value = getattr(args, name)
        flag = "--" + name.replace("_", "-")
        if value is not None and not value >= 0:  # 0 is greedy decoding; NaN fails too
            raise ValueError(f"{flag}: must be >= 0, got {value}")
        if value is not None and name != "temperature" and not constrained:
            raise ValueError(f"{flag}: needs the grammar (it knows which tokens are bins); "
                             "drop it with --unconstrained")  # fmt: skip
        out[name] = value
    return out
