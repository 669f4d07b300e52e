"""Set metrics, computed per object over all its judged grasps (and reference grasps if given).

- ``diversity``: std of root translation (m, mean over axes), root rotation (rad, std of the
  rotation vectors, mean over axes) and joints (rad, mean over the 22); and the share of joint
  variance explained by the first 3 principal components (DexGraspBench-style PCA; lower =
  more diverse);
- ``chamfer`` (reference): symmetric mean nearest-neighbour distance (cm) between the hand
  surface points (``HandSurface``, 16 per link) of a grasp and a reference: the reference with
  the same ``grasp_id`` when there is one, else the nearest reference on the same object;
- ``contact_map`` (reference): object surface points get a contact value
  ``1 − 2(sigmoid(100·d) − 0.5)`` (d: distance to the hand's surface points, GraspTTA's map);
  the distance between two maps is the mean absolute difference; paired as for Chamfer;
- ``coverage`` (reference): share of reference grasps with a generated grasp within a Chamfer
  of 1 cm (DexFuncGrasp's coverage rate, with hand-point Chamfer as the distance);
- ``pfid`` (reference): Fréchet distance between Gaussian fits of point-cloud features of the
  generated and reference hands (points in the object frame). The default feature network is
  NOT the paper's (P-FID uses Point-E's pretrained PointNet++): it is a fixed, seeded
  random-weight PointNet (shared MLP 3→64→128, max pool), which ranks distribution shifts but
  whose values are not comparable to published P-FID. Pass ``feature_fn`` to plug in another.

Each function takes ``(gen_qpos (N, 29), ref (M, 29) or None, gen_ids, ref_ids, helper)``.

torch (and the hand kinematics built on it) is imported inside the functions that use it:
``dexter eval`` builds its parser from this registry (a ``--no-NAME`` switch per metric), and
a mistyped option or a missing file should be reported without paying torch's import.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
from scipy import linalg
from scipy.spatial.transform import Rotation

from eval.metrics.registry import register

if TYPE_CHECKING:
    import torch

COVERAGE_THRESHOLD_CM = 1.0
EXACT = "donot_use_mm_for_euclid_dist"  # exact zeros for equal clouds


class SetHelper:
    """Lazily built shared pieces: hand kinematics, hand surface points, object points."""

    def __init__(self, pieces=None, feature_fn: Callable | None = None) -> None:
        self.pieces = pieces
        self.feature_fn = feature_fn or random_pointnet_features
        self._kin = self._surface = self._obj_points = None

    def hand_points(self, qpos: np.ndarray) -> torch.Tensor:  # (B, P, 3) float64
        import torch  # lazily, with the kinematics: see the module's note

        from dexter_lm.hand.kinematics import HandKinematics
        from dexter_lm.hand.surface import HandSurface

        if self._kin is None:
            self._kin = HandKinematics()
            self._surface = HandSurface.sample(points_per_link=16, seed=0)
        q = qpos.copy()
        q[:, 3:7] /= np.linalg.norm(q[:, 3:7], axis=1, keepdims=True)
        with torch.no_grad():
            return self._surface.world_points(q, self._kin).double()

    def object_points(self, n: int = 1024) -> torch.Tensor:
        if self._obj_points is None:
            import torch  # lazily: see the module's note
            import trimesh

            meshes = [trimesh.Trimesh(v, f).convex_hull for v, f in self.pieces]
            mesh = trimesh.util.concatenate(meshes)
            pts, _ = trimesh.sample.sample_surface(mesh, n, seed=0)
            self._obj_points = torch.as_tensor(pts, dtype=torch.float64)
        return self._obj_points


def _chamfer_matrix(a: torch.Tensor, b: torch.Tensor, chunk: int = 64) -> np.ndarray:
    """(N, P, 3), (M, P, 3) → (N, M) symmetric mean NN distance."""
    import torch  # lazily: see the module's note

    out = np.zeros((len(a), len(b)))
    for i in range(0, len(a), chunk):
        ai = a[i : i + chunk]
        for j in range(0, len(b), chunk):
            bj = b[j : j + chunk]
            d = torch.cdist(ai[:, None], bj[None], compute_mode=EXACT)  # (n, m, P, P)
            out[i : i + chunk, j : j + chunk] = (
                (d.min(-1).values.mean(-1) + d.min(-2).values.mean(-1)) / 2
            ).numpy()
    return out


def _pairing(gen_ids, ref_ids, dist: np.ndarray) -> np.ndarray:
    """Per generated grasp: the distance to its same-id reference, else the nearest one."""
    index = {r: j for j, r in enumerate(ref_ids)}
    return np.array([dist[i, index[g]] if g in index else dist[i].min()
                     for i, g in enumerate(gen_ids)])  # fmt: skip


@register("diversity", "set", "std of root translation/rotation/joints; PCA top-3 variance share")
def diversity(gen, ref, gen_ids, ref_ids, helper: SetHelper) -> dict:
    if len(gen) < 2:
        return {}
    rotvec = Rotation.from_quat(gen[:, [4, 5, 6, 3]]).as_rotvec()
    joints = gen[:, 7:]
    centred = joints - joints.mean(0)
    sv = np.linalg.svd(centred, compute_uv=False) ** 2
    share = float(sv[:3].sum() / sv.sum()) if sv.sum() > 0 else 1.0
    return {
        "std_translation_m": float(gen[:, :3].std(0).mean()),
        "std_rotation_rad": float(rotvec.std(0).mean()),
        "std_joints_rad": float(joints.std(0).mean()),
        "pca_top3_variance_share": share,
    }


@register("chamfer", "set", "hand surface Chamfer to the paired/nearest reference (cm)", True)
def chamfer(gen, ref, gen_ids, ref_ids, helper: SetHelper) -> dict:
    d = _chamfer_matrix(helper.hand_points(gen), helper.hand_points(ref)) * 100
    helper.chamfer_cm = d
    return {"chamfer_cm": float(_pairing(gen_ids, ref_ids, d).mean())}


@register("coverage", "set", "share of references with a generated grasp within 1 cm", True)
def coverage(gen, ref, gen_ids, ref_ids, helper: SetHelper) -> dict:
    d = getattr(helper, "chamfer_cm", None)
    if d is None:
        d = _chamfer_matrix(helper.hand_points(gen), helper.hand_points(ref)) * 100
    return {"coverage": float(np.mean(d.min(0) < COVERAGE_THRESHOLD_CM))}


def contact_maps(hand_pts: torch.Tensor, obj_pts: torch.Tensor) -> torch.Tensor:
    """(B, P, 3) hand points, (K, 3) object points → (B, K) contact values in [0, 1]."""
    import torch  # lazily: see the module's note

    obj = obj_pts[None].expand(len(hand_pts), -1, -1)
    d = torch.cdist(obj, hand_pts, compute_mode=EXACT).min(-1).values
    return 1 - 2 * (torch.sigmoid(100 * d) - 0.5)


@register("contact_map", "set", "mean |contact map difference| to the paired/nearest reference",
          True)  # fmt: skip
def contact_map(gen, ref, gen_ids, ref_ids, helper: SetHelper) -> dict:
    import torch  # lazily: see the module's note

    obj = helper.object_points()
    cg = contact_maps(helper.hand_points(gen), obj)
    cr = contact_maps(helper.hand_points(ref), obj)
    dist = torch.cdist(cg, cr, p=1).numpy() / obj.shape[0]
    return {"contact_map_distance": float(_pairing(gen_ids, ref_ids, dist).mean())}


_PN_WEIGHTS: dict[str, torch.Tensor] = {}


def random_pointnet_features(points: torch.Tensor) -> torch.Tensor:
    """(B, P, 3) → (B, 128): fixed seeded random PointNet (NOT the paper's P-FID network)."""
    import torch  # lazily: see the module's note

    if not _PN_WEIGHTS:
        g = torch.Generator().manual_seed(0)
        _PN_WEIGHTS["w1"] = torch.randn(3, 64, generator=g) / 3**0.5
        _PN_WEIGHTS["w2"] = torch.randn(64, 128, generator=g) / 64**0.5
    # coordinates in decimetres so the random layers see O(1) inputs
    h = torch.relu((points * 10) @ _PN_WEIGHTS["w1"])
    return torch.relu(h @ _PN_WEIGHTS["w2"]).max(1).values


def frechet_distance(a: np.ndarray, b: np.ndarray) -> float:
    mu1, mu2 = a.mean(0), b.mean(0)
    s1, s2 = np.cov(a, rowvar=False), np.cov(b, rowvar=False)
    with warnings.catch_warnings():
        # few samples against many feature dims: singular covariances are the normal case
        warnings.simplefilter("ignore")
        covmean = linalg.sqrtm(s1 @ s2)
    if isinstance(covmean, tuple):  # older SciPy returns (sqrtm, error) with disp=False
        covmean = covmean[0]
    covmean = np.nan_to_num(np.asarray(covmean).real)
    return float(((mu1 - mu2) ** 2).sum() + np.trace(s1 + s2 - 2 * covmean))


@register("pfid", "set", "Fréchet distance of point features vs reference (default: random "
          "PointNet, not the paper's)", True)  # fmt: skip
def pfid(gen, ref, gen_ids, ref_ids, helper: SetHelper) -> dict:
    if len(gen) < 2 or len(ref) < 2:
        return {}
    import torch  # lazily: see the module's note

    with torch.no_grad():
        fg = helper.feature_fn(helper.hand_points(gen).float()).double().numpy()
        fr = helper.feature_fn(helper.hand_points(ref).float()).double().numpy()
    return {"pfid": frechet_distance(fg, fr)}
