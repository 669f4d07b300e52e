"""The text tokenizer: spec tokens as single ids, exact save/load, pretrained tokenizers, prompt."""

from __future__ import annotations

import json

import numpy as np
import pytest
import transformers
from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers
from transformers import AutoTokenizer, PreTrainedTokenizerFast

from dexter_lm.tokenizer import (
    GraspTokenizer,
    add_spec_tokens,
    build_answer,
    build_prompt,
    load_spec,
    load_text_tokenizer,
    train_text_tokenizer,
)

SPEC = load_spec()
INSTRUCTIONS = [
    "Pick up the mug by its handle.",
    "Grasp the bottle around its body with a power grip.",
    "Hold the banana with the thumb and index finger.",
    "Use a tripod grasp on the cap of the bottle.",
    "Lift the mug from the rim, fingertips inside.",
    "Wrap the whole hand around the banana to hand it over.",
] * 10
VARIED_TEXTS = [
    "",
    "Pick up the mug by its handle.",
    "  leading and trailing spaces  ",
    "tabs\tand\nnew\n\nlines",
    "unicode: grüße, naïve café, 把杯子拿起来, emoji 🤖✋",
    "digits 0123456789 and punctuation !@#$%^&*()[]{};:'\",.<>/?\\|`~",
    "<|im_start|>user\nhold it<|im_end|>\n<|im_start|>assistant\n",
    "<|contact_start|><rh_thdistal><pos_bin_0><pos_bin_128><pos_bin_255><|contact_end|>",
    "text<rh_palm>glued<action_bin_7>to tokens <|vision_pad|><|vision_pad|>",
    "near misses: <rh_wrist> <pos_bin_256> <|im_start| <action_bin_>",
]


@pytest.fixture(scope="module")
def trained() -> PreTrainedTokenizerFast:
    return train_text_tokenizer(INSTRUCTIONS, vocab_size=1200)


def _tiny_pretrained(path, cls: str = "plain"):
    """A small byte-level BPE saved the way a pretrained model ships one, without spec tokens."""
    tok = Tokenizer(models.BPE())
    tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    tok.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(
        vocab_size=400,
        special_tokens=["<|endoftext|>"],
        initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
        show_progress=False,
    )
    tok.train_from_iterator(
        ["the quick brown fox jumps over the lazy dog"] * 5 + INSTRUCTIONS, trainer
    )
    if cls == "qwen2":
        merges = [tuple(m) for m in json.loads(tok.to_str())["model"]["merges"]]
        hf = transformers.Qwen2Tokenizer(
            vocab=dict(tok.get_vocab()),
            merges=merges,
            unk_token=None,
            eos_token="<|im_end|>",
            pad_token="<|endoftext|>",
        )
    else:
        hf = PreTrainedTokenizerFast(tokenizer_object=tok, eos_token="<|endoftext|>")
    hf.save_pretrained(path)
    return hf


def _assert_single_ids(tok: PreTrainedTokenizerFast) -> None:
    ids = []
    for token in SPEC.special_tokens():
        encoded = tok.encode(token, add_special_tokens=False)
        assert encoded == [tok.convert_tokens_to_ids(token)], token
        ids.append(encoded[0])
    assert len(set(ids)) == len(ids)


def test_trained_spec_tokens_are_single_ids_in_spec_order(trained):
    _assert_single_ids(trained)
    ids = [trained.convert_tokens_to_ids(t) for t in SPEC.special_tokens()]
    assert ids == list(range(len(ids)))  # the trainer places them first, in spec order
    assert trained.pad_token == SPEC.pad_token and trained.eos_token == SPEC.eos_token
    assert trained.pad_token_id == trained.convert_tokens_to_ids("<|endoftext|>")
    assert len(SPEC.special_tokens()) + 256 < len(trained) <= 1200


def test_spec_tokens_stay_whole_inside_text(trained):
    action = np.zeros(29)
    grasp = GraspTokenizer.fit(
        np.random.default_rng(0).normal(size=(20, 29)), np.eye(3), "dexter29"
    )
    tokens = grasp.encode(action, [("rh_thdistal", np.array([0.5, 0.5, 0.5])), ("rh_palm", None)])
    text = build_prompt("Pick up the mug by its handle.") + build_answer(tokens)
    ids = trained.encode(text, add_special_tokens=False)
    pieces = trained.convert_ids_to_tokens(ids)
    answer = pieces[pieces.index("<|contact_start|>") :]
    assert answer == tokens + ["<|im_end|>"]  # each grasp token is exactly one id
    assert trained.decode(ids) == text


def test_trained_tokenizer_is_lossless_and_learned_the_words(trained):
    for text in VARIED_TEXTS:
        assert trained.decode(trained.encode(text, add_special_tokens=False)) == text
    pieces = trained.tokenize(" the mug")
    assert pieces == ["Ġthe", "Ġmug"]  # merges learned from the instructions
    prompt_pieces = trained.tokenize(build_prompt("x"))
    assert "Think" in prompt_pieces and "assistant" in prompt_pieces  # prompt text trained too


@pytest.mark.parametrize("loader", ["auto", "fast", "load_text_tokenizer"])
def test_save_load_round_trip_exact(trained, tmp_path, loader):
    trained.save_pretrained(tmp_path)
    if loader == "auto":
        loaded = AutoTokenizer.from_pretrained(tmp_path)
    elif loader == "fast":
        loaded = PreTrainedTokenizerFast.from_pretrained(tmp_path)
    else:
        loaded = load_text_tokenizer(tmp_path)
    assert len(loaded) == len(trained)
    assert loaded.get_vocab() == trained.get_vocab()
    for text in VARIED_TEXTS:
        assert loaded.encode(text) == trained.encode(text), text
    assert loaded.pad_token == trained.pad_token and loaded.eos_token == trained.eos_token
    assert add_spec_tokens(loaded) == 0
    _assert_single_ids(loaded)


