"""Point-cloud encoders: (B, P, 3) points → (B, N, C) visual tokens.

The default, :class:`GroupedPointNetEncoder`, trains from scratch on a CPU: farthest-point
sampling picks N centres, each centre gathers its k nearest points, a shared mini-PointNet
(per-point MLP, max-pool) embeds each group in the centre's frame, and an MLP of the centre's
coordinates adds where the group sits. No transformer here: the LM's bidirectional prefix
attention mixes the visual tokens.

Plugging in a pretrained encoder (PartField, Uni3D, ...): subclass :class:`PointEncoder`
(``forward(points) -> (B, N, out_dim)``, attribute ``out_dim``), add it to ``POINT_ENCODERS`` and
to ``configuration_dexter.POINT_ENCODER_TYPES``; the projector maps ``out_dim`` to the LM width.
"""

from __future__ import annotations

import torch
from torch import nn

from dexter_lm.modeling.configuration_dexter import DexterPointEncoderConfig


def farthest_point_sample(points: torch.Tensor, n: int) -> torch.Tensor:
    """Indices (B, n) of n farthest-point-sampled centres of ``points`` (B, P, 3).

    Deterministic: starts from point 0 (the processor has already shuffled the cloud).
    """
    b, p, _ = points.shape
    if n > p:
        raise ValueError(f"points: need at least {n} points for {n} centres, got {p}")
    idx = torch.zeros(b, n, dtype=torch.long, device=points.device)
    dist = torch.full((b, p), float("inf"), device=points.device, dtype=points.dtype)
    farthest = torch.zeros(b, dtype=torch.long, device=points.device)
    rows = torch.arange(b, device=points.device)
    for i in range(n):
        idx[:, i] = farthest
        centre = points[rows, farthest].unsqueeze(1)  # (B, 1, 3)
        dist = torch.minimum(dist, ((points - centre) ** 2).sum(-1))
        farthest = dist.argmax(-1)
    return idx


def knn_group(
    points: torch.Tensor, centres: torch.Tensor, k: int, extra: torch.Tensor | None = None
) -> torch.Tensor:
    """The k nearest points (B, N, k, 3) of each centre (B, N, 3), relative to the centre;
    with ``extra`` (B, P, F) per-point features (normals), those of the same neighbours are
    appended: (B, N, k, 3 + F)."""
    k = min(k, points.shape[1])
    d = torch.cdist(centres, points)  # (B, N, P)
    nn_idx = d.topk(k, dim=-1, largest=False).indices  # (B, N, k)
    b = points.shape[0]
    rows = torch.arange(b, device=points.device)[:, None, None]
    grouped = points[rows, nn_idx] - centres.unsqueeze(2)  # (B, N, k, 3)
    if extra is None:
        return grouped
    return torch.cat([grouped, extra[rows, nn_idx]], dim=-1)


class PointEncoder(nn.Module):
    """Interface: ``forward(points (B, P, 3) float) -> tokens (B, num_tokens, out_dim)``;
    ``forward(points, return_centres=True)`` also gives each token's centre (B, N, 3), which
    the contact pointer needs (an encoder without centres cannot serve a pointer model)."""

    out_dim: int
    num_tokens: int


class GroupedPointNetEncoder(PointEncoder):
    def __init__(self, config: DexterPointEncoderConfig):
        super().__init__()
        self.num_tokens = int(config.num_tokens)
        self.group_size = int(config.group_size)
        self.coord_scale = float(config.coord_scale)
        self.out_dim = int(config.hidden_size)
        self.in_features = int(getattr(config, "in_features", 3))
        dims = [self.in_features, *config.pointnet_dims]
        layers: list[nn.Module] = []
        for a, b in zip(dims[:-1], dims[1:]):
            layers += [nn.Linear(a, b), nn.LayerNorm(b), nn.GELU()]
        self.point_mlp = nn.Sequential(*layers)
        self.group_proj = nn.Linear(dims[-1], self.out_dim)
        self.pos_mlp = nn.Sequential(
            nn.Linear(3, self.out_dim), nn.GELU(), nn.Linear(self.out_dim, self.out_dim)
        )
        self.norm = nn.LayerNorm(self.out_dim)

    def forward(self, points: torch.Tensor, return_centres: bool = False):
        """Visual tokens (B, N, C); with ``return_centres`` also their centres (B, N, 3), in
        the points' own units."""
        c = self.in_features
        if points.ndim != 3 or points.shape[-1] != c:
            raise ValueError(f"points: expected shape (B, P, {c}), got {tuple(points.shape)}")
        x = points[..., :3].float() * self.coord_scale  # (B, P, 3)
        with torch.no_grad():
            idx = farthest_point_sample(x, self.num_tokens)  # (B, N)
        centres = x[torch.arange(x.shape[0], device=x.device)[:, None], idx]  # (B, N, 3)
        extra = points[..., 3:].float() if c > 3 else None  # (B, P, 3) normals
        groups = knn_group(x, centres, self.group_size, extra)  # (B, N, k, c)
        feats = self.point_mlp(groups).amax(dim=2)  # (B, N, dims[-1])
        tokens = self.norm(self.group_proj(feats) + self.pos_mlp(centres))  # (B, N, C)
        return (tokens, centres / self.coord_scale) if return_centres else tokens


POINT_ENCODERS: dict[str, type[PointEncoder]] = {"pointnet_groups": GroupedPointNetEncoder}


def build_point_encoder(config: DexterPointEncoderConfig) -> PointEncoder:
    return POINT_ENCODERS[config.encoder_type](config)
