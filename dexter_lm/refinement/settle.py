"""Settle: a fitted grasp on the object's exact geometry (MuJoCo distances to its convex
pieces), penetration deeper than ``settle_penetration`` resolved and every finger closed until
it touches (towards the closed pose of the nearest grasp-type template).

Unsteered grasps have their palm backed out (fingers opened first where backing out alone would
leave the hand past the protocol's cap); steered grasps are moved rigidly about their steered
contacts instead, so those stay on their points. What each branch does and why:
docs/refinement.md ("Settle").
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from dexter_lm.hand.closing import FINGER_JOINTS, FINGER_LINKS, close_fingers_batch
from dexter_lm.hand.names import CONTACT_LINKS, finger_of_link
from dexter_lm.hand.surface import link_point_distance
from dexter_lm.refinement.config import RefineConfig
from dexter_lm.refinement.geometry import moved, nearest_template, self_depth
from dexter_lm.refinement.hand import RefineHand

Steer = Sequence[Sequence[tuple[str, np.ndarray]]]


def settle(
    hand: RefineHand,
    cfg: RefineConfig,
    qpos: np.ndarray,
    proximity,
    steer: Steer | None = None,
) -> np.ndarray:
    """(B, 29) → (B, 29) on the exact object (a
    :class:`~dexter_lm.hand.contact.HandObjectProximity`). ``steer[b]``: grasp b's user
    contacts (link and object-frame point; link-only contacts are skipped), kept on their
    points; an empty list (or no ``steer``) settles the grasp unsteered."""
    out = np.array(qpos, dtype=np.float64, copy=True)
    if steer is not None and len(steer) != len(out):
        raise ValueError(f"steer: {len(steer)} lists for {len(out)} grasps")
    closing = []
    for b, q in enumerate(out):
        nearest, every = nearest_template(q)
        targets = [
            (CONTACT_LINKS.index(link), np.asarray(p, np.float64))
            for link, p in (steer[b] if steer is not None else ())
            if link in CONTACT_LINKS and p is not None
        ]
        if targets:
            q = _settle_steered(hand, cfg, q, proximity, targets, nearest)
        backed = back_out(cfg, q, proximity)
        if not targets and cfg.settle_open_depth > 0:
            q = _open_and_back_out(cfg, q, backed, proximity, nearest)
        else:
            q = backed
        out[b] = q
        closing.append(every)
    # every grasp's fingers closed together: one proximity query per closing step
    return close_fingers_batch(out, closing, proximity) if len(out) else out


def _penetration(cfg: RefineConfig, q: np.ndarray, proximity):
    """MuJoCo's per-link result for one pose, its depths and which exceed the limit."""
    res = proximity.query(q[None])
    depth = -res.distance[0]
    return res, depth, depth > cfg.settle_penetration


def back_out(cfg: RefineConfig, q: np.ndarray, proximity) -> np.ndarray:
    """The palm moved out along the penetrating links' object normals until no link is
    deeper than ``settle_penetration``."""
    limit = cfg.settle_penetration
    for _ in range(cfg.back_out_rounds):
        res, depth, deep = _penetration(cfg, q, proximity)
        if not deep.any():
            break
        # out along the object normals at the penetrating links, as deep as the deepest
        away = -(res.normal[0][deep] * depth[deep, None]).sum(0)
        away /= max(np.linalg.norm(away), 1e-9)
        q = q.copy()
        q[:3] += away * (depth.max() - limit / 2)
    return q


def _open_and_back_out(cfg: RefineConfig, q, backed, proximity, template) -> np.ndarray:
    """Where backing the palm out left the hand deeper, in the object or in itself, than
    ``settle_open_depth`` (``backed``): open the penetrating fingers first (closing brings
    them back) and back out, for up to ``open_rounds`` rounds; the shallowest pose is kept
    (``backed`` if none is shallower)."""

    def excess(qq):
        res, depth, _ = _penetration(cfg, qq, proximity)
        inner = self_depth(res, (1, len(depth)))[0]
        return max(depth.max(), inner.max()) - cfg.settle_open_depth

    best, least = backed, excess(backed)
    if least <= 0:
        return backed
    # palm and far-side fingers trade depth as the palm moves: a few rounds, the best kept
    for _ in range(cfg.open_rounds):
        q, _ = open_fingers(cfg, q, proximity, template)
        q = back_out(cfg, q, proximity)
        got = excess(q)
        if got < least:
            best, least = q, got
        if got <= 0:
            break
    return best


