"""Templated physical / functional instructions and the annotator interface."""

from __future__ import annotations

import string

import numpy as np
import pytest

from data_prep.instructions import (
    FUNCTIONAL,
    GRASP_TYPES,
    PHYSICAL,
    GraspContext,
    Instruction,
    InstructionAnnotator,
    TemplateAnnotator,
    all_templates,
    generate_instructions,
    grasp_type_words,
    link_phrase,
)
from data_prep.instructions.templates import FUNCTIONAL as FUNCTIONAL_TEMPLATES
from data_prep.instructions.templates import PHYSICAL as PHYSICAL_TEMPLATES
from data_prep.objects.procedural import FAMILIES, generate_object
from dexter_lm.hand.names import CONTACT_LINKS

PINCH = ("rh_thdistal", "rh_ffdistal")
WRAP = ("rh_palm", "rh_thmiddle", "rh_ffproximal", "rh_ffmiddle", "rh_mfmiddle", "rh_rfmiddle",
        "rh_lfmiddle")  # fmt: skip
HOOK = ("rh_ffmiddle", "rh_mfmiddle", "rh_rfmiddle")


def _slots(skeleton: str) -> set[str]:
    return {name for _, name, _, _ in string.Formatter().parse(skeleton) if name}


def test_63_distinct_templates_across_levels():
    templates = all_templates()
    assert len(templates) == len(set(templates.values())) == 63
    assert len(PHYSICAL_TEMPLATES) == 37 and len(FUNCTIONAL_TEMPLATES) == 26
    for tid, skeleton in templates.items():
        assert _slots(skeleton) & {"obj", "intent_obj"}, f"{tid} never names the object"


def _random_context(rng: np.random.Generator) -> tuple:
    family = list(FAMILIES)[int(rng.integers(len(FAMILIES)))]
    obj = generate_object(family, 0)
    k = int(rng.integers(0, len(obj.part_names) + 1))
    parts = list(rng.choice(obj.part_names, size=k, replace=False)) if k else []
    links = list(rng.choice(CONTACT_LINKS, size=int(rng.integers(0, 6)), replace=False))
    grasp = list(GRASP_TYPES)[int(rng.integers(len(GRASP_TYPES)))]
    return obj.category, parts, links, grasp


def test_every_template_is_reachable_and_names_the_category():
    rng = np.random.default_rng(0)
    used: set[str] = set()
    for _ in range(400):
        category, parts, links, grasp = _random_context(rng)
        out = generate_instructions(category, parts, links, grasp, rng, n=4)
        assert [i.level for i in out] == [PHYSICAL, FUNCTIONAL, PHYSICAL, FUNCTIONAL]
        assert len({i.text for i in out}) == len(out)
        for ins in out:
            assert category in ins.text.lower(), (ins, category)
            assert "{" not in ins.text and "  " not in ins.text
            assert ins.text[0].isupper() and ins.text[-1] in ".?"
            used.add(ins.template)
    assert used == set(all_templates())


def test_deterministic_with_seeded_generator():
    args = ("knife", ["blade"], list(PINCH), "Tip Pinch")
    a = generate_instructions(*args, np.random.default_rng(11), n=6)
    b = generate_instructions(*args, np.random.default_rng(11), n=6)
    c = generate_instructions(*args, np.random.default_rng(12), n=6)
    assert a == b
    assert a != c


def test_paraphrase_variety_per_grasp_type():
    texts = {
        ins.text
        for seed in range(30)
        for ins in generate_instructions(
            "mug", ["handle"], list(HOOK), "Fixed Hook", np.random.default_rng(seed), n=2
        )
    }
    assert len(texts) == 54  # 60 sentences drawn at these seeds, 54 different


