"""Preference fine-tuning on judged pairs of a model's own answers (DPO).

Filtered behaviour cloning (self-training on the answers that held) shows a model what to
write, never what not to: most of its own samples fail, and that signal is thrown away. Direct
Preference Optimization (Rafailov et al. 2023, arXiv 2305.18290) uses both halves of a judged
pair of answers to one prompt: with the sequence log-probabilities ``log p(y | x)`` of the
policy and of a frozen reference (the model the pairs were sampled from), the loss is

    -log sigmoid(beta * [(log p(y_w) - log p_ref(y_w)) - (log p(y_l) - log p_ref(y_l))])

for the answer that held (``y_w``) and the one that did not (``y_l``). It raises the held
answer's probability relative to the failed one's, measured against where the reference put
them, so the model moves its mass off the contact sets and poses the simulator rejects
without being pulled far from the reference (``beta`` sets how far). It is added to the
answer loss (``train.preference_weight``), which keeps the model writing well-formed answers.

The pairs live in the dataset folder (``preferences/``, :data:`PREFERENCE_FEATURES`), written
by ``dexter prep self``, as the sampling model's token ids: they mean something only under
that model's processor, so training checks its :func:`token_fingerprint` and starts from that
model (``train.init_from``), which is also the reference.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from dexter_lm.modeling.processing_dexter import DexterProcessor
from dexter_lm.training.data import ObjectClouds
from dexter_lm.training.losses import IGNORE_INDEX

PREFERENCES = "preferences"  # the pairs' folder inside a dataset folder


def token_fingerprint(processor: DexterProcessor) -> str:
    """A short hash of what a processor's token ids mean: its settings, its text vocabulary,
    its bins' ranges and its link patches. Equal for a model and its reloaded copy."""
    what = {
        "processor": processor.to_dict(),
        "grasp": processor.grasp_tokenizer.to_dict(),
        "vocab": sorted(processor.tokenizer.get_vocab().items()),
        "patches": None if processor.patches is None else processor.patches.to_dict(),
    }
    text = json.dumps(what, sort_keys=True, default=str)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


@dataclass
class PreferencePairs:
    """Judged answer pairs: per pair the object, the prompt, and both answers' token ids."""

    object_ids: list[str]
    instructions: list[str]
    chosen: list[list[int]]
    rejected: list[list[int]]
    fingerprint: str

    def __len__(self) -> int:
        return len(self.object_ids)


def load_pairs(data_dir: str | Path) -> PreferencePairs:
    """``data_dir/preferences``, or a ValueError saying what is missing or inconsistent."""
    import datasets

    path = Path(data_dir) / PREFERENCES
    if not path.is_dir():
        raise ValueError(
            f"train.preference_weight: {str(path)!r} not found; a dataset written by "
            "`dexter prep self` holds the judged pairs of its model's own answers"
        )
    ds = datasets.load_from_disk(str(path))
    need = {"object_id", "instruction", "chosen", "rejected", "fingerprint"}
    missing = sorted(need - set(ds.column_names))
    if missing:
        raise ValueError(f"{path}: missing column {missing[0]!r}; has {ds.column_names}")
    if len(ds) == 0:
        raise ValueError(f"{path}: no pairs")
    prints = sorted(set(ds["fingerprint"]))
    if len(prints) != 1:
        raise ValueError(f"{path}: pairs of {len(prints)} models' token ids; one model's only")
    return PreferencePairs(
        list(ds["object_id"]),
        list(ds["instruction"]),
        [list(map(int, x)) for x in ds["chosen"]],
        [list(map(int, x)) for x in ds["rejected"]],
        prints[0],
    )


