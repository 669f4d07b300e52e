"""A data recipe: objects → synth → build in one YAML file (``configs/data_*.yaml``).

Each step is the same code as its ``dexter prep`` subcommand, called with the recipe's
values, so a recipe is exactly the sequence of commands it documents; every step resumes.
The summary gives each step's wall time and CPU time (this process and its workers): on a
machine shared with other jobs the CPU time is the figure that carries over.
"""

from __future__ import annotations

import argparse
import resource
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import yaml


@dataclass
class ObjectsStep:
    families: str = "all"
    per_family: int = 3
    points: int = 10000
    seed: int = 0
    fast_coacd: bool = False


@dataclass
class SynthStep:
    types: str = "all"
    attempts: int = 20
    chunks: int = 2
    seed: int = 0
    # faster synthesis (dexter prep synth --fast ...); off: the original engine's grasps
    fast: bool = False
    screen: bool = False
    fallback: bool = False
    audit: bool = False
    pad_alignment: bool = False
    placements: int = 4
    pinch_com_radius: float = 0.0  # m; 0: off (or --fast's radius when fast)
    tuck: bool = False
    pinch_facing: str = ""  # "centre" or "side"; "": centre (or --fast's when fast)
    pinch_clearance: float = 0.0  # m; 0: off (or --fast's clearance when fast)


@dataclass
class BuildStep:
    unseen_objects: float = 0.15
    hold_out: str = ""  # comma-separated object ids; replaces unseen_objects when given
    unseen_families: str = ""  # comma-separated families, held out whole (unseen_family)
    unseen_grasp_types: str = "Tripod,Power Disk"
    val_fraction: float = 0.05
    instructions: int = 2
    num_points: int = 4096
    seed: int = 0


@dataclass
class Recipe:
    name: str = "default"
    workers: int = 2
    objects: ObjectsStep = field(default_factory=ObjectsStep)
    synth: SynthStep = field(default_factory=SynthStep)
    build: BuildStep = field(default_factory=BuildStep)

    def __post_init__(self) -> None:
        _check_types(self, "")
        if self.workers < 1:
            raise ValueError(f"workers: must be >= 1, got {self.workers}")
        for name, cls in (("objects", ObjectsStep), ("synth", SynthStep), ("build", BuildStep)):
            value = getattr(self, name)
            if value is None:
                value = {}
            if isinstance(value, dict):
                known = {f.name for f in fields(cls)}
                unknown = set(value) - known
                if unknown:
                    raise ValueError(
                        f"{name}: unknown keys {sorted(unknown)}; known {sorted(known)}"
                    )
                value = cls(**value)
                _check_types(value, f"{name}.")
                setattr(self, name, value)
            elif not isinstance(value, cls):
                raise ValueError(f"{name}: expected a mapping of its keys, got {value!r}")

    @classmethod
    def load(cls, path: str | Path) -> Recipe:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"recipe not found: {path}")
        try:
            data = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
        except (yaml.YAMLError, UnicodeDecodeError) as err:
            raise ValueError(f"{path}: not a valid YAML recipe ({err})") from None
        if not isinstance(data, dict):
            raise ValueError(f"{path}: a recipe is a mapping of steps")
        unknown = set(data) - {f.name for f in fields(cls)}
        if unknown:
            raise ValueError(f"{path}: unknown keys {sorted(unknown)}")
        try:
            return cls(**data)
        except ValueError as err:
            raise ValueError(f"{path}: {err}") from None


_TYPES = {"int": (int,), "float": (int, float), "str": (str,), "bool": (bool,)}


def _check_types(step: object, prefix: str) -> None:
    """Each plain field of a step holds its annotated type (a YAML ``workers: two`` is named
    here, not met later as a comparison of a string with a number)."""
    for f in fields(step):
        allowed = _TYPES.get(str(f.type))
        value = getattr(step, f.name)
        if allowed is None:
            continue
        ok = isinstance(value, allowed) and (bool in allowed or not isinstance(value, bool))
        if not ok:
            raise ValueError(f"{prefix}{f.name}: expected {f.type}, got {value!r}")


def _call(module_name: str, argv: list[str]) -> None:
    import importlib

    module = importlib.import_module(module_name)
    parser = argparse.ArgumentParser(prog=module_name)
    module.add_arguments(parser)
    code = module.run(parser.parse_args(argv))
    if code:  # the step has printed why; stop here, later steps would read its missing output
        step = module_name.rsplit("_", 1)[-1]
        raise ValueError(f"recipe step {step!r} failed (exit code {code}; its message is above)")


def _cpu_s() -> float:
    """CPU seconds of this process and of its finished workers."""
    total = 0.0
    for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN):
        usage = resource.getrusage(who)
        total += usage.ru_utime + usage.ru_stime
    return total


def synth_flags(s: SynthStep) -> list[str]:
    """The ``dexter prep synth`` options of the step's faster-synthesis keys."""
    names = ("fast", "screen", "fallback", "audit", "pad_alignment", "tuck")
    argv = [f"--{name.replace('_', '-')}" for name in names if getattr(s, name)]
    if s.placements != 4:
        argv += ["--placements", str(s.placements)]
    if s.pinch_com_radius:
        argv += ["--pinch-com-radius", str(s.pinch_com_radius)]
    if s.pinch_facing:
        argv += ["--pinch-facing", s.pinch_facing]
    if s.pinch_clearance:
        argv += ["--pinch-clearance", str(s.pinch_clearance)]
    return argv


def run_recipe(recipe: Recipe, out: str | Path) -> dict:
    out = Path(out)
    o, s, b = recipe.objects, recipe.synth, recipe.build
    times = {}
    c = _cpu_s()
    t = time.perf_counter()
    argv = ["--out", str(out / "objects"), "--per-family", str(o.per_family), "--points",
            str(o.points), "--seed", str(o.seed), "--workers", str(recipe.workers)]  # fmt: skip
    if o.families != "all":
        argv += ["--families", o.families]
    if o.fast_coacd:
        argv.append("--fast-coacd")
    _call("data_prep.cli_objects", argv)
    times["objects_s"] = time.perf_counter() - t
    times["objects_cpu_s"], c = _cpu_s() - c, _cpu_s()
    t = time.perf_counter()
    _call("data_prep.cli_synth", ["--objects", str(out / "objects"), "--out", str(out / "synth"),
                                  "--types", s.types, "--attempts", str(s.attempts), "--chunks",
                                  str(s.chunks), "--seed", str(s.seed), "--workers",
                                  str(recipe.workers), *synth_flags(s)])  # fmt: skip
    times["synth_s"] = time.perf_counter() - t
    times["synth_cpu_s"], c = _cpu_s() - c, _cpu_s()
    t = time.perf_counter()
    _call("data_prep.cli_build", ["--tables", str(out / "synth" / "grasps.parquet"),
                                  "--objects", str(out / "objects"), "--out", str(out / "dataset"),
                                  "--unseen-objects", str(b.unseen_objects),
                                  "--hold-out", b.hold_out,
                                  "--unseen-families", b.unseen_families,
                                  "--unseen-grasp-types", b.unseen_grasp_types,
                                  "--val-fraction", str(b.val_fraction),
                                  "--instructions", str(b.instructions),
                                  "--num-points", str(b.num_points), "--seed", str(b.seed),
                                  "--workers", str(recipe.workers)])  # fmt: skip
    times["build_s"] = time.perf_counter() - t
    times["build_cpu_s"] = _cpu_s() - c
    return {"recipe": asdict(recipe), **times}
