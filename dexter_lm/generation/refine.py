"""Contact-guided refinement: fit the hand to the contacts the model wrote, on the object cloud.

The model's contact section says which links touch the object where; its action section is a
pose that, in a small model, only roughly agrees with it (a palm 2–3 cm off is typical). This
step keeps the contacts and fixes the pose: a short gradient descent over palm position,
palm rotation and joints on

- contact: each named link's surface to its point (snapped onto the cloud),
- touch: each named link's closest surface point onto the object surface,
- penetration: hand surface points inside the object (signed distance to the nearest cloud
  point along its normal),
- self-penetration: points of different fingers closer than a margin,
- prior: a pull back towards the model's joints, so the grasp type survives,

with joints clamped to their limits, starting from a rigid (Kabsch) fit of the named links onto
their points. The fit needs only the cloud (and its normals, estimated when not given), so it
runs on any input ``dexter generate`` takes. For a w/o-ER model, which writes no contacts, the
links within ``touch_radius`` of the surface in the predicted pose stand in for them.

Where the object's convex pieces are known, :meth:`GraspRefiner.settle` then works on the
exact geometry in MuJoCo: it resolves any penetration deeper than ``settle_penetration`` and
closes every finger kinematically until it touches (the data engine's closing, towards the
closed pose of the grasp-type template nearest the fitted joints). Penetration is resolved by
backing the palm out; with steering contacts, by opening the penetrating fingers that carry no
steered link and by a rigid motion that holds the steered links on their points (a linearised
least-squares step, then a compass search on the exact cost), so that settling does not undo
the steering.

The cloud's penetration term also probes points half-way from each link's surface samples to
its centroid: surface samples alone do not see a thin part (a handle) passing right through
the palm.

Steering contacts (given by the user) weigh ``w_contact``; contacts the model wrote itself weigh
``w_model_contact``: they agree with the object less well than a user's.

:meth:`GraspRefiner.polish` is the last step for unsteered grasps on a mesh: a settled grasp
whose contacts have too little force closure (Q1 below ``polish_below``) is searched for a
better palm pose nearby, closing the fingers afresh at each one (geometry only, no simulation).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from dexter_lm.generation.threads import torch_threads
from dexter_lm.grasp.rotation import matrix_to_quat
from dexter_lm.hand.kinematics import HandKinematics
from dexter_lm.hand.model import ShadowHand
from dexter_lm.hand.names import CONTACT_LINKS, check_link, finger_of_link
from dexter_lm.hand.surface import HandSurface


@dataclass(frozen=True)
class RefineConfig:
    steps: int = 200
    points_per_link: int = 32  # hand surface samples per link
    lr_translation: float = 2e-3  # m per step (Adam)
    lr_rotation: float = 1e-2  # rad per step
    lr_joints: float = 2e-2  # rad per step
    w_contact: float = 3.0  # a user's contact: chosen on seen_val (Steer-1 within 1 cm 19 -> 50 %)
    w_model_contact: float = 0.3
    w_touch: float = 1.0
    w_penetration: float = 3.0
    w_self: float = 10.0
    w_prior: float = 0.05
    self_margin: float = 0.004  # m between points of different fingers
    touch_radius: float = 0.02  # m: w/o contacts, links this close count as contacts
    cloud_points: int = 4096  # subsample of the object cloud used for distances
    settle_penetration: float = 0.002  # m: deeper than this, settle() backs the palm out
    # m: the cloud's signed distance is coarse (nearest point and its normal), so this much
    # estimated depth is left alone; the exact geometry is settle()'s job
    penetration_tolerance: float = 0.001
    # exact-cost evaluations of settle's compass search around steered links (0: none)
    settle_search_evals: int = 480
    # steering with 1–2 points: a steered palm starts flush with the surface there, and two
    # steered links start turned along the line between their points
    align_palm: bool = True
    align_pair: bool = True
    # steering with one finger point: the hand turned about that link so the side of it that
    # faces the grasp's middle faces the surface there
    align_link: bool = True
    # without steering: where backing the palm out leaves the hand deeper than this (m; the
    # protocol's pre-check rejects 1 cm) in the object or itself, settle opens the
    # penetrating fingers first (0: never)
    settle_open_depth: float = 0.01
    inner_fraction: float = 0.5  # penetration probes this far from each surface sample inwards
    # polish(): a settled unsteered grasp whose contacts' Q1 is below this gets a local search
    # over its palm pose (0: never); chosen on seen_val with the steps below (see polish())
    polish_below: float = 0.004
    polish_step: float = 0.01  # m along each palm axis
    polish_turn: float = 0.26  # rad (15°) about each palm axis, through the palm face
    polish_rounds: int = 4

    def __post_init__(self) -> None:
        for name in ("steps", "points_per_link", "cloud_points"):  # settle_search_evals may be 0
            if int(getattr(self, name)) < 1:
                raise ValueError(f"RefineConfig.{name}: must be >= 1, got {getattr(self, name)}")
        if self.inner_fraction > 1:
            got = self.inner_fraction
            raise ValueError(f"RefineConfig.inner_fraction: must be <= 1, got {got}")
        for name, value in vars(self).items():
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"RefineConfig.{name}: must be finite and >= 0, got {value}")


# links whose centroids' mean is a pose's grasp middle
_MIDDLE = ("rh_palm", "rh_ffdistal", "rh_mfdistal", "rh_rfdistal", "rh_lfdistal", "rh_thdistal")


def estimate_normals(points: np.ndarray, k: int = 16) -> np.ndarray:
    """Unit normals of a cloud by local PCA, turned away from the cloud's centre."""
    from scipy.spatial import cKDTree

    pts = np.asarray(points, dtype=np.float64)
    _, idx = cKDTree(pts).query(pts, k=min(k, len(pts)))
    nb = pts[idx] - pts[idx].mean(axis=1, keepdims=True)
    _, _, vt = np.linalg.svd(nb, full_matrices=False)
    n = vt[:, -1]
    flip = np.sum(n * (pts - pts.mean(axis=0)), axis=1) < 0
    n[flip] *= -1
    return n