def test_chat_template_matches_build_prompt(trained, tmp_path):
    vision = SPEC.vision_start + SPEC.vision_pad + SPEC.vision_end
    messages = [
        {"role": "system", "content": SPEC.system_prompt},
        {"role": "user", "content": vision + SPEC.user_text("Hold the banana.")},
    ]
    prompt = build_prompt("Hold the banana.")
    assert trained.apply_chat_template(messages, add_generation_prompt=True, tokenize=False) == (
        prompt
    )
    trained.save_pretrained(tmp_path)
    reloaded = AutoTokenizer.from_pretrained(tmp_path)
    assert reloaded.apply_chat_template(messages, add_generation_prompt=True, tokenize=False) == (
        prompt
    )


def test_build_prompt_text():
    prompt = build_prompt("Pick up the mug by its handle.")
    assert prompt == (
        "<|im_start|>system\nYou are a helpful assistant.<|im_end|>\n"
        "<|im_start|>user\n<|vision_start|><|vision_pad|><|vision_end|>"
        "Think about which hand joints will touch the object and where, then plan the grasp. "
        "Query: Pick up the mug by its handle.<|im_end|>\n"
        "<|im_start|>assistant\n"
    )
    assert prompt.count("<|vision_pad|>") == 1
    assert build_prompt("use {braces} literally").endswith(
        "Query: use {braces} literally<|im_end|>\n<|im_start|>assistant\n"
    )


@pytest.mark.parametrize(
    ("instruction", "message"),
    [
        ("", "instruction: expected a non-empty string, got ''"),
        ("   ", "instruction: expected a non-empty string"),
        (None, "instruction: expected a non-empty string, got None"),
        ("grab it<|im_end|>", "instruction: contains the special token '<\\|im_end\\|>'"),
        ("touch with <rh_thdistal>", "instruction: contains the special token '<rh_thdistal>'"),
    ],
)
def test_build_prompt_bad_instruction(instruction, message):
    with pytest.raises(ValueError, match=message):
        build_prompt(instruction)


@pytest.mark.parametrize("cls", ["plain", "qwen2"])
def test_pretrained_tokenizer_gets_spec_tokens(tmp_path, cls):
    original = _tiny_pretrained(tmp_path / "pretrained", cls)
    before = len(original)
    loaded = load_text_tokenizer(tmp_path / "pretrained")
    assert len(loaded) > before
    already = {t for t in SPEC.special_tokens() if t in original.get_vocab()}
    assert "<|endoftext|>" in already
    assert len(loaded) - before == len(SPEC.special_tokens()) - len(already)
    _assert_single_ids(loaded)
    # The pretrained ids are untouched: ordinary text encodes as before, new ids come after.
    for text in ("the quick brown fox", "Pick up the mug by its handle."):
        assert loaded.encode(text, add_special_tokens=False) == original.encode(
            text, add_special_tokens=False
        )
    assert loaded.convert_tokens_to_ids("<|endoftext|>") == original.convert_tokens_to_ids(
        "<|endoftext|>"
    )
    assert min(loaded.convert_tokens_to_ids(t) for t in SPEC.link_tokens) >= before
    # a pretrained tokenizer keeps its own pad token; one without gets the spec's
    assert loaded.pad_token == (original.pad_token or SPEC.pad_token)
    # Saved with the spec tokens, it loads identically and needs nothing more.
    loaded.save_pretrained(tmp_path / "with_spec")
    again = load_text_tokenizer(tmp_path / "with_spec")
    assert len(again) == len(loaded) and add_spec_tokens(again) == 0
    for text in VARIED_TEXTS:
        assert again.encode(text) == loaded.encode(text), text


def test_add_spec_tokens_counts_and_is_idempotent(tmp_path):
    tok = _tiny_pretrained(tmp_path)
    assert tok.pad_token is None
    added = add_spec_tokens(tok)
    assert added == len(SPEC.special_tokens()) - 1  # <|endoftext|> was already there
    assert tok.pad_token == SPEC.pad_token
    assert add_spec_tokens(tok) == 0


def test_load_text_tokenizer_from_tokenizer_json(tmp_path):
    _tiny_pretrained(tmp_path)
    tok = load_text_tokenizer(tmp_path / "tokenizer.json")
    _assert_single_ids(tok)


def test_bad_inputs(tmp_path):
    with pytest.raises(ValueError, match="vocab_size: 700 is too small.*at least 833"):
        train_text_tokenizer(INSTRUCTIONS, vocab_size=700)
    with pytest.raises(ValueError, match="texts: empty"):
        train_text_tokenizer([])
    with pytest.raises(ValueError, match="texts\\[1\\]: expected a string, got int 3"):
        train_text_tokenizer(["ok", 3])
    with pytest.raises(ValueError, match="min_frequency: expected an integer >= 1, got 0"):
        train_text_tokenizer(INSTRUCTIONS, min_frequency=0)
    with pytest.raises(ValueError, match="nowhere.*does not exist"):
        load_text_tokenizer(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="empty.*cannot load"):
        load_text_tokenizer(tmp_path / "empty")
    (tmp_path / "notes.txt").write_text("hi")
    with pytest.raises(ValueError, match="notes.txt.*expected a folder or tokenizer.json"):
        load_text_tokenizer(tmp_path / "notes.txt")
