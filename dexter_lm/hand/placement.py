"""Where the hand starts: palm-facing placements and thumb–finger pinch alignments."""

from __future__ import annotations

import numpy as np

from dexter_lm.grasp.rotation import matrix_to_quat, rotation_about, rotation_taking

PALM_FACE = np.array([-0.008, -0.0111, 0.05])  # on the palm face, away from the thumb base
# (the thumb base stands 1 cm out of the palm face: aiming the palm centre at a convex surface
# puts the thumb base into it)
PINCH_FACINGS = ("centre", "side")  # how a pinch placement turns the palm (pinch_placement)
PALM_NORMAL = np.array([0.0, -1.0, 0.0])  # out of the palm, the side the fingers curl to


def palm_placement(
    point: np.ndarray, normal: np.ndarray, standoff: float, roll: float
) -> tuple[np.ndarray, np.ndarray]:
    """Palm face centre at ``point + standoff·normal``, palm normal along ``-normal``, rolled
    by ``roll`` about it → (translation (3,), quat wxyz (4,))."""
    n = normal / np.linalg.norm(normal)
    rot = rotation_about(-n, roll) @ rotation_taking(PALM_NORMAL, -n)
    translation = point + standoff * n - rot @ PALM_FACE
    return translation, matrix_to_quat(rot)


def roll_aligning(normal: np.ndarray, axis: np.ndarray) -> float | None:
    """The roll for :func:`palm_placement` that lays the palm's x axis (across the palm, the
    axis a power grasp's fingers wrap around) along ``axis`` projected on the tangent plane;
    None where ``axis`` is (nearly) along the normal."""
    n = normal / np.linalg.norm(normal)
    a = axis - (axis @ n) * n
    if np.linalg.norm(a) < 0.3 * np.linalg.norm(axis):
        return None
    a /= np.linalg.norm(a)
    x0 = rotation_taking(PALM_NORMAL, -n) @ np.array([1.0, 0.0, 0.0])
    return float(np.arctan2(np.cross(x0, a) @ -n, x0 @ a))


def pinch_placement(
    p_thumb: np.ndarray,
    p_finger: np.ndarray,
    thumb_tip: np.ndarray,
    finger_tip: np.ndarray,
    centroid: np.ndarray,
    rng: np.random.Generator,
    n_angles: int = 12,
    facing: str = "centre",
) -> tuple[np.ndarray, np.ndarray]:
    """Rigid placement putting the pre-shape's thumb tip → finger tip segment (palm frame) on
    the line through the two surface points, centred on their midpoint. Of ``n_angles``
    rotations about that line, one of the quarter that best meets ``facing`` is drawn:

    - ``"centre"``: the palm faces the object's centroid (a palm facing away would grasp with
      the back of the hand);
    - ``"side"``: the palm is side-on to the centroid (its normal nearly perpendicular to the
      direction to it); facing the centre, the fingers curl round the object and their middle
      phalanges meet it before the tips reach the pinched points.
    """
    if facing not in PINCH_FACINGS:
        raise ValueError(f"facing: one of {', '.join(PINCH_FACINGS)}, got {facing!r}")
    hand_axis = finger_tip - thumb_tip
    obj_axis = p_finger - p_thumb
    base = rotation_taking(
        hand_axis / np.linalg.norm(hand_axis), obj_axis / np.linalg.norm(obj_axis)
    )
    mid_hand = (thumb_tip + finger_tip) / 2
    mid_obj = (p_thumb + p_finger) / 2
    angles = rng.uniform(0, 2 * np.pi) + np.linspace(0, 2 * np.pi, n_angles, endpoint=False)
    to_centre = centroid - mid_obj
    scores, rots = [], []
    for a in angles:
        rot = rotation_about(obj_axis, a) @ base
        scores.append(float((rot @ PALM_NORMAL) @ to_centre))
        rots.append(rot)
    order = np.argsort(scores)[::-1] if facing == "centre" else np.argsort(np.abs(scores))
    rot = rots[int(order[rng.integers(0, max(1, n_angles // 4))])]
    translation = mid_obj - rot @ mid_hand
    return translation, matrix_to_quat(rot)


def opposite_point(
    points: np.ndarray,
    normals: np.ndarray,
    i: int,
    width_range: tuple[float, float],
    rng: np.random.Generator,
    cos_min: float = 0.8,
    lateral_max: float = 0.008,
) -> int | None:
    """Index of a surface point roughly opposite point ``i`` (normals anti-parallel, on the
    line through ``i`` along its inward normal) at a distance within ``width_range``."""
    n = normals[i]
    d = points - points[i]
    along = -(d @ n)  # distance along the inward normal
    lateral = np.linalg.norm(d + np.outer(along, n), axis=1)
    ok = (
        (normals @ n < -cos_min)
        & (lateral < lateral_max)
        & (along > width_range[0])
        & (along < width_range[1])
    )
    idx = np.flatnonzero(ok)
    if len(idx) == 0:
        return None
    return int(rng.choice(idx))