def test_finger_names_come_from_links():
    assert link_phrase("rh_thdistal") == "thumb tip"
    assert link_phrase("rh_ffdistal") == "index fingertip"
    assert link_phrase("rh_mfmiddle") == "middle segment of the middle finger"
    assert link_phrase("rh_palm") == "palm"
    physical = [
        ins.text
        for seed in range(40)
        for ins in generate_instructions(
            "knife", ["blade"], list(PINCH), "Tip Pinch", np.random.default_rng(seed), n=1
        )
    ]
    with_fingers = [t for t in physical if "thumb" in t]
    assert with_fingers and all("index" in t for t in with_fingers)
    assert not any(w in t for t in physical for w in ("middle", "ring", "little", "palm"))
    wrap = " ".join(
        ins.text
        for seed in range(40)
        for ins in generate_instructions(
            "bottle", ["body"], list(WRAP), "Large Diameter", np.random.default_rng(seed), n=1
        )
    )
    assert "palm" in wrap or "whole hand" in wrap


def test_the_issue_example_sentence_is_produced():
    texts = {
        ins.text
        for seed in range(300)
        for ins in generate_instructions(
            "knife", ["blade"], list(PINCH), "Tip Pinch", np.random.default_rng(seed), n=1
        )
    }
    assert any(
        t.startswith("Hand over the knife by pinching the blade between") and "thumb" in t
        for t in texts
    )


def test_functional_intents_follow_the_touched_part():
    blade = [
        ins.text
        for seed in range(60)
        for ins in generate_instructions(
            "knife", ["blade"], list(PINCH), "Tip Pinch", np.random.default_rng(seed), n=2
        )
        if ins.level == FUNCTIONAL
    ]
    assert not any("cut" in t or "slice" in t for t in blade)  # nobody cuts holding the blade
    handle = " ".join(
        ins.text
        for seed in range(60)
        for ins in generate_instructions(
            "hammer", ["handle"], list(WRAP), "Medium Wrap", np.random.default_rng(seed), n=2
        )
        if ins.level == FUNCTIONAL
    )
    assert "nail" in handle


def test_bad_inputs_raise_value_errors():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="rh_foo"):
        generate_instructions("mug", ["handle"], ["rh_foo"], "Hook", rng)
    with pytest.raises(ValueError, match="grasp_type.*'Vulcan'"):
        generate_instructions("mug", ["handle"], list(HOOK), "Vulcan", rng)
    with pytest.raises(ValueError, match="category"):
        generate_instructions("", [], [], "Hook", rng)
    with pytest.raises(ValueError, match="levels"):
        generate_instructions("mug", [], [], "Hook", rng, levels=(3,))


def test_grasp_type_names_are_forgiving():
    assert grasp_type_words("tip_pinch").name == "Tip Pinch"
    assert grasp_type_words("PRISMATIC-2-FINGER").feix_id == 8
    assert grasp_type_words("Hook").name == "Fixed Hook"
    assert len(GRASP_TYPES) == 33


def test_template_annotator_is_an_annotator_and_order_independent():
    ann = TemplateAnnotator(n=2, seed=3)
    assert isinstance(ann, InstructionAnnotator)
    a = GraspContext("mug", ("handle",), HOOK, "Fixed Hook", object_id="mug-00001")
    b = GraspContext("knife", ("blade",), PINCH, "Tip Pinch", object_id="knife-00002")
    first = [ann.annotate(a), ann.annotate(b)]
    second = [ann.annotate(b), ann.annotate(a)][::-1]
    assert first == second
    assert [i.level for i in first[0]] == [PHYSICAL, FUNCTIONAL]
    with pytest.raises(ValueError, match="links"):
        GraspContext("mug", ("handle",), ("rh_nothing",), "Hook")


def test_custom_annotator_plugs_in():
    class Fixed:
        def annotate(self, context: GraspContext) -> list[Instruction]:
            return [Instruction(f"Hold the {context.category}.", PHYSICAL, "custom")]

    assert isinstance(Fixed(), InstructionAnnotator)
    assert Fixed().annotate(GraspContext("ball"))[0].text == "Hold the ball."
