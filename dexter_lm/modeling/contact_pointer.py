"""The contact pointer: contact positions copied from the object's own points.

A small LM learns slowly to write an absolute coordinate from visual tokens, yet a contact
point lies on the object's surface, and the cloud the model reads is that surface. So at each
contact-position bin the model may also *point*: attention from the current state over every
input point gives weights alpha_i, and the bins of the axis being written get the mass
``sum_i alpha_i K(bin | p_i)``, a Gaussian of width ``sigma`` around each point's coordinate
(pointer-generator style, See et al. 2017). A gate mixes that with the LM's own distribution,
so a position off the cloud can still be written. At the y and z bins the weights are also
multiplied by how well each point agrees with the coordinates already written, so the three
bins of a contact describe one point of the cloud: ``p(x, y, z) = sum_i alpha_i K(x|p_i) K(y|p_i)
K(z|p_i)``.

The token format is unchanged: the pointer only changes the probabilities of the position-bin
tokens, so decoding, steering, the grammar and every layout work as before, and a decoded
contact is still the bin centre the model wrote.

Each point's key is built from the contextual state of the visual token whose centre is
nearest to it (the LM's last layer at that token) and from the point's own coordinates, so
points of one patch can still be told apart.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

NO_AXIS = -1
RBF_COUNT, RBF_SPAN = 16, 0.24  # metres: the distance features of the relative pointer


def pointer_state(
    ids: torch.Tensor, pos_lookup: torch.Tensor, is_link: torch.Tensor
) -> torch.Tensor:
    """(B, L) token ids → (B, L, 3) ``[axis, x bin, y bin]`` of the token that comes *next*.

    ``axis`` is 0/1/2 where the next token may be a contact position's x/y/z bin (after a link
    token; after a link and one bin; after a link and two bins), else -1; the bins are those
    already written for that contact (-1 where none). ``pos_lookup`` (V,) maps a position-bin
    token id to its bin (-1 for other ids); ``is_link`` (V,) marks the link tokens.
    """
    ids = ids.long()
    pos = pos_lookup[ids]  # (B, L)
    link = is_link[ids]
    b, n = ids.shape
    none = torch.full((b, 1), NO_AXIS, dtype=torch.long, device=ids.device)
    no_link = torch.zeros((b, 1), dtype=torch.bool, device=ids.device)
    pos1 = torch.cat([none, pos[:, :-1]], dim=1)  # the token before
    link1 = torch.cat([no_link, link[:, :-1]], dim=1)
    link2 = torch.cat([no_link, no_link, link[:, :-2]], dim=1)[:, :n]
    axis = torch.full_like(ids, NO_AXIS)
    bx = torch.full_like(ids, NO_AXIS)
    by = torch.full_like(ids, NO_AXIS)
    axis[link] = 0
    second = (pos >= 0) & link1
    axis[second] = 1
    bx[second] = pos[second]
    third = (pos >= 0) & (pos1 >= 0) & link2
    axis[third] = 2
    bx[third] = pos1[third]
    by[third] = pos[third]
    return torch.stack([axis, bx, by], dim=-1)


def written_contacts(
    ids: torch.Tensor, pos_lookup: torch.Tensor, is_link: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """The contacts an answer has written so far: (B, K, 3) bins of each complete contact
    (a link and three position bins) and (B, K) the index of its last bin (-1: padding)."""
    rows = []
    for seq in ids.tolist():
        found, k = [], 0
        while k < len(seq) - 3:
            if bool(is_link[seq[k]]):
                b = [int(pos_lookup[seq[k + j]]) for j in (1, 2, 3)]
                if min(b) >= 0:
                    found.append((b, k + 3))
                    k += 4
                    continue
            k += 1
        rows.append(found)
    return _contact_tensors(rows, ids.device)


def _contact_tensors(rows: list[list[tuple[list[int], int]]], device) -> tuple:
    """Each row's (bins, last index) contacts → padded (B, K, 3) bins and (B, K) ends (-1)."""
    n = max(1, max(len(r) for r in rows))
    bins = torch.zeros((len(rows), n, 3), dtype=torch.long, device=device)
    end = torch.full((len(rows), n), -1, dtype=torch.long, device=device)
    for i, found in enumerate(rows):
        for j, (b, e) in enumerate(found):
            bins[i, j] = torch.tensor(b)
            end[i, j] = e
    return bins, end


