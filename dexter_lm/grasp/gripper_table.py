"""The gripper table: parallel-gripper grasps converted from dexterous ones (``dexter convert``).

One row per converted grasp, in the object frame of its object (metres), as parquet or JSON:

| column | type | meaning |
|---|---|---|
| `grasp_id` | string | the dexterous grasp it was converted from |
| `object_id` | string | object name |
| `object_path` | string | the object's convex-pieces OBJ (as in the grasp table) |
| `object_scale` | float64 | the mesh is multiplied by this |
| `grasp_type` | string, nullable | the grasp's Feix type (null: its opposition was inferred) |
| `opposition` | string | `pad` (thumb against fingers) or `palm` (palm against fingers) |
| `position` | list<float64>[3] | the point between the jaws |
| `rotation` | list<float64>[4] | unit quaternion w, x, y, z (axes below) |
| `width` | float64 | jaw opening at the contacts, \\|OP1 OP2\\| (m) |
| `score` | float64 | antipodal alignment in [0, 1] (1: both normals along the axis) |
| `op1`, `op2` | list<float64>[3] | the opposition points (OP1: the thumb's or palm's side) |
| `angle_deg` | float64 | closing axis vs the grasp's own opposition direction |
| `centre_offset` | float64 | gripper centre vs the grasp's own centre (m) |

The rotation's matrix has as columns x, the closing axis (from the OP1 jaw to the OP2 jaw),
y = z × x, and z, the approach axis (pointing from the gripper towards the object).

Parquet tables carry ``dexter_lm.gripper_table_version`` in their metadata; a JSON file is
``{"schema": "dexter_lm.gripper_table/1", "frame": …, "axes": …, "grasps": [row, …]}``.
See :mod:`dexter_lm.grasp.opposition` for how each value is found.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from dexter_lm.grasp.opposition import Conversion, GripperPose
from dexter_lm.grasp.table import GraspTable
from dexter_lm.io.atomic import atomic_path, atomic_write_text

VERSION = "1"
JSON_SCHEMA = f"dexter_lm.gripper_table/{VERSION}"
AXES = ("rotation columns: x = closing axis (OP1 jaw to OP2 jaw), y = z cross x, "
        "z = approach axis (towards the object); position = between the jaws")  # fmt: skip
FRAME = "object (mesh x scale at the origin), metres"

_XYZ = pa.list_(pa.float64(), 3)
SCHEMA = pa.schema(
    [
        ("grasp_id", pa.string()),
        ("object_id", pa.string()),
        ("object_path", pa.string()),
        ("object_scale", pa.float64()),
        ("grasp_type", pa.string()),
        ("opposition", pa.string()),
        ("position", _XYZ),
        ("rotation", pa.list_(pa.float64(), 4)),
        ("width", pa.float64()),
        ("score", pa.float64()),
        ("op1", _XYZ),
        ("op2", _XYZ),
        ("angle_deg", pa.float64()),
        ("centre_offset", pa.float64()),
    ],
    metadata={"dexter_lm.gripper_table_version": VERSION, "dexter_lm.axes": AXES},
)
COLUMNS = tuple(SCHEMA.names)


def _plain(value):
    if isinstance(value, np.ndarray):
        return [float(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def write_gripper_table(path: str | Path, rows: list[dict]) -> Path:
    """Write rows (dicts with :data:`COLUMNS`) as ``.parquet`` or ``.json`` (by the suffix),
    atomically."""
    path = Path(path)
    rows = [{k: _plain(r[k]) for k in COLUMNS} for r in rows]
    suffix = path.suffix.lower()
    if suffix == ".json":
        doc = {"schema": JSON_SCHEMA, "frame": FRAME, "axes": AXES, "grasps": rows}
        atomic_write_text(path, json.dumps(doc, indent=1) + "\n")
    elif suffix == ".parquet":
        columns = {k: [r[k] for r in rows] for k in COLUMNS}
        with atomic_path(path, suffix=".parquet") as tmp:
            pq.write_table(pa.table(columns, schema=SCHEMA), tmp, write_page_checksum=True)
    else:
        raise ValueError(f"{path}: a gripper table is .parquet or .json, not {suffix!r}")
    return path


def read_gripper_table(path: str | Path) -> list[dict]:
    """The rows of a gripper table (parquet or JSON), each with :data:`COLUMNS`."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"gripper table not found: {path}")
    suffix = path.suffix.lower()
    if suffix == ".json":
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise ValueError(f"{path}: not a JSON gripper table ({err})") from None
        if not isinstance(doc, dict) or doc.get("schema") != JSON_SCHEMA:
            raise ValueError(f"{path}: not a gripper table (expected schema {JSON_SCHEMA!r})")
        rows = doc.get("grasps")
    elif suffix == ".parquet":
        try:
            arrow = pq.read_table(path, page_checksum_verification=True)
        except (pa.ArrowException, OSError) as err:
            raise ValueError(f"{path}: not a readable parquet gripper table ({err})") from None
        rows = arrow.to_pylist()
    else:
        raise ValueError(f"{path}: a gripper table is .parquet or .json, not {suffix!r}")
    if not isinstance(rows, list):
        raise ValueError(f"{path}: has no list of grasps")
    for i, r in enumerate(rows):
        missing = [k for k in ("position", "rotation", "width") if not isinstance(r, dict)
                   or r.get(k) is None]  # fmt: skip
        if missing:
            raise ValueError(f"{path}: row {i} lacks {', '.join(missing)}")
    return rows


def gripper_from_row(row: dict) -> GripperPose:
    """The :class:`GripperPose` of one gripper-table row."""
    return GripperPose.from_vector(
        [*row["position"], *row["rotation"], row["width"]], float(row.get("score") or 1.0)
    )


def pick_row(rows: list[dict], key: str, path: str | Path) -> dict:
    """The row named by ``key``: its ``grasp_id``, else its index (ValueError otherwise)."""
    for r in rows:
        if r.get("grasp_id") == key:
            return r
    try:
        i = int(key)
    except ValueError:
        i = None
    if i is None or not -len(rows) <= i < len(rows):
        raise ValueError(f"--gripper-row: {key!r} is neither a grasp_id of {path} nor a row "
                         f"index (it has {len(rows)} rows)")  # fmt: skip
    return rows[i]


def conversion_rows(table: GraspTable, conversions: list[Conversion]) -> list[dict]:
    """Gripper-table rows for the converted grasps of ``table`` (rows without a conversion
    are left out; :class:`~dexter_lm.grasp.opposition.Conversion` says why)."""
    rows = []
    for i, c in enumerate(conversions):
        if not c.ok:
            continue
        g, o = c.gripper, c.opposition
        rows.append(
            {
                "grasp_id": table.grasp_id[i],
                "object_id": table.object_id[i],
                "object_path": str(table.object_path[i]),
                "object_scale": float(table.object_scale[i]),
                "grasp_type": c.grasp_type,
                "opposition": o.mode,
                "position": g.position,
                "rotation": g.quat,
                "width": g.width,
                "score": g.score,
                "op1": o.op1,
                "op2": o.op2,
                "angle_deg": o.angle_deg,
                "centre_offset": o.centre_offset,
            }
        )
    return rows