def open_fingers(cfg: RefineConfig, q, proximity, template, keep=(), res=None):
    """Each finger (not in ``keep``) deeper in the object, or in another finger, than the
    limits opened towards the template's pre-shape just enough to come out (the least of
    ``open_steps`` equal steps that does; the best of them if none does) → (pose, whether any
    moved)."""
    limit, self_limit = cfg.settle_penetration, cfg.settle_self_penetration
    if res is None:
        res = proximity.query(q[None])
    depth = -res.distance[0]
    inner = self_depth(res, (1, *depth.shape))[0]
    q = q.copy()
    opened = False
    k = int(cfg.open_steps)
    for f, links in FINGER_LINKS.items():
        sl = FINGER_JOINTS[f]
        worst = np.maximum(depth[links] - limit, inner[links] - self_limit).max()
        if f in keep or worst <= 0:
            continue
        pre = template.open[sl.start - 7 : sl.stop - 7]
        trial = np.repeat(q[None], k, axis=0)
        for i in range(k):
            trial[i, sl] = q[sl] + ((i + 1) / k) * (pre - q[sl])
        got = proximity.query(trial)
        self_got = self_depth(got, (k, *depth.shape))[:, links]
        over = np.maximum(-got.distance[:, links] - limit, self_got - self_limit).max(1)
        best = int(np.argmax(over <= 0)) if (over <= 0).any() else int(np.argmin(over))
        if over[best] < worst - 1e-4:
            q[sl] = trial[best, sl]
            opened = True
    return q, opened


def _settle_steered(hand: RefineHand, cfg: RefineConfig, q, proximity, targets, template):
    """Penetration resolved around the steered links (see the module docstring)."""
    limit = cfg.settle_penetration
    points = np.stack([p for _, p in targets])
    keep_fingers = {finger_of_link(CONTACT_LINKS[li]) for li, _ in targets}
    centre = points.mean(0)
    owner = hand.link_of_point.numpy()

    def steered_points(qs):
        with torch.no_grad():
            pts = hand.surface.world_points(np.atleast_2d(qs), hand.kin).numpy()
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
                                hand.kin, hand.hand)
            for li, p in targets
        )  # fmt: skip
        return cfg.steered_penetration_weight * pen + off

    def disp_rows(x):
        r = x - centre
        skew = np.array([[0, r[2], -r[1]], [-r[2], 0, r[0]], [r[1], -r[0], 0]])
        return np.hstack([np.eye(3), skew])  # (3, 6): d = v + w × r = v − r × w

    q = q.copy()
    for _ in range(cfg.steered_rounds):
        res, depth, deep = _penetration(cfg, q, proximity)
        if not deep.any():
            break
        # fingers that carry no steered link are opened just enough to come out; closing
        # brings them back onto the surface afterwards
        q, opened = open_fingers(cfg, q, proximity, template, keep_fingers, res)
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
            wts.append(cfg.steered_penetration_weight)
        for (_, p), x in zip(targets, steered_points(q)[0]):
            J = disp_rows(x)
            for a in range(3):
                rows.append(J[a])
                rhs.append(p[a] - x[a])
                wts.append(1.0)
        A = np.asarray(rows) * np.asarray(wts)[:, None]
        y = np.asarray(rhs) * np.asarray(wts)
        damp = np.diag([cfg.steered_damp_translation] * 3 + [cfg.steered_damp_rotation] * 3)
        step = np.linalg.solve(A.T @ A + damp, A.T @ y)
        step[:3] *= min(1.0, cfg.steered_max_shift / max(np.linalg.norm(step[:3]), 1e-12))
        step[3:] *= min(1.0, cfg.steered_max_turn / max(np.linalg.norm(step[3:]), 1e-12))
        # backtracking: one deepest point per link makes the linear model rough
        trials = [moved(q, 0.5**i * step, centre) for i in range(cfg.backtracks)]
        costs = cost(np.stack(trials))
        best = int(np.argmin(costs))
        if costs[best] >= cost(q[None])[0]:
            break
        q = trials[best]
    return pattern_search(cfg, q, cost, centre, cfg.settle_search_evals)


def pattern_search(cfg: RefineConfig, q, cost, centre, evals: int) -> np.ndarray:
    """Compass search over the palm's six rigid degrees of freedom (turns about ``centre``)
    on the exact ``cost``: where one deepest point per link misleads the linear step (a palm
    deep in a piece), the true cost still goes down."""
    here = cost(q[None])[0]
    size = np.array([cfg.search_shift] * 3 + [cfg.search_turn] * 3)  # m, rad
    used = 0
    while used < evals and size[0] > cfg.search_min_shift:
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