class WrittenContactTracker:
    """:func:`written_contacts` kept up to date one token at a time, for decoding: a contact is
    a link token followed by three position bins, and no two such runs overlap (a bin is not a
    link), so each new token completes at most the contact whose link came three tokens
    before, and the sequence is scanned once instead of at every step."""

    def __init__(self, ids: torch.Tensor, pos_lookup: torch.Tensor, is_link: torch.Tensor):
        self.pos_lookup, self.is_link = pos_lookup, is_link
        bins, end = written_contacts(ids, pos_lookup, is_link)
        self.found: list[list[tuple[list[int], int]]] = [
            [(b.tolist(), int(e)) for b, e in zip(bins[i], end[i], strict=True) if e >= 0]
            for i in range(len(ids))
        ]
        pad = torch.full((len(ids), 3), -1, dtype=torch.long, device=ids.device)
        self.last = torch.cat([pad, ids.long()], dim=1)[:, -3:]  # the three tokens before
        self.length = ids.shape[1]
        self._written: tuple[torch.Tensor, torch.Tensor] | None = None

    def step(self, tok: torch.Tensor) -> None:
        """Append one token per row (B,)."""
        tok = tok.long().to(self.last.device)
        run = torch.cat([self.last, tok[:, None]], dim=1)  # (B, 4)
        bins = self.pos_lookup[run[:, 1:].clamp(min=0)]
        done = (run[:, 0] >= 0) & self.is_link[run[:, 0].clamp(min=0)] & (bins >= 0).all(1)
        done &= (run[:, 1:] >= 0).all(1)
        for i in done.nonzero()[:, 0].tolist():
            self.found[i].append((bins[i].tolist(), self.length))
            self._written = None
        self.last = run[:, 1:]
        self.length += 1

    def written(self) -> tuple[torch.Tensor, torch.Tensor]:
        """What :func:`written_contacts` gives for the whole sequence so far."""
        if self._written is None:
            self._written = _contact_tensors(self.found, self.last.device)
        return self._written