def _axis_angle_matrix(v: torch.Tensor) -> torch.Tensor:
    """(B, 3) rotation vectors → (B, 3, 3) (Rodrigues, safe at zero)."""
    theta = v.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    k = v / theta
    K = torch.zeros(*v.shape[:-1], 3, 3, dtype=v.dtype)
    K[..., 0, 1], K[..., 0, 2] = -k[..., 2], k[..., 1]
    K[..., 1, 0], K[..., 1, 2] = k[..., 2], -k[..., 0]
    K[..., 2, 0], K[..., 2, 1] = -k[..., 1], k[..., 0]
    s, c = torch.sin(theta)[..., None], torch.cos(theta)[..., None]
    eye = torch.eye(3, dtype=v.dtype).expand_as(K)
    return eye + s * K + (1 - c) * (K @ K)


class GraspRefiner:
    """Reusable: builds the kinematics and surface samples once."""

    def __init__(self, config: RefineConfig = RefineConfig()):
        self.config = config
        self.kin = HandKinematics(dtype=torch.float64)
        self.surface = HandSurface.sample(points_per_link=config.points_per_link, seed=0)
        hand = self.hand = ShadowHand()
        self.lower = torch.as_tensor(hand.joint_lower, dtype=torch.float64)
        self.upper = torch.as_tensor(hand.joint_upper, dtype=torch.float64)
        owner = self.surface.link_of_point
        fingers = np.array([finger_of_link(CONTACT_LINKS[i]) for i in owner])
        # pairs of points on different fingers (the palm collides with none of them here)
        diff = (fingers[:, None] != fingers[None, :]) & (fingers[:, None] != "palm")
        diff &= fingers[None, :] != "palm"
        self.cross_finger_np = diff
        self.link_of_point = torch.as_tensor(owner)

    def _close_pairs(self, pts: np.ndarray, margin: float):
        """(b, i, j) of hand points on different fingers closer than ``margin``, both orders
        (only these few pairs need a graph)."""
        from scipy.spatial import cKDTree

        found = []
        for b, p in enumerate(pts):
            pairs = cKDTree(p).query_pairs(margin, output_type="ndarray")
            pairs = pairs[self.cross_finger_np[pairs[:, 0], pairs[:, 1]]]
            found.append(np.c_[np.full(len(pairs), b), pairs])
        both = np.concatenate(found) if found else np.zeros((0, 3), np.int64)
        both = np.concatenate([both, both[:, [0, 2, 1]]]).astype(np.int64)
        t = torch.as_tensor(both)
        return t[:, 0], t[:, 1], t[:, 2]

    def _rigid_init(self, base, target, has_point, X, N, steered=None):
        """Palm position and rotation that carry each pointed link's centroid onto its point
        (pushed out along the surface normal by the link's thickness): Kabsch with three or
        more points, a shift with one or two, the model's own pose with none. For a row whose
        points are a user's (``steered``), one or two points first turn the hand: a pointed
        palm flush with the surface, two links along the line between their points."""
        from data_prep.synth.placement import PALM_NORMAL, _rotation_taking
        from dexter_lm.hand.kinematics import quat_to_matrix_torch

        palm = CONTACT_LINKS.index("rh_palm")
        with torch.no_grad():
            t = base[:, :3].clone()
            R = quat_to_matrix_torch(base[:, 3:7])
            qp = base.clone()
            qp[:, :3] = 0.0
            qp[:, 3:7] = torch.tensor([1.0, 0, 0, 0], dtype=qp.dtype)
            local = self.surface.world_points(qp, self.kin)  # (B, P, 3) palm frame
            for b in range(len(base)):
                links = torch.nonzero(has_point[b]).flatten()
                if len(links) == 0:
                    continue
                src, dst = [], []
                for li in links.tolist():
                    own = local[b, self.link_of_point == li]
                    centroid = own.mean(0)
                    thick = (own - centroid).norm(dim=1).min().clamp(0.004, 0.012)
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
                else:
                    flush = None
                    # only a user's points: the model's own are too rough to turn the hand by
                    align = steered is not None and bool(steered[b])
                    if align and self.config.align_palm and palm in links.tolist():
                        # a pointed palm: its face turned flush with the surface there (a
                        # shift alone leaves a tilted palm's edge centimetres deep)
                        i = links.tolist().index(palm)
                        n = dst_t[i] - target[b, palm]
                        flush = n / n.norm().clamp_min(1e-12)
                        cur = R[b] @ torch.as_tensor(PALM_NORMAL, dtype=R.dtype)
                        turn = torch.as_tensor(_rotation_taking(cur.numpy(), -flush.numpy()))
                        R[b], t[b] = _turned_about(R[b], t[b], turn, src_t[i])
                    one_finger = len(links) == 1 and links.item() != palm
                    if align and self.config.align_link and one_finger:
                        li = links.item()
                        inward = self._grasp_middle(local[b]) - src_t[0]
                        n = dst_t[0] - target[b, li]
                        if inward.norm() > 1e-3 and n.norm() > 1e-9:
                            cur = R[b] @ (inward / inward.norm())
                            into = -n / n.norm()
                            turn = torch.as_tensor(_rotation_taking(cur.numpy(), into.numpy()))
                            R[b], t[b] = _turned_about(R[b], t[b], turn, src_t[0])
                    if align and self.config.align_pair and len(links) == 2:
                        # two pointed links: the hand turned so the line between them points
                        # where the line between their points does (about the palm normal
                        # only, when the palm was made flush)
                        world = src_t @ R[b].T + t[b]
                        a, c = world[1] - world[0], dst_t[1] - dst_t[0]
                        if flush is not None:
                            a = a - (a @ flush) * flush
                            c = c - (c @ flush) * flush
                        if a.norm() > 1e-3 and c.norm() > 1e-3:
                            turn = torch.as_tensor(
                                _rotation_taking((a / a.norm()).numpy(), (c / c.norm()).numpy())
                            )
                            pivot = world[0]
                            R[b] = turn @ R[b]
                            t[b] = pivot + turn @ (t[b] - pivot)
                    world = src_t @ R[b].T + t[b]
                    t[b] = t[b] + (dst_t - world).mean(0)
        return t, R

    def _grasp_middle(self, local: torch.Tensor) -> torch.Tensor:
        """The middle of a pose's grasp (palm frame): the mean of the palm's and the five
        distal links' centroids, where an object held by it would sit."""
        cents = [local[self.link_of_point == CONTACT_LINKS.index(n)].mean(0) for n in _MIDDLE]
        return torch.stack(cents).mean(0)

    def refine(
        self,
        qpos: np.ndarray,
        cloud: np.ndarray,
        normals: np.ndarray | None = None,
        contacts: Sequence[Sequence[tuple[str, np.ndarray | None]]] | None = None,
        steered: int | Sequence[int] = 0,
        seed: int = 0,
    ) -> tuple[np.ndarray, dict]:
        """(B, 29) grasps of one object → (B, 29) refined grasps, and per-grasp figures.

        ``contacts[b]`` is grasp b's list of (link, xyz or None) in the object frame, None for
        a model without contacts; its first ``steered`` (or ``steered[b]``) came from the user.
        """
        # the tensors here are small (B × ~550 points): extra OpenMP threads only spin-wait,
        # and on a loaded machine they make the fit ~10× slower (measured: 49 s vs 5 s for 8)
        with torch_threads(1):
            return self._refine(qpos, cloud, normals, contacts, steered, seed)

    def _refine(self, qpos, cloud, normals, contacts, steered, seed):
        cfg = self.config
        qpos = np.asarray(qpos, dtype=np.float64)
        if qpos.ndim != 2 or qpos.shape[1] != 29:
            raise ValueError(f"qpos: expected shape (B, 29), got {qpos.shape}")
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
        from scipy.spatial import cKDTree

        tree = cKDTree(cloud)
        X = torch.as_tensor(cloud)
        N = torch.as_tensor(nrm / np.linalg.norm(nrm, axis=1, keepdims=True).clip(1e-12))
        B = len(qpos)
        L = len(CONTACT_LINKS)
        base = torch.as_tensor(qpos)
        q0 = base[:, 7:].clamp(self.lower, self.upper)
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

        # the rigid fit follows the user's contacts when there are any, else all of them
        steer_mask = has_point & (weight >= cfg.w_contact)
        fit_mask = torch.where(steer_mask.any(1, keepdim=True), steer_mask, has_point)
        t0, R0 = self._rigid_init(base, target, fit_mask, X, N, steered=steer_mask.any(1))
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
        ident = torch.zeros(B, 29, dtype=torch.float64)
        ident[:, 3] = 1.0
        owner = self.link_of_point
        onehot = torch.nn.functional.one_hot(owner, L).bool()  # (P, L)

        def points_and_sd():
            qp = ident.clone()
            qp[:, 7:] = q
            local = self.surface.world_points(qp, self.kin)  # (B, P, 3) palm frame
            R = _axis_angle_matrix(rot) @ R0
            pts = local @ R.transpose(1, 2) + t[:, None, :]
            if cfg.inner_fraction > 0:
                # surface samples alone miss a thin part that passes right through a link
                # (a handle through the palm): points part-way to each link's centroid see it
                centroid = (onehot.T.to(pts.dtype) @ pts) / onehot.sum(0)[:, None]
                c = centroid[:, owner]
                probe = torch.cat([pts, c + (1 - cfg.inner_fraction) * (pts - c)], dim=1)
            else:
                probe = pts
            # the nearest cloud point is found without a graph (the min's gradient only
            # reaches the argmin, so this is the same energy, at a fraction of the backward)
            _, nn = tree.query(probe.detach().reshape(-1, 3).numpy())
            nn = torch.as_tensor(nn).reshape(B, -1)  # (B, P)
            diff = probe - X[nn]
            dist = diff.norm(dim=-1)
            sd = (diff * N[nn]).sum(-1)
            # a point far from the cloud is outside whatever its normal says
            sd = torch.where(dist > 0.03, dist, sd)
            npts = pts.shape[1]
            return pts, sd[:, :npts], sd[:, npts:]

        if contacts is None:
            with torch.no_grad():
                _, sd, _ = points_and_sd()
                per_link = torch.where(onehot[None], sd[..., None].abs(), torch.inf).amin(1)
                want = per_link < cfg.touch_radius

        big = torch.tensor(torch.inf, dtype=torch.float64)
        for step in range(cfg.steps):
            # penetration ramps up: early on the hand may pass through the object to reach
            # the side its contacts are on; by the end it is pushed fully out
            ramp = min(1.0, (step + 1) / (0.6 * cfg.steps))
            opt.zero_grad()
            pts, sd, sd_in = points_and_sd()
            # touch: each wanted link's closest point onto the surface
            link_sd = torch.where(onehot[None], sd[..., None].abs(), big).amin(1)  # (B, L)
            e_touch = (link_sd * want).sum(1)
            # contact: wanted link with a point → link surface to that point
            dpt = (pts[:, :, None, :] - target[:, None, :, :]).norm(dim=-1)  # (B, P, L)
            link_pt = torch.where(onehot[None], dpt, big).amin(1)
            e_contact = (torch.where(has_point, link_pt, 0.0) * weight).sum(1)
            e_pen = torch.relu(-sd - cfg.penetration_tolerance).sum(1)
            e_pen = e_pen + torch.relu(-sd_in - cfg.penetration_tolerance).sum(1)
            bb, ii, jj = self._close_pairs(pts.detach().numpy(), cfg.self_margin)
            gap = (pts[bb, ii] - pts[bb, jj]).norm(dim=-1)
            e_self = torch.zeros(B, dtype=pts.dtype).index_add(
                0, bb, torch.relu(cfg.self_margin - gap)
            )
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
                q.clamp_(self.lower, self.upper)
        with torch.no_grad():
            pts, sd, sd_in = points_and_sd()
            sd = torch.cat([sd, sd_in], dim=1)
            R = _axis_angle_matrix(rot) @ R0
            quat = torch.as_tensor(matrix_to_quat(R.numpy()))
            out = torch.cat([t, quat, q], dim=1).numpy()
            stats = {
                "energy": energy.detach().numpy(),
                "penetration_mm": 1e3 * torch.relu(-sd).amax(1).numpy(),
                "contact_mm": 1e3
                * (torch.where(has_point, link_pt, torch.nan).nanmean(1)).detach().numpy(),
            }
        return out, stats

    def settle(
        self,
        qpos: np.ndarray,
        proximity,
        steer: Sequence[Sequence[tuple[str, np.ndarray]]] | None = None,
    ) -> np.ndarray:
        """(B, 29) → (B, 29) on the exact object (a :class:`HandObjectProximity`): penetration
        resolved, then every finger closed until it touches.

        Without ``steer`` (or for a grasp whose list is empty) the palm is backed out along the
        penetrating links' normals; where that leaves the hand deeper than
        ``settle_open_depth``, the penetrating fingers are opened first (see
        :meth:`_open_and_back_out`). ``steer[b]`` (grasp b's user contacts, link and object-frame
        point; link-only contacts are skipped) keeps those links where they were asked to be:
        penetrating fingers that carry no steered link are opened towards their pre-shape just
        enough to come out, and the rest of the penetration is resolved by a rigid motion that
        holds the steered links on their points (backing the palm out straight moved them
        5–37 mm off). What is still deep after that is backed out as without ``steer``.
        """
        from data_prep.synth.closing import close_fingers

        out = np.array(qpos, dtype=np.float64, copy=True)
        if steer is not None and len(steer) != len(out):
            raise ValueError(f"steer: {len(steer)} lists for {len(out)} grasps")
        for b, q in enumerate(out):
            nearest, every = _nearest_template(q)
            targets = [
                (CONTACT_LINKS.index(link), np.asarray(p, np.float64))
                for link, p in (steer[b] if steer is not None else ())
                if link in CONTACT_LINKS and p is not None
            ]
            if targets:
                q = self._settle_steered(q, proximity, targets, nearest)
            backed = self._back_out(q, proximity)
            if not targets and self.config.settle_open_depth > 0:
                q = self._open_and_back_out(q, backed, proximity, nearest)
            else:
                q = backed
            out[b] = close_fingers(q, every, proximity)
        return out

    def polish(self, qpos: np.ndarray, proximity) -> tuple[np.ndarray, np.ndarray]:
        """(B, 29) settled grasps → (B, 29) grasps and (B,) the number of moves each made.

        A grasp whose settled contacts score below ``polish_below`` (the ranking score,
        :func:`~dexter_lm.generation.rank.grasp_scores`: Q1 of the links within 1 cm) is
        improved by a hill climb over its palm pose: from the pose with the fingers opened to
        the nearest template's pre-shape, twelve moves (``polish_step`` along and
        ``polish_turn`` about each palm axis, turning through the palm face); each move whose
        open hand is not in the object is closed (the data engine's closing) and scored, and
        the best one that beats the grasp so far becomes the next centre, for up to
        ``polish_rounds`` rounds. Grasps that score well enough are returned unchanged, and a
        returned grasp never scores lower than it came in. Steered grasps must not be passed:
        moving the palm would carry their links off their points.

        Chosen on seen_val (144 rows × 4 candidates, force protocol): polishing the grasps
        below 0.004 held 35.6 → 41.1 % of the candidates (the first of each row 30.6 →
        38.2 %), and the best of four, ranked by the score before polishing, 68.1 → 68.8 %.
        Thresholds of 0.002 and 0.008 did about as well. Ranking on polished scores held less
        (63.2 % with every grasp polished): polishing inflates the score it ranks by, so
        ranking comes first (:func:`polish_prediction`).
        """
        from data_prep.synth.closing import close_fingers
        from data_prep.synth.placement import PALM_FACE
        from dexter_lm.generation.rank import grasp_scores
        from dexter_lm.grasp.rotation import quat_to_matrix

        cfg = self.config
        out = np.array(qpos, dtype=np.float64, copy=True)
        if out.ndim != 2 or out.shape[1] != 29:
            raise ValueError(f"qpos: expected shape (B, 29), got {out.shape}")
        moves = np.zeros(len(out), dtype=int)
        if cfg.polish_below <= 0 or cfg.polish_rounds < 1 or len(out) == 0:
            return out, moves
        scores = grasp_scores(out, proximity)
        for b in np.flatnonzero(scores < cfg.polish_below):
            nearest, every = _nearest_template(out[b])
            centre = out[b].copy()
            centre[7:] = nearest.open
            best, here = out[b], scores[b]
            for _ in range(int(cfg.polish_rounds)):
                R = quat_to_matrix(centre[3:7])
                pivot = centre[:3] + R @ PALM_FACE
                trials = np.stack([
                    moved(centre, sign * np.r_[cfg.polish_step * R[:, a], np.zeros(3)], pivot)
                    if kind == 0 else
                    moved(centre, sign * np.r_[np.zeros(3), cfg.polish_turn * R[:, a]], pivot)
                    for a in range(3) for sign in (-1.0, 1.0) for kind in (0, 1)
                ])  # fmt: skip
                depth = -proximity.query(trials).distance.min(1)
                clear = trials[depth <= cfg.settle_penetration]
                if len(clear) == 0:
                    break
                grasps = np.stack([close_fingers(trial, every, proximity) for trial in clear])
                got = grasp_scores(grasps, proximity)
                top = int(np.argmax(got))
                if got[top] <= here:
                    break
                best, here, centre = grasps[top], got[top], clear[top]
                moves[b] += 1
            out[b] = best
        return out, moves

    def _penetration(self, q: np.ndarray, proximity):
        """MuJoCo's per-link result for one pose, its depths and which exceed the limit."""
        res = proximity.query(q[None])
        depth = -res.distance[0]
        return res, depth, depth > self.config.settle_penetration

    def _back_out(self, q: np.ndarray, proximity, rounds: int = 8) -> np.ndarray:
        """The palm moved out along the penetrating links' object normals until no link is
        deeper than ``settle_penetration``."""
        limit = self.config.settle_penetration
        for _ in range(rounds):
            res, depth, deep = self._penetration(q, proximity)
            if not deep.any():
                break
            # out along the object normals at the penetrating links, as deep as the deepest
            away = -(res.normal[0][deep] * depth[deep, None]).sum(0)
            away /= max(np.linalg.norm(away), 1e-9)
            q = q.copy()
            q[:3] += away * (depth.max() - limit / 2)
        return q

    def _open_and_back_out(self, q, backed, proximity, template) -> np.ndarray:
        """Where backing the palm out left the hand deeper, in the object or in itself, than
        ``settle_open_depth`` (``backed``): a finger on the far side of a thin part went
        deeper as the palm came out. Then open the penetrating fingers first (closing brings
        them back) and back out, for up to four rounds; the shallowest pose is kept
        (``backed`` if none is shallower). Shallower grasps are left alone: a grasp a few
        millimetres deep often holds (the squeeze), and opening its fingers loses it."""

        def excess(qq):
            res, depth, _ = self._penetration(qq, proximity)
            inner = _self_depth(res, (1, len(depth)))[0]
            return max(depth.max(), inner.max()) - self.config.settle_open_depth

        best, least = backed, excess(backed)
        if least <= 0:
            return backed
        # palm and far-side fingers trade depth as the palm moves: a few rounds, the best kept
        for _ in range(4):
            q, _ = self._open_fingers(q, proximity, template)
            q = self._back_out(q, proximity)
            got = excess(q)
            if got < least:
                best, least = q, got
            if got <= 0:
                break
        return best

    def _open_fingers(self, q, proximity, template, keep=(), res=None):
        """Each finger (not in ``keep``) deeper in the object, or in another finger, than the
        limits opened towards the template's pre-shape just enough to come out (the least
        of four steps that does; the best of them if none does) → (pose, whether any moved)."""
        from data_prep.synth.closing import FINGER_JOINTS, FINGER_LINKS

        limit, self_limit = self.config.settle_penetration, 0.002
        if res is None:
            res = proximity.query(q[None])
        depth = -res.distance[0]
        self_depth = _self_depth(res, (1, *depth.shape))[0]
        q = q.copy()
        opened = False
        for f, links in FINGER_LINKS.items():
            sl = FINGER_JOINTS[f]
            worst = np.maximum(depth[links] - limit, self_depth[links] - self_limit).max()
            if f in keep or worst <= 0:
                continue
            pre = template.open[sl.start - 7 : sl.stop - 7]
            trial = np.repeat(q[None], 4, axis=0)
            for i, frac in enumerate((0.25, 0.5, 0.75, 1.0)):
                trial[i, sl] = q[sl] + frac * (pre - q[sl])
            got = proximity.query(trial)
            self_got = _self_depth(got, (4, *depth.shape))[:, links]
            over = np.maximum(-got.distance[:, links] - limit, self_got - self_limit).max(1)
            best = int(np.argmax(over <= 0)) if (over <= 0).any() else int(np.argmin(over))
            if over[best] < worst - 1e-4:
                q[sl] = trial[best, sl]
                opened = True
        return q, opened

    def _settle_steered(self, q, proximity, targets, template, rounds: int = 16) -> np.ndarray:
        """Penetration resolved around the steered links (see :meth:`settle`)."""
        from dexter_lm.hand.surface import link_point_distance

        limit = self.config.settle_penetration
        points = np.stack([p for _, p in targets])
        keep_fingers = {finger_of_link(CONTACT_LINKS[li]) for li, _ in targets}
        centre = points.mean(0)
        owner = self.link_of_point.numpy()

        def steered_points(qs):
            with torch.no_grad():
                pts = self.surface.world_points(np.atleast_2d(qs), self.kin).numpy()
            near = []
            for li, p in targets:
                own = pts[:, owner == li]  # (n, k, 3)
                i = np.argmin(np.linalg.norm(own - p, axis=2), axis=1)
                near.append(own[np.arange(len(own)), i])
            return np.stack(near, axis=1)  # (n, S, 3)

        def cost(qs):
            """Penetration beyond the limit (weighted) plus steered links' distance, per pose."""
            depth = -proximity.query(qs).distance
            pen = np.clip(depth - limit, 0.0, None).sum(1)
            off = sum(
                link_point_distance(qs, CONTACT_LINKS[li], np.repeat(p[None], len(qs), 0),
                                    self.kin, self.hand)
                for li, p in targets
            )  # fmt: skip
            return 3.0 * pen + off

        def disp_rows(x):
            r = x - centre
            skew = np.array([[0, r[2], -r[1]], [-r[2], 0, r[0]], [r[1], -r[0], 0]])
            return np.hstack([np.eye(3), skew])  # (3, 6): d = v + w × r = v − r × w

        q = q.copy()
        for _ in range(rounds):
            res, depth, deep = self._penetration(q, proximity)
            if not deep.any():
                break
            # fingers that carry no steered link are opened just enough to come out (the least
            # deep of four steps towards the pre-shape); close_fingers brings them back onto
            # the surface afterwards
            q, opened = self._open_fingers(q, proximity, template, keep_fingers, res)
            if opened:
                continue
            # a small rigid motion x → centre + Rot(w)(x − centre) + v, linearised as
            # displacement(x) ≈ v + w × (x − centre): out of the penetration, steered links on
            # their points
            rows, rhs, wts = [], [], []
            for j in np.flatnonzero(deep):
                n = res.normal[0][j]  # hand → object: the hand moves along −n
                rows.append(-n @ disp_rows(res.object_point[0][j]))
                rhs.append(depth[j] - limit / 2)
                wts.append(3.0)
            for (_, p), x in zip(targets, steered_points(q)[0]):
                J = disp_rows(x)
                for a in range(3):
                    rows.append(J[a])
                    rhs.append(p[a] - x[a])
                    wts.append(1.0)
            A = np.asarray(rows) * np.asarray(wts)[:, None]
            y = np.asarray(rhs) * np.asarray(wts)
            damp = np.diag([1e-3] * 3 + [5e-5] * 3)  # radians weigh as ~5 cm of lever
            step = np.linalg.solve(A.T @ A + damp, A.T @ y)
            step[:3] *= min(1.0, 0.02 / max(np.linalg.norm(step[:3]), 1e-12))
            step[3:] *= min(1.0, 0.3 / max(np.linalg.norm(step[3:]), 1e-12))
            # backtracking: one deepest point per link makes the linear model rough
            trials = [moved(q, a * step, centre) for a in (1.0, 0.5, 0.25, 0.125)]
            costs = cost(np.stack(trials))
            best = int(np.argmin(costs))
            if costs[best] >= cost(q[None])[0]:
                break
            q = trials[best]
        return self._pattern_search(q, cost, centre, self.config.settle_search_evals)

    @staticmethod
    def _pattern_search(q, cost, centre, evals: int) -> np.ndarray:
        """Compass search over the palm's six rigid degrees of freedom (turns about
        ``centre``) on the exact ``cost``: where one deepest point per link misleads the linear
        step (a palm deep in a piece), the true cost still goes down."""
        here = cost(q[None])[0]
        size = np.array([0.008] * 3 + [0.12] * 3)  # m, rad
        used = 0
        while used < evals and size[0] > 5e-4:
            trials = [moved(q, sign * size * np.eye(6)[a], centre)
                      for a in range(6) for sign in (1.0, -1.0)]  # fmt: skip
            costs = cost(np.stack(trials))
            used += len(trials)
            best = int(np.argmin(costs))
            if costs[best] < here - 1e-6:
                q, here = trials[best], costs[best]
            else:
                size = size / 2
        return q


