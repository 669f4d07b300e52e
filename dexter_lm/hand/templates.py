"""Grasp-type templates for the Shadow Hand, named by their Feix taxonomy id and name.

A template says how a grasp of that type starts and closes:

- ``open``: the pre-shape (22 joints), from which the hand approaches;
- ``close``: where each finger heads when it closes; closing walks every finger from ``open``
  towards ``close`` until one of its links touches the object (or the finger stalls);
- ``fingers``: the fingers that close (the others hold their pre-shape, out of the way);
- ``contacts``: links expected to touch the object (a candidate must touch at least
  ``min_contacts`` of them);
- ``approach``: ``"palm"`` (palm faces a surface point, power grasps) or ``"pinch"`` (the thumb
  tip and the centroid of the opposing fingertips align with a pair of roughly opposite surface
  points, precision grasps: random placement almost never yields a precision grip).

Joint conventions (OpenAI model): flexion J2/J1/J0 positive curls a finger towards the palm
side (−y of the palm frame); FFJ3/MFJ3 positive spread towards the index side; the thumb
opposes with THJ4 ≈ 1 and THJ3 ≈ 1.1; THJ0 negative curls the thumb tip.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from dexter_lm.hand.names import JOINTS


def _pose(**values: float) -> np.ndarray:
    q = np.zeros(len(JOINTS))
    for name, v in values.items():
        q[JOINTS.index(name)] = v
    return q


def _fingers(j2: float, j1: float, j0: float, fingers=("FF", "MF", "RF", "LF"), **extra) -> dict:
    out = {}
    for f in fingers:
        out[f"{f}J2"], out[f"{f}J1"], out[f"{f}J0"] = j2, j1, j0
    out.update(extra)
    return out


THUMB_OPPOSED = {"THJ4": 1.0, "THJ3": 0.8}  # opposed but open: a wide pinch aperture
SPREAD = {"FFJ3": 0.25, "MFJ3": 0.08, "RFJ3": -0.1, "LFJ3": -0.25}
CURLED_AWAY = ("RF", "LF")


@dataclass(frozen=True)
class GraspTemplate:
    feix_id: int
    name: str
    open: np.ndarray
    close: np.ndarray
    fingers: tuple[str, ...]
    contacts: tuple[str, ...]
    approach: str  # "palm" | "pinch"
    min_contacts: int = 2
    standoff: tuple[float, float] = (0.0, 0.015)  # palm face ↔ surface (palm approach), m
    pinch_fingers: tuple[str, ...] = ()  # fingertips opposing the thumb (pinch approach)
    lateral: bool = False  # thumb presses on the side of the index finger

    def __post_init__(self) -> None:
        if self.approach not in ("palm", "pinch"):
            raise ValueError(f"approach: must be 'palm' or 'pinch', got {self.approach!r}")
        if self.approach == "pinch" and not self.pinch_fingers:
            raise ValueError(f"{self.name}: a pinch template names its pinch_fingers")


def _t(fid, name, open_, close, fingers, contacts, approach, **kw) -> GraspTemplate:
    return GraspTemplate(fid, name, _pose(**open_), _pose(**close), tuple(fingers),
                         tuple(contacts), approach, **kw)  # fmt: skip


ALL = ("ff", "mf", "rf", "lf", "th")
WRAP_LINKS = ("rh_palm", "rh_ffmiddle", "rh_mfmiddle", "rh_rfmiddle", "rh_thdistal")

TEMPLATES: dict[str, GraspTemplate] = {
    t.name: t
    for t in [
        _t(1, "Large Diameter", _fingers(0.1, 0.1, 0.0, THJ4=0.3, THJ3=0.0),
           _fingers(1.5, 1.5, 1.2, THJ4=1.0, THJ3=1.22, THJ1=0.4, THJ0=-0.6),
           ALL, WRAP_LINKS, "palm", min_contacts=3, standoff=(-0.001, 0.002)),
        _t(2, "Small Diameter", _fingers(0.3, 0.3, 0.1, THJ4=0.3, THJ3=0.0),
           _fingers(1.57, 1.57, 1.4, THJ4=1.0, THJ3=1.22, THJ1=0.5, THJ0=-1.0),
           ALL, WRAP_LINKS, "palm", min_contacts=3, standoff=(-0.001, 0.001)),
        _t(3, "Medium Wrap", _fingers(0.2, 0.2, 0.1, THJ4=0.2, THJ3=0.0),
           _fingers(1.5, 1.5, 1.3, THJ4=0.4, THJ3=1.22, THJ1=0.3, THJ0=-0.8),
           ALL, WRAP_LINKS, "palm", min_contacts=3, standoff=(-0.001, 0.002)),
        _t(4, "Adducted Thumb", _fingers(0.2, 0.2, 0.1, THJ4=0.0, THJ3=0.2),
           _fingers(1.5, 1.5, 1.3, THJ4=0.0, THJ3=0.9, THJ1=0.3),
           ALL, ("rh_palm", "rh_ffmiddle", "rh_mfmiddle", "rh_thproximal"), "palm",
           min_contacts=3, standoff=(-0.001, 0.002)),
        _t(6, "Prismatic 4 Finger", _fingers(0.3, 0.1, 0.0, **THUMB_OPPOSED),
           _fingers(1.4, 0.8, 0.6, THJ4=1.0, THJ3=1.22, THJ1=0.2, THJ0=-0.3),
           ALL, ("rh_ffdistal", "rh_mfdistal", "rh_rfdistal", "rh_lfdistal", "rh_thdistal"),
           "pinch", min_contacts=3, pinch_fingers=("ff", "mf", "rf", "lf")),
        _t(7, "Prismatic 3 Finger", _fingers(0.3, 0.1, 0.0, **THUMB_OPPOSED,
                                             **_fingers(1.5, 1.5, 1.5, CURLED_AWAY)),
           _fingers(1.4, 0.8, 0.6, ("FF", "MF", "RF"), THJ4=1.0, THJ3=1.22, THJ1=0.2,
                    THJ0=-0.3, **_fingers(1.5, 1.5, 1.5, ("LF",))),
           ("ff", "mf", "rf", "th"), ("rh_ffdistal", "rh_mfdistal", "rh_rfdistal", "rh_thdistal"),
           "pinch", min_contacts=3, pinch_fingers=("ff", "mf", "rf")),
        _t(8, "Prismatic 2 Finger", _fingers(0.3, 0.1, 0.0, ("FF", "MF"), **THUMB_OPPOSED,
                                             **_fingers(1.5, 1.5, 1.5, CURLED_AWAY)),
           _fingers(1.4, 0.8, 0.6, ("FF", "MF"), THJ4=1.0, THJ3=1.22, THJ1=0.2, THJ0=-0.3,
                    **_fingers(1.5, 1.5, 1.5, CURLED_AWAY)),
           ("ff", "mf", "th"), ("rh_ffdistal", "rh_mfdistal", "rh_thdistal"), "pinch",
           pinch_fingers=("ff", "mf")),
        _t(9, "Palmar Pinch", _fingers(0.4, 0.3, 0.1, ("FF",), **THUMB_OPPOSED,
                                       **_fingers(1.4, 1.4, 1.4, ("MF", "RF", "LF"))),
           _fingers(1.2, 1.0, 0.6, ("FF",), THJ4=1.0, THJ3=1.22, THJ1=0.3, THJ0=-0.4,
                    **_fingers(1.4, 1.4, 1.4, ("MF", "RF", "LF"))),
           ("ff", "th"), ("rh_ffdistal", "rh_thdistal"), "pinch", pinch_fingers=("ff",)),
        _t(11, "Power Sphere", _fingers(0.2, 0.1, 0.0, THJ4=0.6, THJ3=0.2, **SPREAD),
           _fingers(1.4, 1.2, 1.0, THJ4=1.0, THJ3=1.22, THJ1=0.4, THJ0=-0.6, **SPREAD),
           ALL, ("rh_palm", "rh_ffdistal", "rh_mfdistal", "rh_rfdistal", "rh_thdistal"),
           "palm", min_contacts=3, standoff=(-0.001, 0.002)),
        _t(10, "Power Disk", _fingers(0.3, 0.2, 0.0, THJ4=0.6, THJ3=0.2, **SPREAD),
           _fingers(1.3, 1.0, 0.8, THJ4=1.0, THJ3=1.22, THJ1=0.3, THJ0=-0.5, **SPREAD),
           ALL, ("rh_palm", "rh_ffdistal", "rh_mfdistal", "rh_lfdistal", "rh_thdistal"),
           "palm", min_contacts=3, standoff=(-0.001, 0.002)),
        _t(13, "Precision Sphere", _fingers(0.4, 0.2, 0.1, **THUMB_OPPOSED, **SPREAD),
           _fingers(1.3, 1.0, 0.8, THJ4=1.0, THJ3=1.22, THJ1=0.4, THJ0=-0.5, **SPREAD),
           ALL, ("rh_ffdistal", "rh_mfdistal", "rh_rfdistal", "rh_thdistal"), "pinch",
           min_contacts=3, pinch_fingers=("ff", "mf", "rf")),
        _t(14, "Tripod", _fingers(0.4, 0.3, 0.1, ("FF", "MF"), **THUMB_OPPOSED,
                                  **_fingers(1.5, 1.5, 1.5, CURLED_AWAY)),
           _fingers(1.3, 1.0, 0.7, ("FF", "MF"), THJ4=1.0, THJ3=1.22, THJ1=0.3, THJ0=-0.5,
                    **_fingers(1.5, 1.5, 1.5, CURLED_AWAY)),
           ("ff", "mf", "th"), ("rh_ffdistal", "rh_mfdistal", "rh_thdistal"), "pinch",
           min_contacts=3, pinch_fingers=("ff", "mf")),
        _t(24, "Tip Pinch", _fingers(0.5, 0.5, 0.4, ("FF",), **THUMB_OPPOSED,
                                     **_fingers(1.5, 1.5, 1.5, ("MF", "RF", "LF"))),
           _fingers(1.2, 1.2, 1.0, ("FF",), THJ4=1.0, THJ3=1.22, THJ1=0.4, THJ0=-0.8,
                    **_fingers(1.5, 1.5, 1.5, ("MF", "RF", "LF"))),
           ("ff", "th"), ("rh_ffdistal", "rh_thdistal"), "pinch", pinch_fingers=("ff",)),
        _t(22, "Parallel Extension", _fingers(0.6, 0.0, 0.0, **THUMB_OPPOSED),
           _fingers(1.5, 0.1, 0.0, THJ4=1.0, THJ3=1.22, THJ1=0.2, THJ0=-0.2),
           ALL, ("rh_ffdistal", "rh_mfdistal", "rh_rfdistal", "rh_thdistal"), "pinch",
           min_contacts=3, pinch_fingers=("ff", "mf", "rf", "lf")),
        _t(27, "Quadpod", _fingers(0.4, 0.3, 0.1, ("FF", "MF", "RF"), **THUMB_OPPOSED,
                                   **_fingers(1.5, 1.5, 1.5, ("LF",))),
           _fingers(1.3, 1.0, 0.7, ("FF", "MF", "RF"), THJ4=1.0, THJ3=1.22, THJ1=0.3, THJ0=-0.5,
                    **_fingers(1.5, 1.5, 1.5, ("LF",))),
           ("ff", "mf", "rf", "th"), ("rh_ffdistal", "rh_mfdistal", "rh_rfdistal", "rh_thdistal"),
           "pinch", min_contacts=3, pinch_fingers=("ff", "mf", "rf")),
        _t(16, "Lateral", _fingers(1.0, 0.9, 0.6, ("FF",), THJ4=0.2, THJ3=0.3,
                                   **_fingers(1.5, 1.5, 1.3, ("MF", "RF", "LF"))),
           _fingers(1.2, 1.1, 0.8, ("FF",), THJ4=0.2, THJ3=1.0, THJ1=0.3, THJ0=-0.3,
                    **_fingers(1.5, 1.5, 1.3, ("MF", "RF", "LF"))),
           ("th",), ("rh_ffmiddle", "rh_ffdistal", "rh_thdistal"), "pinch",
           pinch_fingers=("ff",), lateral=True),
        _t(15, "Fixed Hook", _fingers(0.2, 0.2, 0.2),
           _fingers(1.57, 1.57, 1.4), ("ff", "mf", "rf", "lf"),
           ("rh_ffmiddle", "rh_mfmiddle", "rh_rfmiddle", "rh_ffdistal", "rh_mfdistal"), "palm",
           min_contacts=3, standoff=(0.005, 0.02)),
        _t(26, "Sphere 4 Finger", _fingers(0.3, 0.2, 0.1, ("FF", "MF", "RF"), THJ4=0.6, THJ3=0.2,
                                           **SPREAD, **_fingers(1.5, 1.5, 1.5, ("LF",))),
           _fingers(1.4, 1.2, 1.0, ("FF", "MF", "RF"), THJ4=1.0, THJ3=1.22, THJ1=0.4,
                    THJ0=-0.6, **SPREAD, **_fingers(1.5, 1.5, 1.5, ("LF",))),
           ("ff", "mf", "rf", "th"), ("rh_palm", "rh_ffdistal", "rh_mfdistal", "rh_thdistal"),
           "palm", min_contacts=3, standoff=(-0.001, 0.002)),
        _t(28, "Sphere 3 Finger", _fingers(0.3, 0.2, 0.1, ("FF", "MF"), THJ4=0.6, THJ3=0.2,
                                           **SPREAD, **_fingers(1.5, 1.5, 1.5, CURLED_AWAY)),
           _fingers(1.4, 1.2, 1.0, ("FF", "MF"), THJ4=1.0, THJ3=1.22, THJ1=0.4, THJ0=-0.6,
                    **SPREAD, **_fingers(1.5, 1.5, 1.5, CURLED_AWAY)),
           ("ff", "mf", "th"), ("rh_palm", "rh_ffdistal", "rh_mfdistal", "rh_thdistal"),
           "palm", min_contacts=3, standoff=(-0.001, 0.002)),
    ]
}  # fmt: skip


def _widen_pinch_preshapes(templates: dict[str, GraspTemplate]) -> None:
    # A pinch approaches with the pads apart by more than the object is wide: the pinch
    # fingers start nearly straight and the thumb barely flexed (apertures of 6–9 cm instead of
    # 1.6–4.8 cm, which left thin objects as the only pinchable ones).
    for t in templates.values():
        if t.approach != "pinch" or t.lateral:
            continue
        for f in t.pinch_fingers:
            for j, v in (("J2", 0.1), ("J1", 0.1), ("J0", 0.0)):
                t.open[JOINTS.index(f"{f.upper()}{j}")] = v
        t.open[JOINTS.index("THJ3")] = 0.4


_widen_pinch_preshapes(TEMPLATES)


# An idle finger (one a template does not close) held curled out of the way bends at its
# knuckle (J2) as well, so its folded phalanges stand several centimetres out of the palm,
# where the object is: a palm approach then cannot bring the palm to the surface. Tucked, the
# knuckle stays straight and the two distal joints fold fully, so the finger lies close along
# the palm instead.
CURLED_MIN_J2 = 1.3  # rad: an idle finger bent this far at the knuckle is held curled away
TUCK = {"J2": 0.0, "J1": 1.57, "J0": 1.57}


def tucked(template: GraspTemplate) -> GraspTemplate:
    """A copy of ``template`` whose idle curled fingers are tucked (:data:`TUCK`) in both its
    pre-shape and its closed pose; the fingers that close, and an idle finger that is not
    curled away (a lateral pinch's index, which the thumb presses on), are unchanged."""
    open_, close = template.open.copy(), template.close.copy()
    for f in ("FF", "MF", "RF", "LF"):
        if f.lower() in template.fingers or open_[JOINTS.index(f"{f}J2")] < CURLED_MIN_J2:
            continue
        for j, v in TUCK.items():
            open_[JOINTS.index(f"{f}{j}")] = close[JOINTS.index(f"{f}{j}")] = v
    return replace(template, open=open_, close=close)


def get_template(name: str) -> GraspTemplate:
    if name not in TEMPLATES:
        raise ValueError(f"unknown grasp type {name!r}; known: {', '.join(TEMPLATES)}")
    return TEMPLATES[name]
