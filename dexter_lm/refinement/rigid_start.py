"""Where the cloud fit starts: a rigid motion of the model's pose onto its pointed contacts
(Kabsch with three or more points, a shift with one or two, the model's own pose with none),
each link's centroid pushed out along the surface normal by the link's thickness.

With one or two steering points the hand is first turned (palm flush, a pair of links along
their points, one finger link facing its point), because a shift alone keeps the model's
orientation; the model's own points are too rough to turn the hand by. docs/refinement.md
("Rigid start") says why each turn is there.
"""

from __future__ import annotations

import torch

from dexter_lm.grasp.rotation import rotation_taking
from dexter_lm.hand.kinematics import quat_to_matrix_torch
from dexter_lm.hand.names import CONTACT_LINKS
from dexter_lm.hand.placement import PALM_NORMAL
from dexter_lm.refinement.config import RefineConfig
from dexter_lm.refinement.geometry import turned_about
from dexter_lm.refinement.hand import RefineHand


def rigid_start(
    hand: RefineHand,
    cfg: RefineConfig,
    base: torch.Tensor,
    target: torch.Tensor,
    has_point: torch.Tensor,
    X: torch.Tensor,
    N: torch.Tensor,
    steered: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, 29) poses ``base``, (B, L, 3) ``target`` points of the (B, L) ``has_point`` links,
    the object cloud ``X`` (P, 3) and its normals ``N`` → palm positions (B, 3) and rotations
    (B, 3, 3). ``steered`` (B,) marks rows whose points are a user's (they may turn the hand)."""
    palm = CONTACT_LINKS.index("rh_palm")
    with torch.no_grad():
        t = base[:, :3].clone()
        R = quat_to_matrix_torch(base[:, 3:7])
        qp = base.clone()
        qp[:, :3] = 0.0
        qp[:, 3:7] = torch.tensor([1.0, 0, 0, 0], dtype=qp.dtype)
        local = hand.surface.world_points(qp, hand.kin)  # (B, P, 3) palm frame
        for b in range(len(base)):
            links = torch.nonzero(has_point[b]).flatten()
            if len(links) == 0:
                continue
            src, dst = [], []
            for li in links.tolist():
                own = local[b, hand.link_of_point == li]
                centroid = own.mean(0)
                thick = (own - centroid).norm(dim=1).min()
                thick = thick.clamp(cfg.link_thickness_min, cfg.link_thickness_max)
                p = target[b, li]
                n = N[torch.argmin((X - p).norm(dim=1))]
                src.append(centroid)
                dst.append(p + thick * n)
            src_t, dst_t = torch.stack(src), torch.stack(dst)
            if len(links) >= 3:
                cs, cd = src_t.mean(0), dst_t.mean(0)
                H = (src_t - cs).T @ (dst_t - cd)
                U, _, Vt = torch.linalg.svd(H)
                D = torch.eye(3, dtype=H.dtype)
                D[2, 2] = torch.sign(torch.det(Vt.T @ U.T))
                Rb = Vt.T @ D @ U.T
                R[b], t[b] = Rb, cd - Rb @ cs
                continue
            flush = None
            align = steered is not None and bool(steered[b])
            if align and cfg.align_palm and palm in links.tolist():
                i = links.tolist().index(palm)
                n = dst_t[i] - target[b, palm]
                flush = n / n.norm().clamp_min(1e-12)
                cur = R[b] @ torch.as_tensor(PALM_NORMAL, dtype=R.dtype)
                turn = torch.as_tensor(rotation_taking(cur.numpy(), -flush.numpy()))
                R[b], t[b] = turned_about(R[b], t[b], turn, src_t[i])
            one_finger = len(links) == 1 and links.item() != palm
            if align and cfg.align_link and one_finger:
                li = links.item()
                inward = hand.grasp_middle(local[b]) - src_t[0]
                n = dst_t[0] - target[b, li]
                if inward.norm() > 1e-3 and n.norm() > 1e-9:
                    cur = R[b] @ (inward / inward.norm())
                    into = -n / n.norm()
                    turn = torch.as_tensor(rotation_taking(cur.numpy(), into.numpy()))
                    R[b], t[b] = turned_about(R[b], t[b], turn, src_t[0])
            if align and cfg.align_pair and len(links) == 2:
                world = src_t @ R[b].T + t[b]
                a, c = world[1] - world[0], dst_t[1] - dst_t[0]
                if flush is not None:
                    a = a - (a @ flush) * flush
                    c = c - (c @ flush) * flush
                if a.norm() > 1e-3 and c.norm() > 1e-3:
                    turn = torch.as_tensor(
                        rotation_taking((a / a.norm()).numpy(), (c / c.norm()).numpy())
                    )
                    pivot = world[0]
                    R[b] = turn @ R[b]
                    t[b] = pivot + turn @ (t[b] - pivot)
            world = src_t @ R[b].T + t[b]
            t[b] = t[b] + (dst_t - world).mean(0)
    return t, R