@functools.cache
def _templates():
    from data_prep.synth.templates import TEMPLATES

    templates = list(TEMPLATES.values())
    return templates, np.stack([t.close for t in templates])


def _nearest_template(q: np.ndarray):
    """The grasp-type template whose closed pose is nearest ``q``'s joints, and the same
    template closing every finger (settle and polish close all five)."""
    from dataclasses import replace

    templates, closed = _templates()
    nearest = templates[int(np.argmin(np.abs(closed - q[7:]).sum(1)))]
    return nearest, replace(nearest, fingers=("ff", "mf", "rf", "lf", "th"))


def _turned_about(R: torch.Tensor, t: torch.Tensor, turn: torch.Tensor, local: torch.Tensor):
    """Palm rotation and position after turning the hand by ``turn`` about the point that is
    ``local`` in the palm frame (that point stays where it is)."""
    pivot = local @ R.T + t
    R = turn @ R
    return R, pivot - R @ local


def _self_depth(res, shape) -> np.ndarray:
    """Per-link depth in another finger (zeros where the query did not compute it)."""
    got = res.self_penetration_link
    return np.zeros(shape) if got is None else np.asarray(got).reshape(shape)


def moved(q: np.ndarray, step: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """``q`` with its palm moved rigidly by ``step`` = (v, w): x → centre + Rot(w)(x − centre)
    + v (joints unchanged)."""
    from dexter_lm.grasp.rotation import axis_angle_to_quat, quat_multiply, quat_to_matrix

    turn = axis_angle_to_quat(step[3:])
    out = q.copy()
    out[:3] = centre + quat_to_matrix(turn) @ (q[:3] - centre) + step[:3]
    out[3:7] = quat_multiply(turn, q[3:7])
    return out


def refine_prediction(
    pred,
    points: np.ndarray,
    *,
    normals: np.ndarray | None = None,
    pieces: list[tuple[np.ndarray, np.ndarray]] | None = None,
    steered: int = 0,
    refiner: GraspRefiner | None = None,
    seed: int = 0,
    polish: bool = True,
):
    """A :class:`~dexter_lm.generation.predict.GraspPrediction` with its grasps refined.

    ``pieces`` (the object's convex pieces) adds :meth:`GraspRefiner.settle` on the exact
    geometry and, for unsteered grasps, :meth:`GraspRefiner.polish` (``polish=False`` leaves
    it to :func:`polish_prediction`, after ranking); without them only the cloud fit runs.
    The model's own grasps stay in ``raw_grasps``; ``stats["refine"]`` says what ran.
    """
    from dataclasses import replace

    from dexter_lm.grasp.grasp import Grasp
    from dexter_lm.hand.contact import HandObjectProximity

    if len(pred.grasps) == 0:
        return pred
    refiner = refiner or GraspRefiner()
    has_contacts = any(pred.contacts)
    q, figures = refiner.refine(
        pred.grasps.qpos,
        points,
        normals,
        contacts=pred.contacts if has_contacts else None,
        steered=steered,
        seed=seed,
    )
    polished = None
    if pieces:
        steer = [list(cs[:steered]) for cs in pred.contacts] if steered else None
        proximity = HandObjectProximity(pieces)
        q = refiner.settle(q, proximity, steer=steer)
        if polish and not steered:
            q, moves = refiner.polish(q, proximity)
            polished = int((moves > 0).sum())
    stats = dict(pred.stats)
    stats["refine"] = {
        "settled": bool(pieces),
        "polished": polished,
        "fit_contact_mm_median": float(np.nanmedian(figures["contact_mm"]))
        if np.isfinite(figures["contact_mm"]).any()
        else None,
    }
    return replace(pred, grasps=Grasp(q), raw_grasps=pred.grasps, stats=stats)


def polish_prediction(pred, proximity, refiner: GraspRefiner | None = None):
    """:meth:`GraspRefiner.polish` on a prediction's (settled, unsteered) grasps: the step
    :func:`refine_prediction` leaves out with ``polish=False``, run after ranking so that the
    ranking sees the grasps' own scores (polished scores are inflated: ranking on them held
    63.2 % on seen_val, against 68.8 % ranking first)."""
    from dataclasses import replace

    from dexter_lm.grasp.grasp import Grasp

    if len(pred.grasps) == 0:
        return pred
    q, moves = (refiner or GraspRefiner()).polish(pred.grasps.qpos, proximity)
    stats = dict(pred.stats)
    stats["refine"] = {**stats.get("refine", {}), "polished": int((moves > 0).sum())}
    return replace(pred, grasps=Grasp(q), stats=stats)
