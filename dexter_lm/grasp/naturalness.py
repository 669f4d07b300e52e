"""Naturalness: a grasp's joint angles against the range a human hand moves in comfortably.

A Shadow Hand pose can be physically valid and still look unlike a human grasp: fingers
splayed wider than a hand spreads, a thumb tip curled past what its joint allows. As
Diffangle-Grasp does for its naturalness term, each joint that has a human counterpart is held
against that counterpart's flexion or abduction limits (degrees; :data:`HUMAN_BOUNDS`):

- fingers (index, middle, ring, little): MCP abduction −15…15°, MCP flexion 0…90°, PIP
  flexion 0…110°, DIP flexion 0…90° — the static constraints of the human hand of Lin, Wu and
  Huang, "Modeling the constraints of human hand motion", Proc. IEEE Workshop on Human Motion
  (2000), pp. 121–126;
- thumb: IP flexion 0…80° and CMC abduction 0…70° — the American Academy of Orthopaedic
  Surgeons' normal ranges of motion ("Joint Motion: Method of Measuring and Recording",
  AAOS, 1965).

Mapped onto the Shadow Hand (joint conventions in :mod:`dexter_lm.hand.templates`): finger
``J3`` is MCP abduction, ``J2`` MCP flexion, ``J1`` PIP, ``J0`` DIP; ``THJ0`` is the thumb's
IP joint (negative flexes, so its flexion is ``-THJ0``) and ``THJ3`` its CMC abduction. The
thumb's rotation and its hub and middle joints, and the little finger's metacarpal, have no
one human joint with a measured range, so they are not scored. The Shadow Hand's own limits
already sit inside most of these ranges: what the score catches is spread past ±15°, a thumb
tip curled past 80°, and any joint a model wrote past the hand's limits.

Per grasp: ``naturalness`` the share of scored joints inside their range (1: all), ``natural``
whether all are, ``excess_deg`` the degrees outside summed over joints. Over a set, the means
of these (and the share of natural grasps) describe it.
"""

from __future__ import annotations

import numpy as np

from dexter_lm.hand.names import JOINTS

# joint → (lower, upper) in degrees of the human motion it stands for, and the sign that turns
# the Shadow joint's angle into that motion
HUMAN_BOUNDS: dict[str, tuple[float, float, float]] = {
    **{f"{f}J3": (-15.0, 15.0, 1.0) for f in ("FF", "MF", "RF", "LF")},  # MCP abduction
    **{f"{f}J2": (0.0, 90.0, 1.0) for f in ("FF", "MF", "RF", "LF")},  # MCP flexion
    **{f"{f}J1": (0.0, 110.0, 1.0) for f in ("FF", "MF", "RF", "LF")},  # PIP flexion
    **{f"{f}J0": (0.0, 90.0, 1.0) for f in ("FF", "MF", "RF", "LF")},  # DIP flexion
    "THJ0": (0.0, 80.0, -1.0),  # thumb IP flexion (THJ0 negative curls the tip)
    "THJ3": (0.0, 70.0, 1.0),  # thumb CMC abduction
}
SCORED = tuple(j for j in JOINTS if j in HUMAN_BOUNDS)
_IDX = np.array([JOINTS.index(j) for j in SCORED])
_LO = np.array([HUMAN_BOUNDS[j][0] for j in SCORED])
_HI = np.array([HUMAN_BOUNDS[j][1] for j in SCORED])
_SIGN = np.array([HUMAN_BOUNDS[j][2] for j in SCORED])
TOLERANCE_DEG = 0.5  # an optimiser's float noise at a bound is not a less natural grasp


def naturalness(joints: np.ndarray) -> dict[str, np.ndarray]:
    """Per grasp of ``joints`` (N, 22) radians: ``naturalness`` (N,) share of scored joints in
    range, ``natural`` (N,) bool, ``excess_deg`` (N,) degrees outside, summed."""
    joints = np.atleast_2d(np.asarray(joints, dtype=np.float64))
    if joints.ndim != 2 or joints.shape[1] != len(JOINTS):
        raise ValueError(f"joints: expected shape (N, {len(JOINTS)}), got {joints.shape}")
    human = np.degrees(joints[:, _IDX]) * _SIGN
    excess = np.clip(_LO - human, 0, None) + np.clip(human - _HI, 0, None)
    inside = excess <= TOLERANCE_DEG
    return {
        "naturalness": inside.mean(axis=1),
        "natural": inside.all(axis=1),
        "excess_deg": np.where(inside, 0.0, excess).sum(axis=1),
    }


def naturalness_summary(joints: np.ndarray) -> dict[str, float]:
    """A set's naturalness: the mean per-grasp share, the share of natural grasps and the
    mean excess (degrees)."""
    per = naturalness(joints)
    if len(per["natural"]) == 0:
        return {"naturalness": float("nan"), "natural_rate": float("nan"),
                "excess_deg": float("nan")}  # fmt: skip
    return {
        "naturalness": float(per["naturalness"].mean()),
        "natural_rate": float(per["natural"].mean()),
        "excess_deg": float(per["excess_deg"].mean()),
    }
