"""Small geometric helpers shared by the refinement steps."""

from __future__ import annotations

import functools
from dataclasses import replace

import numpy as np
import torch

from dexter_lm.geometry.normals import estimate_normals  # noqa: F401  (re-exported)
from dexter_lm.grasp.rotation import axis_angle_to_quat, quat_multiply, quat_to_matrix
from dexter_lm.hand.templates import TEMPLATES, GraspTemplate


def axis_angle_matrix(v: torch.Tensor) -> torch.Tensor:
    """(B, 3) rotation vectors → (B, 3, 3) (Rodrigues, differentiable, safe at zero)."""
    theta = v.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    k = v / theta
    K = torch.zeros(*v.shape[:-1], 3, 3, dtype=v.dtype)
    K[..., 0, 1], K[..., 0, 2] = -k[..., 2], k[..., 1]
    K[..., 1, 0], K[..., 1, 2] = k[..., 2], -k[..., 0]
    K[..., 2, 0], K[..., 2, 1] = -k[..., 1], k[..., 0]
    s, c = torch.sin(theta)[..., None], torch.cos(theta)[..., None]
    eye = torch.eye(3, dtype=v.dtype).expand_as(K)
    return eye + s * K + (1 - c) * (K @ K)


def turned_about(R: torch.Tensor, t: torch.Tensor, turn: torch.Tensor, local: torch.Tensor):
    """Palm rotation and position after turning the hand by ``turn`` about the point that is
    ``local`` in the palm frame (that point stays where it is)."""
    pivot = local @ R.T + t
    R = turn @ R
    return R, pivot - R @ local


def moved(q: np.ndarray, step: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """``q`` with its palm moved rigidly by ``step`` = (v, w): x → centre + Rot(w)(x − centre)
    + v (joints unchanged)."""
    turn = axis_angle_to_quat(step[3:])
    out = q.copy()
    out[:3] = centre + quat_to_matrix(turn) @ (q[:3] - centre) + step[:3]
    out[3:7] = quat_multiply(turn, q[3:7])
    return out


def self_depth(res, shape) -> np.ndarray:
    """Per-link depth in another finger (zeros where the query did not compute it)."""
    got = res.self_penetration_link
    return np.zeros(shape) if got is None else np.asarray(got).reshape(shape)


@functools.cache
def _templates() -> tuple[list[GraspTemplate], np.ndarray]:
    templates = list(TEMPLATES.values())
    return templates, np.stack([t.close for t in templates])


def nearest_template(q: np.ndarray) -> tuple[GraspTemplate, GraspTemplate]:
    """The grasp-type template whose closed pose is nearest ``q``'s joints, and the same
    template closing every finger (settle and polish close all five)."""
    templates, closed = _templates()
    nearest = templates[int(np.argmin(np.abs(closed - q[7:]).sum(1)))]
    return nearest, replace(nearest, fingers=("ff", "mf", "rf", "lf", "th"))