class ContactPointer(nn.Module):
    """Mixes the LM's position-bin distribution with one copied from the input points."""

    def __init__(
        self,
        hidden: int,
        dim: int,
        sigma: float,
        bin_lo: list[float],
        bin_hi: list[float],
        pos_bin_ids: list[int],
        link_ids: list[int],
        vocab_size: int,
        coord_scale: float,
        relative: bool = False,
    ) -> None:
        super().__init__()
        self.dim = int(dim)
        self.coord_scale = float(coord_scale)
        self.query = nn.Linear(hidden, dim)
        self.key = nn.Linear(hidden, dim)
        self.key_pos = nn.Sequential(nn.Linear(3, dim), nn.GELU(), nn.Linear(dim, dim))
        self.gate = nn.Linear(hidden, 1)
        # plain floats first: under from_pretrained the module is built on the meta device,
        # and these buffers are then read back from the checkpoint
        n_bins = len(pos_bin_ids)
        width = [(h - lo) / n_bins for lo, h in zip(bin_lo, bin_hi, strict=True)]
        self.sigma = float(sigma)
        self.register_buffer("lo", torch.tensor(bin_lo, dtype=torch.float32))
        self.register_buffer("width", torch.tensor(width, dtype=torch.float32))
        centres = [[lo + (k + 0.5) * w for k in range(n_bins)] for lo, w in zip(bin_lo, width)]
        self.register_buffer("centres", torch.tensor(centres, dtype=torch.float32))  # (3, NB)
        self.register_buffer("pos_ids", torch.tensor(pos_bin_ids, dtype=torch.long))
        lookup = [NO_AXIS] * vocab_size
        for k, i in enumerate(pos_bin_ids):
            lookup[i] = k
        self.register_buffer("pos_lookup", torch.tensor(lookup, dtype=torch.long))
        link = [False] * vocab_size
        for i in link_ids:
            link[i] = True
        self.register_buffer("is_link", torch.tensor(link, dtype=torch.bool))
        # the copy's smoothing kernel per axis, in bins (the axes' bin widths differ)
        half = int(math.ceil(4 * self.sigma / min(width)))
        kernels = []
        for w in width:
            k = [math.exp(-0.5 * (o * w / self.sigma) ** 2) for o in range(-half, half + 1)]
            kernels.append([v / sum(k) for v in k])
        kernels_t = torch.tensor(kernels, dtype=torch.float32)[:, None, None]
        self.register_buffer("kernels", kernels_t)  # (3, 1, 1, 2 half + 1)
        # the gate starts mostly on the copy: the LM's own bins are the fallback
        self.gate_offset = -2.0
        # relative: the score of a point also reads its distances to the contacts written
        # before (radial basis features up to a hand's span), weighed by the current state
        self.relative = bool(relative)
        if self.relative:
            self.rel = nn.Linear(hidden, RBF_COUNT)
            step = RBF_SPAN / (RBF_COUNT - 1)
            self.register_buffer("rbf_mu", torch.tensor([k * step for k in range(RBF_COUNT)]))
            self.rbf_width = step

    def state(self, ids: torch.Tensor) -> torch.Tensor:
        return pointer_state(ids, self.pos_lookup, self.is_link)

    def contacts(
        self, ids: torch.Tensor, rows: int, tracker: WrittenContactTracker | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """What the last ``rows`` positions of ``ids`` (B, N, the whole sequence so far) see of
        the contacts written before them: (B, K, 3) points (bin centres, metres) and a
        (B, rows, K) mask, true where the contact's last bin is at or before the position.
        ``tracker`` (:meth:`tracker`, stepped with every token of ``ids`` after the first
        ones it was made from) answers without scanning ``ids`` again."""
        if tracker is not None:
            if tracker.length != ids.shape[1]:
                raise ValueError(f"contact pointer: the tracker has seen {tracker.length} "
                                 f"tokens, the sequence has {ids.shape[1]}")  # fmt: skip
            bins, end = tracker.written()
        else:
            bins, end = written_contacts(ids, self.pos_lookup, self.is_link)
        xyz = torch.stack([self.centres[a][bins[..., a]] for a in range(3)], dim=-1)
        t = torch.arange(ids.shape[1] - rows, ids.shape[1], device=ids.device)
        mask = (end[:, None, :] >= 0) & (end[:, None, :] <= t[None, :, None])
        return xyz, mask

    def tracker(self, ids: torch.Tensor) -> WrittenContactTracker:
        """A :class:`WrittenContactTracker` of the sequence ``ids`` (B, N) so far."""
        return WrittenContactTracker(ids, self.pos_lookup, self.is_link)

    def memory(
        self, points: torch.Tensor, centres: torch.Tensor, visual_hidden: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Keys (B, P, d) and coordinates (B, P, 3) of the points; ``centres`` (B, N, 3) are the
        visual tokens' centres, ``visual_hidden`` (B, N, H) their last-layer states."""
        xyz = points[..., :3].float()
        nearest = torch.cdist(xyz, centres.float()).argmin(dim=-1)  # (B, P)
        rows = torch.arange(xyz.shape[0], device=xyz.device)[:, None]
        keys = self.key(visual_hidden[rows, nearest]) + self.key_pos(xyz * self.coord_scale)
        return keys, xyz

    def forward(
        self,
        hidden: torch.Tensor,
        logits: torch.Tensor,
        state: torch.Tensor,
        memory: tuple[torch.Tensor, torch.Tensor],
        contacts: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> torch.Tensor:
        """``logits`` (B, L, V) with the rows where a position bin may come next replaced by
        the log-probabilities of the mixture (a softmax of them is the mixture itself)."""
        axis = state[..., 0]
        rows = axis >= 0
        if not bool(rows.any()):
            return logits
        keys, xyz = memory
        b_idx, t_idx = rows.nonzero(as_tuple=True)
        h = hidden[b_idx, t_idx].float()  # (M, H)
        a = axis[b_idx, t_idx]  # (M,)
        bx = state[b_idx, t_idx, 1]
        by = state[b_idx, t_idx, 2]
        q = self.query(h)  # (M, d)
        k = keys[b_idx].float()  # (M, P, d)
        p = xyz[b_idx]  # (M, P, 3)
        score = torch.einsum("md,mpd->mp", q, k) / math.sqrt(self.dim)
        if self.relative:
            if contacts is None:
                raise ValueError("contact pointer: the relative pointer needs the contacts "
                                 "written so far")  # fmt: skip
            score = score + self._relative_score(h, p, contacts, b_idx, t_idx)
        # agreement with the coordinates this contact already has
        inv = 0.5 / self.sigma**2
        has_x = bx >= 0
        if bool(has_x.any()):
            cx = self.centres[0][bx.clamp(min=0)]
            score = score - has_x[:, None] * inv * (p[..., 0] - cx[:, None]) ** 2
        has_y = by >= 0
        if bool(has_y.any()):
            cy = self.centres[1][by.clamp(min=0)]
            score = score - has_y[:, None] * inv * (p[..., 1] - cy[:, None]) ** 2
        alpha = score.softmax(dim=-1)  # (M, P)
        coord = p.gather(2, a[:, None, None].expand(-1, p.shape[1], 1))[..., 0]  # (M, P)
        n_bins = self.centres.shape[1]
        lo, width = self.lo[a], self.width[a]
        bins = ((coord - lo[:, None]) / width[:, None]).floor().long().clamp(0, n_bins - 1)
        hist = torch.zeros(len(a), n_bins, device=alpha.device).scatter_add(1, bins, alpha)
        copy = torch.empty_like(hist)
        pad = self.kernels.shape[-1] // 2
        for ax in range(3):
            sel = a == ax
            if bool(sel.any()):
                copy[sel] = F.conv1d(hist[sel][:, None], self.kernels[ax], padding=pad)[:, 0]
        copy = copy / copy.sum(dim=-1, keepdim=True).clamp_min(1e-12)
        lam = torch.sigmoid(self.gate(h)[:, 0] + self.gate_offset)  # (M,)
        logp = F.log_softmax(logits[b_idx, t_idx].float(), dim=-1) + torch.log(lam)[:, None]
        copied = torch.log(1 - lam)[:, None] + torch.log(copy.clamp_min(1e-30))
        logp[:, self.pos_ids] = torch.logaddexp(logp[:, self.pos_ids], copied)
        out = logits.clone()
        out[b_idx, t_idx] = logp.to(out.dtype)
        return out

    def _relative_score(self, h, p, contacts, b_idx, t_idx) -> torch.Tensor:
        """(M, P): each point's distances to the contacts each row has seen, as radial basis
        features summed over those contacts, dotted with weights read off the row's state.

        The features depend on the sequence, not the row, so they are computed once per
        sequence and contact (B·K·P·R, not M·K·P·R, exponentials): the rows of one sequence
        see prefixes of the same contacts, and a row's score is its seen-mask and weights
        against them, one matrix product per sequence."""
        xyz, mask = contacts
        seen = mask[b_idx, t_idx].float()  # (M, K)
        w = self.rel(h)  # (M, R)
        score = torch.zeros(p.shape[:2], device=p.device, dtype=w.dtype)
        for b in torch.unique(b_idx).tolist():
            rows = (b_idx == b).nonzero()[:, 0]
            cols = seen[rows].any(0).nonzero()[:, 0]  # contacts some row of b has seen
            if len(cols) == 0:
                continue
            pts = p[rows[0]]  # (P, 3): every row of b reads the same points
            d = (pts[:, None, :] - xyz[b, cols].float()[None]).norm(dim=-1)  # (P, K')
            rbf = torch.exp(-0.5 * ((d[..., None] - self.rbf_mu) / self.rbf_width) ** 2)
            a = seen[rows][:, cols, None] * w[rows][:, None, :]  # (M_b, K', R)
            score[rows] = a.reshape(len(rows), -1) @ rbf.reshape(len(pts), -1).T
        return score
