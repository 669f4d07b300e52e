"""Offscreen MuJoCo renders of grasps (``MUJOCO_GL=egl``): two views per grasp in one PNG.

The cameras look at a point between the palm and the object centre: one from the side of the
hand (along the palm's x axis, a little behind it), one from beyond the fingertips, so the
fingers wrapping the object are visible in at least one of them.
"""

from __future__ import annotations

from pathlib import Path

import mujoco  # its GL backend is chosen by the eval package's __init__ (EGL by default)
import numpy as np

from dexter_lm.geometry.convex_obj import load_convex_pieces
from dexter_lm.grasp.rotation import quat_to_matrix
from eval.scene import GraspScene, SimOptions


def _camera(lookat: np.ndarray, offset_dir: np.ndarray, distance: float):
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = lookat
    f = -offset_dir / np.linalg.norm(offset_dir)  # from the camera towards the target
    cam.elevation = float(np.degrees(np.arcsin(np.clip(f[2], -1, 1))))
    cam.azimuth = float(np.degrees(np.arctan2(f[1], f[0])))
    cam.distance = distance
    return cam


def render_grasp(scene, qpos: np.ndarray, size: int = 400) -> np.ndarray:
    """(29,) grasp in ``scene`` (built with visual meshes) → (size, 2·size, 3) uint8 image."""
    m, d = scene.model, scene.data
    scene.reset(np.asarray(qpos, dtype=np.float64))
    mujoco.mj_forward(m, d)
    verts = np.concatenate([v for v, _ in scene.pieces])
    centre = (verts.min(0) + verts.max(0)) / 2
    palm = np.asarray(qpos[:3])
    rot = quat_to_matrix(np.asarray(qpos[None, 3:7]))[0]
    lookat = 0.6 * centre + 0.4 * palm
    radius = max(np.linalg.norm(verts - lookat, axis=1).max(), np.linalg.norm(palm - lookat))
    distance = 2.4 * radius + 0.12
    views = (rot[:, 0] + 0.4 * rot[:, 1] + 0.3 * rot[:, 2], rot[:, 2] - 0.8 * rot[:, 1])
    option = mujoco.MjvOption()
    option.geomgroup[:] = [1, 1, 1, 0, 0, 0]  # visual meshes and the object, no collision hulls
    images = []
    with mujoco.Renderer(m, size, size) as renderer:
        for v in views:
            renderer.update_scene(d, camera=_camera(lookat, v, distance), scene_option=option)
            images.append(renderer.render().copy())
    return np.concatenate(images, axis=1)


def render_records(
    items, records: list[dict], out_dir: str | Path, k: int, sim_options=None
) -> list[Path]:
    """Render the first ``k`` judged grasps (successes and failures alternating if possible)."""
    # matplotlib only when rendering; its file backend must be chosen before pyplot loads
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir) / "renders"
    out_dir.mkdir(parents=True, exist_ok=True)
    by_id = {it.grasp_id: it for it in items}
    ok = [r for r in records if r.get("success") and r["grasp_id"] in by_id]
    bad = [r for r in records if not r.get("success") and r["grasp_id"] in by_id
           and r.get("reason") not in ("non_finite", "bad_shape")]  # fmt: skip
    chosen = []
    while len(chosen) < k and (ok or bad):
        for pool in (ok, bad):
            if pool and len(chosen) < k:
                chosen.append(pool.pop(0))
    scenes: dict = {}
    paths = []
    for rec in chosen:
        item = by_id[rec["grasp_id"]]
        key = item.scene_key
        if key not in scenes:
            opts = sim_options or SimOptions(visual_meshes=True)
            scenes[key] = GraspScene(load_convex_pieces(*key), opts)
        img = render_grasp(scenes[key], item.qpos)
        fig, ax = plt.subplots(figsize=(img.shape[1] / 100, img.shape[0] / 100 + 0.3), dpi=100)
        ax.imshow(img)
        ax.axis("off")
        verdict = "held" if rec.get("success") else f"failed ({rec.get('reason')})"
        ax.set_title(f"{rec['grasp_id']}: {verdict}", fontsize=9)
        fig.tight_layout(pad=0.2)
        safe = "".join(c if c.isalnum() or c in "-_" else "_" for c in rec["grasp_id"])
        path = out_dir / f"{safe}.png"
        fig.savefig(path)
        plt.close(fig)
        paths.append(path)
    return paths
