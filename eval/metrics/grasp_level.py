"""Per-grasp metrics: penetration depth and volume, displacement, Q1, contact distance/count.

All distances come from MuJoCo's collision engine on the same collision geoms the simulator
uses (capsules/boxes of the hand, convex pieces of the object), in metres unless the key says
otherwise.
"""

from __future__ import annotations

import mujoco
import numpy as np
from scipy.spatial import ConvexHull, QhullError

from dexter_lm.grasp.constants import CONTACT_THRESHOLD, Q1_CONTACT_DISTANCE
from dexter_lm.grasp.quality import q1_bench_metric, q1_metric
from dexter_lm.hand.names import CONTACT_LINKS, FINGERS
from eval.metrics.registry import GraspContext, register

VOXEL = 0.005  # Diffangle-Grasp's 0.5 cm voxels
VALID_Q1_MAX_PENETRATION = 0.005  # m: valid-Q1 counts a grasp's Q1 only when it is this shallow


@register("penetration", "grasp", "max hand-into-object depth and hand-hand overlap (mm)")
def penetration(ctx: GraspContext) -> dict:
    return {
        "max_penetration_mm": float(ctx.proximity.max_penetration[0]) * 1e3,
        "self_penetration_mm": float(ctx.proximity.self_penetration[0]) * 1e3,
    }


def _object_hulls(scene) -> list[tuple[np.ndarray, np.ndarray]]:
    hulls = getattr(scene, "_hull_equations", None)
    if hulls is None:
        hulls = []
        for v, _ in scene.pieces:
            try:
                h = ConvexHull(v)
            except QhullError:
                continue
            hulls.append((h.equations[:, :3], h.equations[:, 3]))
        scene._hull_equations = hulls
    return hulls


def _inside_hand(model: mujoco.MjModel, data: mujoco.MjData, geoms, pts: np.ndarray):
    inside = np.zeros(len(pts), dtype=bool)
    for g in geoms:
        local = (pts - data.geom_xpos[g]) @ data.geom_xmat[g].reshape(3, 3)
        size = model.geom_size[g]
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE:
            z = np.clip(local[:, 2], -size[1], size[1])
            seg = local.copy()
            seg[:, 2] -= z
            inside |= np.einsum("ij,ij->i", seg, seg) <= size[0] ** 2
        elif model.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
            inside |= np.all(np.abs(local) <= size[:3], axis=1)
        elif model.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE:
            inside |= np.einsum("ij,ij->i", local, local) <= size[0] ** 2
    return inside


@register("penetration_volume", "grasp", "hand ∩ object volume on a 0.5 cm voxel grid (cm³)")
def penetration_volume(ctx: GraspContext) -> dict:
    prox = ctx.scene.proximity
    m, d = prox.model, prox.data
    d.qpos[:] = ctx.grasp
    mujoco.mj_kinematics(m, d)
    verts = np.concatenate([v for v, _ in ctx.scene.pieces])
    lo, hi = verts.min(0), verts.max(0)
    hand_geoms = [g for g in range(m.ngeom) if prox._geom_role[g] >= 0]
    # only the part of the object's box that some hand geom's bounding sphere reaches
    r = m.geom_rbound[hand_geoms][:, None]
    h_lo = (d.geom_xpos[hand_geoms] - r).min(0)
    h_hi = (d.geom_xpos[hand_geoms] + r).max(0)
    start = lo + np.maximum(np.floor((h_lo - lo) / VOXEL), 0) * VOXEL  # on the object's lattice
    hi = np.minimum(hi, h_hi)
    if np.any(hi <= start):
        return {"penetration_volume_cm3": 0.0}
    axes = [np.arange(a + VOXEL / 2, b, VOXEL) for a, b in zip(start, hi)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    pts = grid[_inside_hand(m, d, hand_geoms, grid)]  # few points: test the hulls on these
    inside_obj = np.zeros(len(pts), dtype=bool)
    for normals, offsets in _object_hulls(ctx.scene):
        inside_obj |= np.all(pts @ normals.T + offsets <= 0, axis=1)
    count = int(inside_obj.sum())
    return {"penetration_volume_cm3": count * (VOXEL * 100) ** 3}


@register("displacement", "grasp", "object motion in simulation (approach and worst load)")
def displacement(ctx: GraspContext) -> dict:
    if ctx.sim is None:
        return {}
    translation, rotation = ctx.sim["approach_motion"]  # of the centre of mass, as the verdict
    dirs = ctx.sim["directions"]
    return {
        "approach_translation_cm": float(translation) * 100,
        "approach_rotation_deg": float(rotation),
        "max_translation_cm": max(r["translation"] for r in dirs) * 100 if dirs else None,
        "max_rotation_deg": max(r["rotation_deg"] for r in dirs) if dirs else None,
    }


@register("q1", "grasp", "Q1 (8-edge cones, contacts within 1 cm), valid-Q1 (0 if pen > 5 mm) "
          "and Q1 in DexGraspBench's convention")  # fmt: skip
def q1(ctx: GraspContext) -> dict:
    res = ctx.proximity
    near = res.distance[0] <= Q1_CONTACT_DISTANCE
    points, normals = res.object_point[0][near], res.normal[0][near]
    # torques about the object's centre of mass, the point the simulator loads: about the
    # mesh's origin, the score would change with where the file put it
    value = q1_metric(points - ctx.scene.object_com0, normals)
    valid = value if res.max_penetration[0] <= VALID_Q1_MAX_PENETRATION else 0.0
    return {"q1": value, "valid_q1": valid, "q1_bench": q1_bench_metric(points, normals)}


@register("contact", "grasp", "mean per-finger minimum distance (mm) and links within 5 mm")
def contact(ctx: GraspContext) -> dict:
    dist = np.minimum(ctx.proximity.distance[0], 0.02)  # beyond the 2 cm margin: capped
    per_finger = []
    for finger in FINGERS:
        idx = [i for i, link in enumerate(CONTACT_LINKS) if link.startswith(f"rh_{finger}")]
        per_finger.append(max(float(np.min(dist[idx])), 0.0))
    return {
        "contact_distance_mm": float(np.mean(per_finger)) * 1e3,
        "contact_count": int(np.sum(ctx.proximity.distance[0] <= CONTACT_THRESHOLD)),
    }