def check_pairs(
    pairs: PreferencePairs, processor: DexterProcessor, objects: ObjectClouds, source: str
) -> None:
    """The pairs fit this run: written in ``processor``'s token ids, of known objects, and
    ending their turn (a truncated answer is not a judged one)."""
    mine = token_fingerprint(processor)
    if pairs.fingerprint != mine:
        raise ValueError(
            f"train.preference_weight: the pairs are another model's token ids (fingerprint "
            f"{pairs.fingerprint}, {source} has {mine}); start from the model that "
            "`dexter prep self` sampled them from (train.init_from)"
        )
    missing = sorted(set(pairs.object_ids) - set(objects.points))
    if missing:
        raise ValueError(f"preferences: pairs refer to object {missing[0]!r}, not in objects/")
    end = processor.ids.im_end
    for i, (c, r) in enumerate(zip(pairs.chosen, pairs.rejected)):
        if not c or not r or c[-1] != end or r[-1] != end:
            raise ValueError(f"preferences: pair {i} has an answer that does not end its turn")


class PairStream:
    """Deterministic pair batches: which pairs and which point sample are a function of
    (seed, step, rank) alone, so a resumed run sees the pairs an uninterrupted one would."""

    def __init__(self, pairs: PreferencePairs, objects: ObjectClouds,
                 processor: DexterProcessor, seed: int) -> None:  # fmt: skip
        if processor.retrieval is not None:
            raise ValueError("train.preference_weight: a model with retrieval in its prompt "
                             "is not supported (the pairs carry no retrieved example)")  # fmt: skip
        self.pairs = pairs
        self.objects = objects
        self.processor = processor
        self.seed = int(seed)

    def batch(self, step: int, size: int, rank: int = 0, world: int = 1) -> dict[str, torch.Tensor]:
        """``size`` pairs (this rank's share of a step's pairs) as one batch of 2 × size rows:
        the chosen answers first, then the rejected ones in the same order."""
        if size % world:
            raise ValueError(f"train.preference_batch: {size} is not divisible by {world} "
                             "processes")  # fmt: skip
        n = len(self.pairs)
        order = np.random.default_rng([self.seed, 2, int(step)]).integers(n, size=size)
        mine = order[rank * (size // world) : (rank + 1) * (size // world)]
        p = self.processor
        chosen, rejected = [], []
        for j, i in enumerate(mine):
            oid = self.pairs.object_ids[i]
            rng = np.random.default_rng([self.seed, 3, int(step), rank, j])
            pts, centre = p.prepare_points(self.objects.points[oid], rng,
                                           self.objects.centres[oid],
                                           self.objects.normals.get(oid))  # fmt: skip
            prompt = p.prompt_ids(self.pairs.instructions[i])
            for out, answer in ((chosen, self.pairs.chosen[i]), (rejected, self.pairs.rejected[i])):
                out.append({"input_ids": prompt + list(answer),
                            "labels": [IGNORE_INDEX] * len(prompt) + list(answer),
                            "points": pts, "centre": centre})  # fmt: skip
        return p.collate(chosen + rejected)


def answer_logprobs(logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """(B,) each row's summed log-probability of its answer tokens (``labels`` != -100);
    ``logits[:, t]`` predicts ``labels[:, t + 1]``."""
    logp = F.log_softmax(logits[:, :-1].float(), dim=-1)
    target = labels[:, 1:].to(logp.device)
    keep = target != IGNORE_INDEX
    picked = logp.gather(2, target.clamp_min(0)[..., None])[..., 0]
    return (picked * keep).sum(dim=1)


def dpo_loss(policy: torch.Tensor, reference: torch.Tensor, beta: float
             ) -> tuple[torch.Tensor, dict[str, float]]:  # fmt: skip
    """DPO loss of 2 × P answer log-probabilities (chosen first, then rejected, as
    :meth:`PairStream.batch` orders them), and what to log: the share of pairs whose held
    answer the policy prefers more than the reference did, and the mean margin."""
    n = policy.shape[0] // 2
    margin = (policy[:n] - reference[:n]) - (policy[n:] - reference[n:])
    loss = -F.logsigmoid(beta * margin).mean()
    stats = {"preference_accuracy": float((margin > 0).float().mean()),
             "preference_margin": float(margin.detach().mean())}  # fmt: skip
    return loss, stats
