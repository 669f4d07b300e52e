"""Preference fine-tuning (DPO) on judged pairs of a model's own answers."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from data_prep.self_training import judged_pairs
from dexter_lm.generation.predict import predict_grasps
from dexter_lm.training.data import load_objects
from dexter_lm.training.preference import (
    PREFERENCES,
    PairStream,
    answer_logprobs,
    dpo_loss,
    load_pairs,
    token_fingerprint,
)
from dexter_lm.training.synthetic import make_synthetic_dataset, tiny_run_config
from dexter_lm.training.trainer import load_init_model, read_log, train

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_pairs_put_each_holding_sample_beside_a_failed_one_of_its_prompt():
    drawn = [{"object_id": f"o{i}", "instruction": f"grasp {i}"} for i in range(3)]
    at = [0, 0, 0, 1, 1, 2, 2, 2]  # prompt of each sample
    ids = [f"s{j}" for j in range(8)]
    answers = [[j, 99] for j in range(8)]
    # prompt 0: s0 and s2 held, s1 failed; prompt 1: both held (no pair); prompt 2: s5 held
    verdict = {"s0": True, "s1": False, "s2": True, "s3": True, "s4": True, "s5": True}
    pairs = judged_pairs(drawn, at, ids, answers, verdict, "fp")
    assert [(p["chosen_id"], p["rejected_id"]) for p in pairs] == [
        ("s0", "s1"), ("s2", "s1"), ("s5", "s6"),
    ]  # fmt: skip
    assert pairs[2]["chosen"] == [5, 99] and pairs[2]["rejected"] == [6, 99]
    assert pairs[2]["object_id"] == "o2" and pairs[2]["instruction"] == "grasp 2"
    assert {p["fingerprint"] for p in pairs} == {"fp"}


def test_dpo_loss_is_log2_at_the_reference_and_falls_as_the_held_answer_gains():
    ref = torch.tensor([-10.0, -12.0, -11.0, -9.0])  # 2 chosen, then 2 rejected
    loss, stats = dpo_loss(ref.clone(), ref, beta=0.1)
    assert float(loss) == pytest.approx(math.log(2))
    assert stats["preference_margin"] == 0.0
    better = ref + torch.tensor([2.0, 2.0, -1.0, -1.0])
    loss2, stats2 = dpo_loss(better, ref, beta=0.1)
    assert float(loss2) < float(loss) and stats2["preference_accuracy"] == 1.0
    assert stats2["preference_margin"] == pytest.approx(3.0)


@pytest.fixture(scope="module")
def paired(tmp_path_factory):
    """A tiny trained base model, and a copy of its data with pairs of its own sampled answers
    (which of a pair "held" is fixed by the sample order here: the judge is tested with the
    shipped model in test_end_to_end)."""
    root = tmp_path_factory.mktemp("pref")
    data = make_synthetic_dataset(root / "data", 3, 8, 300, seed=3)
    base = tiny_run_config(train__steps=20, train__save_every=20, optim__lr=3e-3)
    train(base, data, root / "base", progress=False)
    cfg = tiny_run_config(train__init_from=str(root / "base"))
    processor, model = load_init_model(cfg)
    objects = load_objects(data)
    drawn, at, answers = [], [], []
    for i, oid in enumerate(sorted(objects.points)):
        drawn.append({"object_id": oid, "instruction": "pick it up"})
        pred = predict_grasps(model, processor, objects.points[oid], "pick it up",
                              num_samples=4, seed=i)  # fmt: skip
        answers += pred.token_ids
        at += [i] * len(pred.token_ids)
    ids = [f"s{j}" for j in range(len(at))]
    verdict = {g: j % 2 == 0 for j, g in enumerate(ids)}
    pairs = judged_pairs(drawn, at, ids, answers, verdict, token_fingerprint(processor))
    assert len(pairs) == 6
    import datasets

    from dexter_lm.dataset.schema import PREFERENCE_FEATURES

    with_pairs = root / "with_pairs"
    shutil.copytree(data, with_pairs)
    datasets.Dataset.from_list(pairs, features=PREFERENCE_FEATURES).save_to_disk(
        str(with_pairs / PREFERENCES)
    )
    return root, data, with_pairs, processor, model


def test_answer_logprobs_sum_the_answer_tokens(paired):
    _, _, with_pairs, processor, model = paired
    stream = PairStream(load_pairs(with_pairs), load_objects(with_pairs), processor, seed=0)
    batch = stream.batch(0, 2)
    assert batch["input_ids"].shape[0] == 4
    inputs = {k: v for k, v in batch.items() if k != "labels"}
    with torch.no_grad():
        logits = model(**inputs).logits
    lp = answer_logprobs(logits, batch["labels"])
    for row in range(4):  # the same sum, token by token
        lab = batch["labels"][row]
        want = 0.0
        for t in range(1, len(lab)):
            if lab[t] != -100:
                want += float(torch.log_softmax(logits[row, t - 1].float(), -1)[lab[t]])
        assert float(lp[row]) == pytest.approx(want, rel=1e-5)
    # each pair is one prompt and cloud: chosen and rejected rows share them
    n = 2
    torch.testing.assert_close(batch["points"][:n], batch["points"][n:])


def test_preference_fine_tuning_starts_at_log2_prefers_the_held_answers_and_resumes(
    tmp_path, paired
):
    root, data, with_pairs, _, _ = paired
    cfg = tiny_run_config(train__steps=6, train__init_from=str(root / "base"),
                          train__preference_weight=1.0, train__preference_beta=0.5,
                          train__preference_batch=4, optim__lr=3e-3)  # fmt: skip
    train(cfg, with_pairs, tmp_path / "a", progress=False)
    log = read_log(tmp_path / "a")
    # at step 1 the policy is the reference: every margin is 0
    assert log[0]["preference_loss"] == pytest.approx(math.log(2), abs=1e-5)
    assert log[0]["preference_margin"] == pytest.approx(0.0, abs=1e-4)
    assert log[-1]["preference_loss"] < log[0]["preference_loss"]
    assert log[-1]["preference_margin"] > 0
    # killed after step 3 and resumed: the same losses as the uninterrupted run
    train(cfg, with_pairs, tmp_path / "b", progress=False, stop_after=3)
    train(cfg, with_pairs, tmp_path / "b", progress=False, resume=True)
    lb = read_log(tmp_path / "b")
    np.testing.assert_allclose([e["preference_loss"] for e in lb],
                               [e["preference_loss"] for e in log], rtol=1e-5)  # fmt: skip
    np.testing.assert_allclose([e["loss"] for e in lb], [e["loss"] for e in log], rtol=1e-5)


def test_preference_fine_tuning_refuses_what_does_not_fit(tmp_path, paired):
    root, data, with_pairs, _, _ = paired
    with pytest.raises(ValueError, match="train.preference_weight: needs train.init_from"):
        tiny_run_config(train__preference_weight=1.0)
    cfg = tiny_run_config(train__steps=2, train__init_from=str(root / "base"),
                          train__preference_weight=1.0)  # fmt: skip
    with pytest.raises(ValueError, match="preferences.* not found"):
        train(cfg, data, tmp_path / "none", progress=False)  # no pairs in this dataset
    # another model's token ids: a fresh model fitted on the same data has other bins' ids
    train(tiny_run_config(train__steps=2, model__num_visual_tokens=4), data, tmp_path / "other",
          progress=False)  # fmt: skip
    other = tiny_run_config(train__steps=2, train__init_from=str(tmp_path / "other"),
                            model__num_visual_tokens=4, train__preference_weight=1.0)  # fmt: skip
    with pytest.raises(ValueError, match="another model's token ids"):
        train(other, with_pairs, tmp_path / "bad", progress=False)
    assert not (tmp_path / "bad" / "checkpoints").exists()


def test_the_fingerprint_is_the_token_meanings(paired):
    root, _, _, processor, _ = paired
    from dexter_lm.modeling.processing_dexter import DexterProcessor

    again = DexterProcessor.from_pretrained(Path(root) / "base" / "checkpoints" / "last"
                                            / "pretrained_model")  # fmt: skip
    assert token_fingerprint(again) == token_fingerprint(processor)
