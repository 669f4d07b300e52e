"""Summary of a grasp table: counts and the physical plausibility figures per object."""

from __future__ import annotations

from collections import Counter

import numpy as np
from tqdm import tqdm

from dexter_lm.geometry.convex_obj import load_convex_pieces
from dexter_lm.grasp.constants import CONTACT_THRESHOLD, PENETRATION_CAP
from dexter_lm.grasp.table import GraspTable
from dexter_lm.hand.contact import HandObjectProximity


def _stats(values: np.ndarray) -> dict:
    return {
        "median": float(np.median(values)),
        "p90": float(np.percentile(values, 90)),
        "max": float(np.max(values)),
    }


def summarize_table(
    table: GraspTable, contact_threshold: float = CONTACT_THRESHOLD, progress: bool = True
) -> dict:
    """Per object: grasp count, fraction with ≥ 2 hand links within ``contact_threshold`` of
    the surface, max hand-into-object penetration (m) and hand self-penetration (m)."""
    per_object: dict[str, dict] = {}
    two_links = np.zeros(len(table), dtype=bool)
    penetration = np.zeros(len(table))
    groups = table.groups()
    for (object_id, path, scale), rows in tqdm(
        groups.items(), desc="inspect", unit="scene", disable=not progress
    ):
        pieces = load_convex_pieces(path, scale)
        result = HandObjectProximity(pieces).query(table.grasps.qpos[rows])
        two_links[rows] = result.links_within(contact_threshold).sum(axis=1) >= 2
        penetration[rows] = result.max_penetration
        entry = per_object.setdefault(
            object_id, {"rows": [], "self_penetration": [], "scales": set()}
        )
        entry["rows"].append(rows)
        entry["self_penetration"].append(result.self_penetration)
        entry["scales"].add(round(scale, 6))
    objects = {}
    for object_id, entry in per_object.items():
        rows = np.concatenate(entry["rows"])
        self_pen = np.concatenate(entry["self_penetration"])
        objects[object_id] = {
            "n": int(len(rows)),
            "scales": sorted(entry["scales"]),
            "frac_two_links_within_5mm": float(two_links[rows].mean()),
            "max_penetration_m": _stats(penetration[rows]),
            "self_penetration_over_1cm": float(np.mean(self_pen > PENETRATION_CAP)),
        }
    return {
        "n": len(table),
        "objects_count": len(objects),
        "sources": dict(Counter(table.source)),
        "grasp_types": dict(Counter(t for t in table.grasp_type if t)),
        "has_pregrasp": table.grasps.pregrasp_qpos is not None,
        "has_squeeze": table.grasps.squeeze_qpos is not None,
        "with_contacts": int(sum(c is not None for c in table.contacts)),
        "with_instruction": int(sum(i is not None for i in table.instruction)),
        "contact_threshold_m": contact_threshold,
        "frac_two_links_within_5mm": float(two_links.mean()),
        "max_penetration_m": _stats(penetration),
        "objects": objects,
    }
