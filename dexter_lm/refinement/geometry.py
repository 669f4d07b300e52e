"""Small geometric helpers shared by the refinement steps."""

from __future__ import annotations

import functools
from dataclasses import replace

import numpy as np
import torch
from scipy.spatial import cKDTree

from dexter_lm.grasp.rotation import axis_angle_to_quat, quat_multiply, quat_to_matrix
from dexter_lm.hand.templates import TEMPLATES, GraspTemplate


def estimate_normals(points: np.ndarray, k: int = 16) -> np.ndarray:
    """Unit normals of a cloud by local PCA, turned away from the cloud's centre."""
    pts = np.asarray(points, dtype=np.float64)
    _, idx = cKDTree(pts).query(pts, k=min(k, len(pts)))
    nb = pts[idx] - pts[idx].mean(axis=1, keepdims=True)
    _, _, vt = np.linalg.svd(nb, full_matrices=False)
    n = vt[:, -1]
    flip = np.sum(n * (pts - pts.mean(axis=0)), axis=1) < 0
    n[flip] *= -1
    return n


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
