"""The training loss on the answer tokens, with ordinal (HL-Gauss) targets for bin tokens.

With one-hot cross-entropy over 256 bins, a guess 20 bins off gets no more credit than one 100
bins off, so a small model learns a number's neighbourhood slowly. HL-Gauss (Imani & White
2018; Farebrother et al. 2024) replaces the one-hot target of a bin token by the mass a
Gaussian of width ``sigma`` bins, centred on the true bin's centre, puts on each bin of the
same kind (position bins, or action bins): neighbouring bins share the credit. Every other
token (links, delimiters, end of turn) keeps its one-hot target. The loss is the mean over the
answer tokens, as the model's own cross-entropy is, and equals it at ``sigma = 0``.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F

IGNORE_INDEX = -100


def gaussian_bin_targets(index: torch.Tensor, n_bins: int, sigma: float) -> torch.Tensor:
    """(M,) true bins → (M, n_bins) HL-Gauss targets: the mass of N(index + 0.5, sigma²) on
    each bin [j, j + 1), renormalised over the bins."""
    edges = torch.arange(n_bins + 1, dtype=torch.float32, device=index.device)
    z = (edges[None, :] - (index.float()[:, None] + 0.5)) / (sigma * 2**0.5)
    cdf = 0.5 * (1 + torch.erf(z))
    mass = cdf[:, 1:] - cdf[:, :-1]
    return mass / mass.sum(dim=1, keepdim=True).clamp_min(1e-12)


def answer_loss(
    logits: torch.Tensor,
    labels: torch.Tensor,
    bin_families: Sequence[Sequence[int]] = (),
    sigma: float = 0.0,
) -> torch.Tensor:
    """Next-token loss: ``logits[:, t]`` (B, L, V) predicts ``labels[:, t + 1]`` (B, L),
    -100 = no loss. ``bin_families``: the token ids of each kind of bin, in bin order."""
    logits = logits[:, :-1].float()
    target = labels[:, 1:].to(logits.device)
    keep = target != IGNORE_INDEX
    logp = F.log_softmax(logits[keep], dim=-1)  # (M, V)
    t = target[keep]
    per_token = -logp.gather(1, t[:, None])[:, 0]
    if sigma > 0:
        for family in bin_families:
            ids = torch.as_tensor(list(family), dtype=torch.long, device=logp.device)
            lookup = torch.full((logp.shape[1],), -1, dtype=torch.long, device=logp.device)
            lookup[ids] = torch.arange(len(ids), device=logp.device)
            index = lookup[t]
            sel = index >= 0
            if sel.any():
                soft = gaussian_bin_targets(index[sel], len(ids), sigma)
                per_token[sel] = -(soft * logp[sel][:, ids]).sum(dim=1)
    if per_token.numel() == 0:
        return logits.sum() * 0.0
    return per_token.mean()
