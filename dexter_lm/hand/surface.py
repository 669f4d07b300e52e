"""Per-link surface points sampled from the hand's collision geoms (capsules and boxes).

Used for Chamfer distance between hands, penetration and contact losses. Sampling is
area-weighted over each geom's surface with a fixed seed, so the same points come back in
every run; points live in their link's frame and move with :class:`HandKinematics`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np
import torch
import trimesh

from dexter_lm.grasp.rotation import quat_to_matrix
from dexter_lm.hand.kinematics import HandKinematics
from dexter_lm.hand.model import ShadowHand
from dexter_lm.hand.names import CONTACT_LINKS, check_link


def _geom_mesh(model: mujoco.MjModel, g: int) -> trimesh.Trimesh:
    size = model.geom_size[g]
    kind = model.geom_type[g]
    if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
        mesh = trimesh.creation.capsule(height=2 * size[1], radius=size[0], count=[16, 16])
    elif kind == mujoco.mjtGeom.mjGEOM_BOX:
        mesh = trimesh.creation.box(extents=2 * size[:3])
    elif kind == mujoco.mjtGeom.mjGEOM_SPHERE:
        mesh = trimesh.creation.icosphere(radius=size[0])
    else:
        raise RuntimeError(f"unsupported collision geom type {kind} for geom {g}")
    transform = np.eye(4)
    q = model.geom_quat[g]
    transform[:3, :3] = trimesh.transformations.quaternion_matrix(q)[:3, :3]
    transform[:3, 3] = model.geom_pos[g]
    mesh.apply_transform(transform)
    return mesh


@dataclass
class HandSurface:
    """``points_local[link]`` (P_link, 3) in the link frame; ``link_of_point`` (P,) index into
    :data:`CONTACT_LINKS` for the concatenated cloud."""

    points_local: dict[str, np.ndarray]
    link_of_point: np.ndarray
    # the samples as one (L, K, 3) tensor per dtype and device, built on first use
    _stacked: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    @classmethod
    def sample(
        cls, points_per_link: int = 64, seed: int = 0, hand: ShadowHand | None = None
    ) -> HandSurface:
        hand = hand or ShadowHand()
        rng = np.random.default_rng(seed)
        pts, owner = {}, []
        for li, link in enumerate(CONTACT_LINKS):
            meshes = [_geom_mesh(hand.model, g) for g in hand.collision_geoms[link]]
            mesh = trimesh.util.concatenate(meshes)
            # area-weighted sampling with our own generator (trimesh's uses global state)
            areas = mesh.area_faces
            faces = rng.choice(len(areas), size=points_per_link, p=areas / areas.sum())
            tri = mesh.triangles[faces]
            u, v = rng.random((2, points_per_link))
            flip = u + v > 1
            u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
            pts[link] = (
                tri[:, 0]
                + u[:, None] * (tri[:, 1] - tri[:, 0])
                + v[:, None] * (tri[:, 2] - tri[:, 0])
            )
            owner.append(np.full(points_per_link, li))
        return cls(pts, np.concatenate(owner))

    def world_points(
        self, qpos: np.ndarray | torch.Tensor, kinematics: HandKinematics
    ) -> torch.Tensor:
        """(B, 29) poses → (B, P, 3) surface points in the object frame (differentiable)."""
        counts = {len(p) for p in self.points_local.values()}
        if len(counts) == 1:  # as sampled: one product for all links
            T = kinematics.forward_stacked(torch.as_tensor(qpos), links=CONTACT_LINKS)
            key = (kinematics.dtype, kinematics.device)
            if key not in self._stacked:
                stacked = np.stack([self.points_local[link] for link in CONTACT_LINKS])
                self._stacked[key] = torch.as_tensor(stacked, dtype=key[0], device=key[1])
            pts = self._stacked[key] @ T[..., :3, :3].transpose(-1, -2) + T[..., None, :3, 3]
            return pts.reshape(len(T), -1, 3)
        poses = kinematics.forward(torch.as_tensor(qpos), links=CONTACT_LINKS)
        out = []
        for link in CONTACT_LINKS:
            local = torch.as_tensor(self.points_local[link], dtype=kinematics.dtype)
            T = poses[link]  # (B, 4, 4)
            out.append(local @ T[:, :3, :3].transpose(1, 2) + T[:, None, :3, 3])
        return torch.cat(out, dim=1)


def link_point_distance(
    qpos: np.ndarray,
    link: str,
    points: np.ndarray,
    kinematics: HandKinematics | None = None,
    hand: ShadowHand | None = None,
) -> np.ndarray:
    """(N, 29) poses, one link, (N, 3) object-frame points → (N,) distance (m) from each point
    to the link's collision surface (exact, on its capsules and boxes; a point inside the
    link counts its depth). Surface samples overstate this on a large link: 64 samples of
    the palm lie ~2 cm apart."""
    check_link(link)
    if link not in CONTACT_LINKS:
        raise ValueError(f"link: {link!r} has no collision surface (one of {CONTACT_LINKS})")
    hand = hand or ShadowHand()
    kinematics = kinematics or HandKinematics(dtype=torch.float64)
    qpos = np.atleast_2d(np.asarray(qpos, np.float64))
    points = np.atleast_2d(np.asarray(points, np.float64))
    if len(points) != len(qpos) or points.shape[1] != 3:
        raise ValueError(f"points: expected ({len(qpos)}, 3), got {points.shape}")
    with torch.no_grad():
        T = kinematics.forward(torch.as_tensor(qpos, dtype=kinematics.dtype), links=[link])
    T = T[link].double().numpy()  # (N, 4, 4) link → object frame
    local = np.einsum("nji,nj->ni", T[:, :3, :3], points - T[:, :3, 3])
    best = np.full(len(qpos), np.inf)
    m = hand.model
    for g in hand.collision_geoms[link]:
        p = (local - m.geom_pos[g]) @ quat_to_matrix(m.geom_quat[g])  # geom frame
        size = m.geom_size[g]
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
            q = np.abs(p) - size[:3]
            sdf = np.linalg.norm(np.clip(q, 0, None), axis=1) + np.minimum(q.max(1), 0)
        elif m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE:
            axis = np.clip(p[:, 2], -size[1], size[1])
            sdf = np.linalg.norm(p - np.c_[0 * axis, 0 * axis, axis], axis=1) - size[0]
        elif m.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE:
            sdf = np.linalg.norm(p, axis=1) - size[0]
        else:
            raise RuntimeError(f"unsupported collision geom type {m.geom_type[g]} for geom {g}")
        best = np.minimum(best, np.abs(sdf))
    return best
