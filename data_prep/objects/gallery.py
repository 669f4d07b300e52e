"""A grid picture of procedural objects, each shaded and coloured by its parts.

Drawn with matplotlib's 3-D polygons (no OpenGL), so it renders on any machine; the panels
share one scale, so sizes compare across families.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from data_prep.objects.procedural import generate_object
from dexter_lm.io.atomic import atomic_write_bytes

_LIGHT = np.array([0.35, -0.55, 0.75]) / np.linalg.norm([0.35, -0.55, 0.75])
_ELEV, _AZIM = 22.0, -58.0  # degrees: the camera of every panel
_VIEW = np.array(
    [
        np.cos(np.radians(_ELEV)) * np.cos(np.radians(_AZIM)),
        np.cos(np.radians(_ELEV)) * np.sin(np.radians(_AZIM)),
        np.sin(np.radians(_ELEV)),
    ]
)  # towards the camera
_PALETTE = np.array(
    [
        [0.86, 0.55, 0.30],
        [0.33, 0.56, 0.78],
        [0.45, 0.70, 0.40],
        [0.80, 0.40, 0.50],
        [0.60, 0.50, 0.78],
        [0.85, 0.75, 0.35],
        [0.45, 0.72, 0.72],
        [0.62, 0.62, 0.62],
    ]
)


def render_gallery(
    families: list[str], seeds: list[int], out: str | Path, columns: int = 8, dpi: int = 110
) -> int:
    """Draw ``families`` × ``seeds`` objects into the PNG ``out``; returns how many."""
    # matplotlib only when drawing; its file backend must be chosen before pyplot loads
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    objects = [generate_object(f, s) for f in families for s in seeds]
    half = max(float(np.max(o.mesh.extents)) for o in objects) / 2
    rows = -(-len(objects) // columns)
    fig = plt.figure(figsize=(1.9 * columns, 2.0 * rows))
    for k, obj in enumerate(objects):
        ax = fig.add_subplot(rows, columns, k + 1, projection="3d")
        mesh = obj.mesh
        # only the faces turned towards the camera: matplotlib sorts polygons by depth one
        # by one, so hidden faces would show through
        front = mesh.face_normals @ _VIEW > 0
        shade = 0.45 + 0.55 * np.clip(mesh.face_normals[front] @ _LIGHT, 0, 1)
        base = _PALETTE[np.asarray(obj.face_parts)[front] % len(_PALETTE)]
        poly = Poly3DCollection(
            mesh.triangles[front], facecolors=base * shade[:, None], linewidths=0
        )
        ax.add_collection3d(poly)
        for set_lim in (ax.set_xlim, ax.set_ylim, ax.set_zlim):
            set_lim(-half, half)
        ax.set_box_aspect((1, 1, 1))
        ax.view_init(elev=_ELEV, azim=_AZIM)
        ax.set_axis_off()
        size = float(np.max(mesh.extents)) * 100
        ax.set_title(f"{obj.object_id}\n{size:.0f} cm", fontsize=7, pad=-4)
    fig.suptitle("procedural object families (colour = part label, one shared scale)", y=0.995)
    fig.tight_layout(pad=0.2)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out, buf.getvalue())
    return len(objects)
