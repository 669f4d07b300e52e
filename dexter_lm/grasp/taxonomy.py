"""Grasp types in prompts and in grasps: the one phrase that names a type, and whether a grasp's
contacts are those of its type.

**The phrase.** A prompt names a Feix grasp type by appending one fixed sentence to the
instruction, ``" Use a Tripod grasp."`` (``an`` before a vowel: ``" Use an Adducted Thumb
grasp."``). Training puts the very same sentence into a share of its prompts
(``data.grasp_type_prompt``) and generation appends it when asked for a type, so a model
trained that way reads the type where it learned it; an instruction without the sentence is a
prompt without a type, as before. Only the types the hand has templates for
(:data:`dexter_lm.hand.templates.TEMPLATES`, the 19 types the data engine synthesises) can be
named: asking for another is an error that lists them.

**Type fidelity.** A grasp of a type is faithful to it when it touches the object the way the
data engine accepted a grasp of that type (``data_prep.synth``): with at least the template's
``min_contacts`` links, at least one of them among the links the template expects
(``GraspTemplate.contacts``), and with the palm only if the template expects it (a precision
grasp never rests on the palm). It is a loose match on purpose: the synthesis closes fingers
until *any* link touches, so its own grasps often touch with neighbouring links (a tripod's
middle link, a curled-away finger's knuckle) and would fail a stricter one. The finer figure
beside it is the share of the expected links touched (``recall``).
"""

from __future__ import annotations

from collections.abc import Iterable

from dexter_lm.hand.templates import TEMPLATES, get_template


def grasp_type_phrase(grasp_type: str) -> str:
    """The sentence that names ``grasp_type`` in a prompt (ValueError for an unknown name)."""
    name = get_template(grasp_type).name
    article = "an" if name[0].lower() in "aeiou" else "a"
    return f"Use {article} {name} grasp."


def with_grasp_type(instruction: str, grasp_type: str | None) -> str:
    """``instruction`` with the type's sentence appended (unchanged for None)."""
    if grasp_type is None:
        return instruction
    phrase = grasp_type_phrase(grasp_type)
    text = instruction.rstrip()
    return f"{text} {phrase}" if text else phrase


def known_grasp_type(grasp_type: str | None) -> bool:
    """Whether ``grasp_type`` can be named in a prompt (one of the 19 templates)."""
    return grasp_type is not None and grasp_type in TEMPLATES


def type_fidelity(links: Iterable[str], grasp_type: str) -> tuple[bool, float]:
    """(faithful, recall) of a grasp touching with ``links`` for ``grasp_type``: faithful as
    the module docstring says; recall the share of the type's expected links it touches."""
    t = get_template(grasp_type)
    touched = set(links)
    expected = set(t.contacts)
    hits = len(touched & expected)
    palm_ok = "rh_palm" not in touched or "rh_palm" in expected
    return len(touched) >= t.min_contacts and hits >= 1 and palm_ok, hits / len(expected)
