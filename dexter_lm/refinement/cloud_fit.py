"""The cloud fit: a short gradient descent (Adam over palm position, palm rotation and the 22
joints, joints clamped to their limits) that makes a pose realise the contacts it names, on the
object's point cloud alone.

Its energy terms (contact, touch, penetration, self-penetration, prior) and why each is there:
docs/refinement.md ("Cloud fit"); their weights are :class:`RefineConfig`'s ``w_*`` fields.
Nearest-point searches run outside the autograd graph (the gradient of a min reaches only its
argmin, so the energy is the same), cached on a voxel grid (:mod:`.nearest`).
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import partial

import numpy as np
import torch

from dexter_lm.grasp.constants import POSE_DIM
from dexter_lm.grasp.rotation import matrix_to_quat
from dexter_lm.hand.names import CONTACT_LINKS, check_link
from dexter_lm.refinement.config import RefineConfig
from dexter_lm.refinement.geometry import axis_angle_matrix, estimate_normals
from dexter_lm.refinement.hand import ClosePairs, RefineHand
from dexter_lm.refinement.nearest import CloudNearest
from dexter_lm.refinement.rigid_start import rigid_start

Contacts = Sequence[Sequence[tuple[str, np.ndarray | None]]]


def cloud_fit(
    hand: RefineHand,
    cfg: RefineConfig,
    qpos: np.ndarray,
    cloud: np.ndarray,
    normals: np.ndarray | None = None,
    contacts: Contacts | None = None,
    steered: int | Sequence[int] = 0,
    seed: int = 0,
) -> tuple[np.ndarray, dict]:
    """(B, 29) grasps of one object → (B, 29) fitted grasps, and per-grasp figures
    (``energy``, ``penetration_mm``, ``contact_mm``).

    ``contacts[b]`` is grasp b's list of (link, xyz or None) in the object frame, None for a
    model without contacts; its first ``steered`` (or ``steered[b]``) came from the user.
    """
    qpos = np.asarray(qpos, dtype=np.float64)
    if qpos.ndim != 2 or qpos.shape[1] != POSE_DIM:
        raise ValueError(f"qpos: expected shape (B, {POSE_DIM}), got {qpos.shape}")
    cloud = np.asarray(cloud, dtype=np.float64)
    if cloud.ndim != 2 or cloud.shape[1] != 3 or len(cloud) < 16:
        raise ValueError(f"cloud: expected (P >= 16, 3) points, got {cloud.shape}")
    if not np.isfinite(cloud).all() or not np.isfinite(qpos).all():
        raise ValueError("qpos/cloud: contain NaN or inf")
    nrm = estimate_normals(cloud) if normals is None else np.asarray(normals, np.float64)
    rng = np.random.default_rng(seed)
    if len(cloud) > cfg.cloud_points:
        keep = rng.choice(len(cloud), cfg.cloud_points, replace=False)
        cloud, nrm = cloud[keep], nrm[keep]
    nearest = CloudNearest(cloud, cfg.nearest_cell, cfg.outside_distance + cfg.nearest_cell)
    X = torch.as_tensor(cloud)
    N = torch.as_tensor(nrm / np.linalg.norm(nrm, axis=1, keepdims=True).clip(1e-12))
    B = len(qpos)
    L = len(CONTACT_LINKS)
    base = torch.as_tensor(qpos)
    q0 = base[:, 7:].clamp(hand.lower, hand.upper)
    base = torch.cat([base[:, :7], q0], dim=1)

    # contact targets: (B, L) mask and (B, L, 3) points snapped onto the cloud
    want = torch.zeros(B, L, dtype=torch.bool)
    has_point = torch.zeros(B, L, dtype=torch.bool)
    target = torch.zeros(B, L, 3, dtype=torch.float64)
    weight = torch.zeros(B, L, dtype=torch.float64)
    n_steer = [steered] * B if isinstance(steered, int) else list(steered)
    if contacts is not None:
        if len(contacts) != B or len(n_steer) != B:
            raise ValueError(f"contacts/steered: {len(contacts)} lists for {B} grasps")
        for b, cs in enumerate(contacts):
            for j, (link, xyz) in enumerate(cs):
                check_link(link)
                if link not in CONTACT_LINKS:
                    continue  # knuckles and bases carry no collision surface here
                li = CONTACT_LINKS.index(link)
                want[b, li] = True
                if xyz is not None:
                    p = np.asarray(xyz, np.float64)
                    if p.shape != (3,) or not np.isfinite(p).all():
                        raise ValueError(f"contacts[{b}][{j}] ({link}): expected a finite "
                                         f"xyz point, got {p.tolist()}")  # fmt: skip
                    p = torch.as_tensor(p)
                    target[b, li] = X[torch.argmin((X - p).norm(dim=1))]
                    has_point[b, li] = True
                    weight[b, li] = cfg.w_contact if j < n_steer[b] else cfg.w_model_contact

    # the rigid start follows the user's contacts when there are any, else all of them
    steer_mask = has_point & (weight >= cfg.w_contact)
    fit_mask = torch.where(steer_mask.any(1, keepdim=True), steer_mask, has_point)
    t0, R0 = rigid_start(hand, cfg, base, target, fit_mask, X, N, steered=steer_mask.any(1))
    t = t0.clone().requires_grad_(True)
    rot = torch.zeros(B, 3, dtype=torch.float64, requires_grad=True)
    q = q0.clone().requires_grad_(True)
    opt = torch.optim.Adam(
        [
            {"params": [t], "lr": cfg.lr_translation},
            {"params": [rot], "lr": cfg.lr_rotation},
            {"params": [q], "lr": cfg.lr_joints},
        ]
    )
    ident = torch.zeros(B, POSE_DIM, dtype=torch.float64)
    ident[:, 3] = 1.0
    K = hand.points_per_link  # the surface samples are L blocks of K, one block per link
    if cfg.self_skin > 0:
        close_pairs = ClosePairs(hand, cfg.self_margin, cfg.self_skin)
    else:
        close_pairs = partial(hand.close_pairs, margin=cfg.self_margin)

    def points_and_sd():
        qp = ident.clone()
        qp[:, 7:] = q
        local = hand.surface.world_points(qp, hand.kin)  # (B, P, 3) palm frame
        R = axis_angle_matrix(rot) @ R0
        pts = local @ R.transpose(1, 2) + t[:, None, :]
        if cfg.inner_fraction > 0:
            # surface samples alone miss a thin part that passes right through a link
            # (a handle through the palm): points part-way to each link's centroid see it
            blocks = pts.view(B, L, K, 3)
            c = blocks.mean(2, keepdim=True)
            inner = c + (1 - cfg.inner_fraction) * (blocks - c)
            probe = torch.cat([pts, inner.reshape(B, L * K, 3)], dim=1)
        else:
            probe = pts
        # the nearest cloud point is found without a graph (the min's gradient only
        # reaches the argmin, so this is the same energy, at a fraction of the backward)
        nn = nearest.query(probe.detach().reshape(-1, 3).numpy())
        nn = torch.as_tensor(nn).reshape(B, -1)  # (B, P)
        diff = probe - X[nn]
        dist = diff.norm(dim=-1)
        sd = (diff * N[nn]).sum(-1)
        # a point far from the cloud is outside whatever its normal says
        sd = torch.where(dist > cfg.outside_distance, dist, sd)
        npts = pts.shape[1]
        return pts, sd[:, :npts], sd[:, npts:], local

    if contacts is None:
        with torch.no_grad():
            _, sd, _, _ = points_and_sd()
            per_link = sd.abs().view(B, L, K).amin(2)
            want = per_link < cfg.touch_radius

    for step in range(cfg.steps):
        # penetration ramps up: early on the hand may pass through the object to reach
        # the side its contacts are on; by the end it is pushed fully out
        if cfg.penetration_ramp > 0:
            ramp = min(1.0, (step + 1) / (cfg.penetration_ramp * cfg.steps))
        else:
            ramp = 1.0
        opt.zero_grad()
        pts, sd, sd_in, local = points_and_sd()
        # touch: each wanted link's closest point onto the surface
        link_sd = sd.abs().view(B, L, K).amin(2)  # (B, L)
        e_touch = (link_sd * want).sum(1)
        # contact: wanted link with a point → link surface to that point
        link_pt = (pts.view(B, L, K, 3) - target[:, :, None]).norm(dim=-1).amin(2)  # (B, L)
        e_contact = (torch.where(has_point, link_pt, 0.0) * weight).sum(1)
        e_pen = torch.relu(-sd - cfg.penetration_tolerance).sum(1)
        e_pen = e_pen + torch.relu(-sd_in - cfg.penetration_tolerance).sum(1)
        # distances within the hand are the same in the palm's frame, where only the
        # joints move the points (what the pair list's skin has to cover)
        bb, ii, jj = close_pairs(local.detach().numpy())
        gap = (pts[bb, ii] - pts[bb, jj]).norm(dim=-1)
        e_self = torch.zeros(B, dtype=pts.dtype).index_add(0, bb, torch.relu(cfg.self_margin - gap))
        e_self = e_self / 2
        e_prior = ((q - q0) ** 2).sum(1)
        energy = (
            e_contact
            + cfg.w_touch * e_touch
            + ramp * cfg.w_penetration * e_pen
            + ramp * cfg.w_self * e_self
            + cfg.w_prior * e_prior
        )
        energy.sum().backward()
        opt.step()
        with torch.no_grad():
            q.clamp_(hand.lower, hand.upper)
    with torch.no_grad():
        pts, sd, sd_in, _ = points_and_sd()
        sd = torch.cat([sd, sd_in], dim=1)
        R = axis_angle_matrix(rot) @ R0
        quat = torch.as_tensor(matrix_to_quat(R.numpy()))
        out = torch.cat([t, quat, q], dim=1).numpy()
        stats = {
            "energy": energy.detach().numpy(),
            "penetration_mm": 1e3 * torch.relu(-sd).amax(1).numpy(),
            "contact_mm": 1e3
            * (torch.where(has_point, link_pt, torch.nan).nanmean(1)).detach().numpy(),
        }
    return out, stats
