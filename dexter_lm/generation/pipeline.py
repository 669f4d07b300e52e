"""The generation pipeline: sample → refine → rank → polish, in one place.

Every caller (``dexter generate``, ``dexter demo``, ``dexter results``, the Python API) goes
through :func:`generate_grasps`, so the rules live here once:

- the model samples ``num_samples × candidates`` grasps (steering contacts forced), every token at
  ``temperature`` (left unset, by whether the answer is refined:
  :meth:`GenerationOptions.link_temperature`) unless the numeric tokens (action bins, contact
  positions) are given their own temperatures (left unset, they are the most likely bins when the
  answer is not refined: :meth:`GenerationOptions.numeric_temperatures`); then, with ``candidates``
  > 1, only the first of each group is decoded so, and the others sample every token at
  ``temperature``, for the ranking to choose among different poses;
- with ``refine``, each is fitted to its contacts on the cloud and, when the object's convex
  pieces are known, settled on the exact geometry;
- with ``candidates`` > 1 (refinement and pieces needed), the best of each group of
  ``candidates`` consecutive samples is kept by the Q1 of its settled contacts;
- an unsteered grasp on a mesh is polished, after the ranking when there is one (polishing
  raises the score the ranking reads, so ranking polished grasps would favour the polished);
  steered grasps are never polished (moving the palm would carry their links off their points).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from dexter_lm.generation.predict import (
    GraspPrediction,
    concat_predictions,
    parse_contacts,
    predict_grasps,
)
from dexter_lm.grasp.constants import (
    LINK_TEMPERATURE,
    NUMERIC_TEMPERATURE,
    RAW_LINK_TEMPERATURE,
    RAW_NUMERIC_TEMPERATURE,
)
from dexter_lm.grasp.grasp import Grasp
from dexter_lm.grasp.opposition import GripperPose, gripper_steering
from dexter_lm.grasp.taxonomy import with_grasp_type
from dexter_lm.hand.contact import HandObjectProximity
from dexter_lm.modeling import DexterForGraspGeneration, DexterProcessor
from dexter_lm.refinement import GraspRefiner, keep_best, refine_prediction

Pieces = list[tuple[np.ndarray, np.ndarray]]


@dataclass
class GraspObject:
    """One object as generation sees it, in its own frame (metres): the surface ``points``
    (P, 3), optionally their unit ``normals`` (estimated when needed and not given) and the
    convex ``pieces`` the simulator collides (without them refinement is the cloud fit only
    and nothing can be ranked)."""

    points: np.ndarray
    normals: np.ndarray | None = None
    pieces: Pieces | None = None
    _proximity: HandObjectProximity | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        self.points = np.asarray(self.points, dtype=np.float64)

    @property
    def proximity(self) -> HandObjectProximity | None:
        """MuJoCo distances between the hand and the pieces, compiled once per object."""
        if self._proximity is None and self.pieces:
            self._proximity = HandObjectProximity(self.pieces)
        return self._proximity


@dataclass(frozen=True)
class GenerationOptions:
    num_samples: int = 8  # grasps returned
    candidates: int = 1  # refined samples per returned grasp, the best kept (needs pieces)
    refine: bool = True
    # every token whose kind has no temperature of its own (None: by whether the answer is
    # refined, see link_temperature)
    temperature: float | None = None
    # the action bins' own temperature (0: the most likely bin; None: ``temperature`` when the
    # answer is refined, RAW_NUMERIC_TEMPERATURE when it is not, see numeric_temperatures)
    action_temperature: float | None = NUMERIC_TEMPERATURE
    position_temperature: float | None = NUMERIC_TEMPERATURE  # the contact positions' own
    top_p: float = 1.0
    seed: int = 0  # sampling and refinement
    batch_size: int = 32
    constrained: bool = True  # grammar-constrained decoding
    num_threads: int | None = None  # sampling threads (None: automatic)
    # with candidates > 1, also return the first candidate of each group refined as a
    # one-sample run would refine it (the like-for-like row beside the ranked one)
    keep_first: bool = False

    def __post_init__(self) -> None:
        if self.num_samples < 1:
            raise ValueError(f"num_samples: must be >= 1, got {self.num_samples}")
        if self.candidates < 1:
            raise ValueError(f"candidates: must be >= 1, got {self.candidates}")
        if self.candidates > 1 and not self.refine:
            raise ValueError("candidates: ranking scores refined grasps; turn refinement on")
        numeric = (self.action_temperature, self.position_temperature)
        if not self.constrained and any(t is not None for t in numeric):
            raise ValueError("action_temperature / position_temperature: only constrained "
                             "decoding knows which tokens are bins; set both to None with "
                             "constrained=False")  # fmt: skip

    def unrefined(self) -> GenerationOptions:
        """The same run without refinement: the model's own grasps, one sample per grasp (no
        ranking), at the numeric temperatures an unrefined answer resolves to."""
        return replace(self, refine=False, candidates=1, keep_first=False)

    def link_temperature(self) -> float:
        """The temperature of the link tokens (and of every token without its own): the one
        given, or, left at None, :data:`~dexter_lm.grasp.constants.LINK_TEMPERATURE` for an
        answer that is refined and :data:`~dexter_lm.grasp.constants.RAW_LINK_TEMPERATURE`
        for one that is not (it is the grasp)."""
        if self.temperature is not None:
            return float(self.temperature)
        return LINK_TEMPERATURE if self.refine else RAW_LINK_TEMPERATURE

    def numeric_temperatures(self) -> dict[str, float | None]:
        """The action and position temperatures this run samples at. One left at None is the
        general ``temperature`` for an answer that is refined (refinement starts from it) and
        :data:`~dexter_lm.grasp.constants.RAW_NUMERIC_TEMPERATURE` (the most likely bins) for
        one that is not (it is the grasp). Unconstrained decoding has no bins: None stays."""
        auto = None if self.refine or not self.constrained else RAW_NUMERIC_TEMPERATURE
        return {
            name: auto if value is None else value
            for name, value in (("action_temperature", self.action_temperature),
                                ("position_temperature", self.position_temperature))
        }  # fmt: skip


@dataclass
class GenerationResult:
    grasps: GraspPrediction  # what the caller asked for: refined, ranked, polished as set
    raw: GraspPrediction  # the model's own samples (every candidate)
    first: GraspPrediction | None = None  # with keep_first: first of each group, refined
    seconds: dict[str, float] = field(default_factory=dict)  # sample, refine

    @property
    def stats(self) -> dict[str, Any]:
        return self.grasps.stats


def _take(pred: GraspPrediction, index) -> GraspPrediction:
    idx = np.arange(len(pred.grasps))[index]
    return replace(
        pred,
        grasps=Grasp(pred.grasps.qpos[idx]),
        actions=pred.actions[idx],
        contacts=[pred.contacts[i] for i in idx],
        token_ids=[pred.token_ids[i] for i in idx],
        raw_grasps=None if pred.raw_grasps is None else Grasp(pred.raw_grasps.qpos[idx]),
    )


def retrieved_examples(
    processor: DexterProcessor, obj: GraspObject, n: int, seed: int, grasp_type: str | None
) -> list[list[int]] | None:
    """For a model with retrieval in context: ``n`` grasps of the training object nearest in
    shape to ``obj`` (of ``grasp_type`` where it has one), drawn with ``seed``, as token ids;
    None for a model without it."""
    index = processor.retrieval
    if index is None:
        return None
    centred = obj.points - processor.object_centre(obj.points)
    k = index.nearest(centred)
    rng = np.random.default_rng([seed, 0x7E7])
    return [processor.example_ids(*index.draw(k, rng, grasp_type)) for _ in range(n)]


def _explored(model, processor, obj, instruction, o, examples, numeric, common):
    """``num_samples`` groups of ``candidates`` samples for the ranking: the first of each group
    at the numeric temperatures (greedy: the model's best pose for its contacts), the others
    with every token at ``temperature``, so that the ranking chooses among different poses and
    not only among different links."""
    n, C = o.num_samples, o.candidates
    ex = (None, None) if examples is None else (examples[:n], examples[n:])
    best = predict_grasps(model, processor, obj.points, instruction, num_samples=n, seed=o.seed,
                          examples=ex[0], **numeric, **common)  # fmt: skip
    wide_seed = int(np.random.SeedSequence([o.seed, 1]).generate_state(1)[0])
    wide = predict_grasps(model, processor, obj.points, instruction, num_samples=n * (C - 1),
                          seed=wide_seed, examples=ex[1], **common)  # fmt: skip
    order = [k for j in range(n) for k in [j] + list(range(n + j * (C - 1), n + (j + 1) * (C - 1)))]
    return _take(concat_predictions([best, wide]), order)


def generate_grasps(
    model: DexterForGraspGeneration,
    processor: DexterProcessor,
    obj: GraspObject,
    instruction: str,
    contacts: Any = None,
    options: GenerationOptions = GenerationOptions(),
    refiner: GraspRefiner | None = None,
    *,
    grasp_type: str | None = None,
    gripper: GripperPose | None = None,
) -> GenerationResult:
    """Grasps of ``obj`` for ``instruction``, steered by ``contacts`` (strings
    ``"link[@x,y,z]"`` or (link, xyz | None) pairs, object frame), as ``options`` say.
    ``refiner`` is reused when given (building one compiles the hand model).

    ``grasp_type`` (a Feix name, :mod:`dexter_lm.grasp.taxonomy`) appends the type's fixed
    sentence to the instruction; ``gripper`` (a parallel-gripper pose in the object frame)
    steers the type's opposing virtual fingers to where its jaws meet the object, before any
    ``contacts`` (:func:`~dexter_lm.grasp.opposition.gripper_steering`)."""
    o = options
    instruction = with_grasp_type(instruction, grasp_type)
    steer = parse_contacts(contacts)
    if gripper is not None:
        steer = gripper_steering(gripper, obj.points, grasp_type) + steer
    C = o.candidates
    if C > 1 and not obj.pieces:
        raise ValueError("candidates: ranking needs the object's convex pieces (a mesh): it "
                         "scores the settled contacts on the exact geometry")  # fmt: skip
    t0 = time.perf_counter()
    examples = retrieved_examples(processor, obj, o.num_samples * C, o.seed, grasp_type)
    common = dict(
        contacts=steer or None, temperature=o.link_temperature(), top_p=o.top_p,
        batch_size=o.batch_size, constrained=o.constrained, num_threads=o.num_threads,
        normals=obj.normals,
    )  # fmt: skip
    numeric = o.numeric_temperatures()
    if C == 1 or all(v is None for v in numeric.values()):
        raw = predict_grasps(model, processor, obj.points, instruction,
                             num_samples=o.num_samples * C, seed=o.seed, examples=examples,
                             **numeric, **common)  # fmt: skip
    else:
        raw = _explored(model, processor, obj, instruction, o, examples, numeric, common)
    seconds = {"sample": time.perf_counter() - t0}
    if not o.refine or len(raw.grasps) == 0:
        return GenerationResult(raw, raw, seconds=seconds)
    refiner = refiner or GraspRefiner()
    t1 = time.perf_counter()
    proximity = obj.proximity
    pred = refine_prediction(
        raw,
        obj.points,
        normals=obj.normals,
        proximity=proximity,
        steered=len(steer),
        refiner=refiner,
        seed=o.seed,
        polish=C == 1,
    )
    first = None
    if C > 1:
        n = len(pred.grasps)
        whole = n - n % C  # unparsed samples (unconstrained decoding) leave a rest
        if whole == 0:
            raise ValueError(f"candidates: only {n} samples parsed, fewer than a group of {C}")
        if whole < n:
            pred = _take(pred, slice(0, whole))
        if o.keep_first:
            first = _take(pred, slice(None, None, C))
            if not steer:
                q, _ = refiner.polish(first.grasps.qpos, proximity)
                first = replace(first, grasps=Grasp(q))
        pred = keep_best(pred, proximity, C, polish_with=None if steer else refiner)
    seconds["refine"] = time.perf_counter() - t1
    return GenerationResult(pred, raw, first, seconds)
