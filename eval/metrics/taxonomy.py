"""Per-grasp metrics of the grasp taxonomy: type fidelity and naturalness.

- ``type_fidelity``: whether the grasp touches the object (links within the contact
  threshold) the way the data engine accepts a grasp of its type
  (:func:`dexter_lm.grasp.taxonomy.type_fidelity`: enough links, one of them expected, the
  palm only where expected), and the share of the type's expected links it touches. The
  type is the grasp's own ``grasp_type`` (the table's column, which ``dexter generate
  --grasp-type`` fills with the type asked for); a grasp without one, or of a type the
  templates do not know, gets no value, so the means count only typed grasps.
  ``summary.md`` reports it per grasp type.
- ``naturalness``: joint angles against the comfortable range of the human hand
  (:mod:`dexter_lm.grasp.naturalness`); the report's means make it a per-set figure too.
"""

from __future__ import annotations

import numpy as np

from dexter_lm.grasp.constants import CONTACT_THRESHOLD
from dexter_lm.grasp.naturalness import naturalness as joint_naturalness
from dexter_lm.grasp.taxonomy import known_grasp_type, type_fidelity
from dexter_lm.hand.names import CONTACT_LINKS
from eval.metrics.registry import GraspContext, register


@register("type_fidelity", "grasp", "contacting links match the grasp type's (1/0) and the "
          "share of its expected links touched")  # fmt: skip
def type_fidelity_metric(ctx: GraspContext) -> dict:
    grasp_type = ctx.verdict.get("grasp_type")
    if not known_grasp_type(grasp_type):
        return {}
    touching = ctx.proximity.distance[0] <= CONTACT_THRESHOLD
    links = [link for link, t in zip(CONTACT_LINKS, touching) if t]
    faithful, recall = type_fidelity(links, grasp_type)
    return {"type_fidelity": float(faithful), "type_link_recall": float(recall)}


@register("naturalness", "grasp", "joint angles within the human hand's flexion and abduction "
          "range: share of joints, all (1/0), degrees outside")  # fmt: skip
def naturalness_metric(ctx: GraspContext) -> dict:
    per = joint_naturalness(np.asarray(ctx.grasp)[None, 7:])
    return {
        "naturalness": float(per["naturalness"][0]),
        "natural": float(per["natural"][0]),
        "natural_excess_deg": float(per["excess_deg"][0]),
    }
