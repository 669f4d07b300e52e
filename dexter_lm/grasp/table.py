"""The grasp table: the parquet file every command reads and writes.

One row per grasp. Columns (Arrow types):

| column | type | meaning |
|---|---|---|
| `grasp_id` | string | unique within the table |
| `object_id` | string | object name |
| `object_path` | string | convex-pieces OBJ; a relative path is relative to the table |
| `object_scale` | float64 | the mesh is multiplied by this |
| `object_pose` | list<float64>[7] | object in the world, xyz + wxyz (grasps: object frame) |
| `category` | string, nullable | object category |
| `layout` | string | layout of `grasp`, `pregrasp`, `squeeze` (`dexter29`) |
| `grasp` | list<float64> | the grasp pose |
| `pregrasp` | list<float64>, nullable | approach pose |
| `squeeze` | list<float64>, nullable | squeeze pose |
| `contacts` | list<struct<link, point[3]>>, nullable | per-link contact points, object frame |
| `instruction` | string, nullable | language instruction |
| `grasp_type` | string, nullable | grasp type (Feix taxonomy name) |
| `source` | string | where the grasp came from (`dexgraspnet`, `synth`, `dexter-lm`, …) |

Table-level metadata (`dexter_lm.table_version`) records the schema version.

Integrity: tables are written with parquet page checksums and a digest of their whole content
(`dexter_lm.digest`); reading verifies both, so a bit-rotted or partly copied file is refused
with an error naming it instead of yielding altered grasps (tables written before the digest
are read without that check). Every row must name its grasp and object (`grasp_id`,
`object_id`, `object_path`, `layout` non-null) and have a positive `object_scale`.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from dexter_lm.grasp.grasp import POSE_DIM, Grasp
from dexter_lm.io.atomic import atomic_path

TABLE_VERSION = "1"

_CONTACT = pa.struct([("link", pa.string()), ("point", pa.list_(pa.float64(), 3))])
SCHEMA = pa.schema(
    [
        ("grasp_id", pa.string()),
        ("object_id", pa.string()),
        ("object_path", pa.string()),
        ("object_scale", pa.float64()),
        ("object_pose", pa.list_(pa.float64(), 7)),
        ("category", pa.string()),
        ("layout", pa.string()),
        ("grasp", pa.list_(pa.float64())),
        ("pregrasp", pa.list_(pa.float64())),
        ("squeeze", pa.list_(pa.float64())),
        ("contacts", pa.list_(_CONTACT)),
        ("instruction", pa.string()),
        ("grasp_type", pa.string()),
        ("source", pa.string()),
    ],
    metadata={"dexter_lm.table_version": TABLE_VERSION},
)

Contacts = list[tuple[str, np.ndarray]]
IDENTITY_POSE = (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)


@dataclass
class GraspTable:
    """Grasps (one batched :class:`Grasp`) with per-row object references and annotations."""

    grasps: Grasp
    object_id: list[str]
    object_path: list[str]
    object_scale: np.ndarray
    object_pose: np.ndarray | None = None  # (N, 7)
    grasp_id: list[str] | None = None
    category: list[str | None] | None = None
    contacts: list[Contacts | None] | None = None
    instruction: list[str | None] | None = None
    grasp_type: list[str | None] | None = None
    source: list[str] | str = "unknown"
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.grasps)
        self.object_scale = np.asarray(self.object_scale, dtype=np.float64).reshape(-1)
        if len(self.object_scale) == 1 and n != 1:
            self.object_scale = np.repeat(self.object_scale, n)
        if self.object_pose is None:
            self.object_pose = np.tile(np.asarray(IDENTITY_POSE), (n, 1))
        if self.grasp_id is None:
            self.grasp_id = [f"g{i:06d}" for i in range(n)]
        if isinstance(self.source, str):
            self.source = [self.source] * n
        for name in ("category", "contacts", "instruction", "grasp_type"):
            if getattr(self, name) is None:
                setattr(self, name, [None] * n)
        for name in (
            "object_id", "object_path", "object_scale", "object_pose", "grasp_id", "category",
            "contacts", "instruction", "grasp_type", "source",
        ):  # fmt: skip
            if len(getattr(self, name)) != n:
                raise ValueError(f"{name}: has {len(getattr(self, name))} rows, grasps has {n}")
        if not np.all(np.isfinite(self.object_scale)) or np.any(self.object_scale <= 0):
            raise ValueError("object_scale: must be positive and finite")

    def __len__(self) -> int:
        return len(self.grasps)

    def select(self, index) -> GraspTable:
        idx = np.atleast_1d(np.arange(len(self))[index])

        def pick(values):
            return [values[i] for i in idx]

        return GraspTable(
            grasps=self.grasps[idx],
            object_id=pick(self.object_id),
            object_path=pick(self.object_path),
            object_scale=self.object_scale[idx],
            object_pose=self.object_pose[idx],
            grasp_id=pick(self.grasp_id),
            category=pick(self.category),
            contacts=pick(self.contacts),
            instruction=pick(self.instruction),
            grasp_type=pick(self.grasp_type),
            source=pick(self.source),
        )

    def groups(self) -> dict[tuple[str, str, float], np.ndarray]:
        """Row indices per (object_id, object_path, scale): one compiled scene each."""
        out: dict[tuple[str, str, float], list[int]] = {}
        for i, key in enumerate(zip(self.object_id, self.object_path, self.object_scale)):
            out.setdefault((key[0], key[1], float(key[2])), []).append(i)
        return {k: np.asarray(v) for k, v in out.items()}


def _pose_lists(poses: np.ndarray | None, n: int) -> list:
    return [None] * n if poses is None else [list(map(float, p)) for p in poses]


def write_grasp_table(path: str | Path, table: GraspTable) -> Path:
    """Write ``table`` as parquet (atomically: a temp file renamed into place)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    n = len(table)
    contacts = [
        None if c is None else [{"link": link, "point": list(map(float, p))} for link, p in c]
        for c in table.contacts
    ]
    columns = {
        "grasp_id": table.grasp_id,
        "object_id": table.object_id,
        "object_path": [str(p) for p in table.object_path],
        "object_scale": table.object_scale.tolist(),
        "object_pose": _pose_lists(table.object_pose, n),
        "category": table.category,
        "layout": ["dexter29"] * n,
        "grasp": _pose_lists(table.grasps.qpos, n),
        "pregrasp": _pose_lists(table.grasps.pregrasp_qpos, n),
        "squeeze": _pose_lists(table.grasps.squeeze_qpos, n),
        "contacts": contacts,
        "instruction": table.instruction,
        "grasp_type": table.grasp_type,
        "source": table.source,
    }
    meta = dict(SCHEMA.metadata)
    if table.extra:
        meta[b"dexter_lm.extra"] = json.dumps(table.extra).encode()
    arrow = pa.table(columns, schema=SCHEMA.with_metadata(meta))
    meta[DIGEST_KEY] = content_digest(arrow).encode()
    arrow = arrow.replace_schema_metadata(meta)
    with atomic_path(path) as tmp:
        pq.write_table(arrow, tmp, write_page_checksum=True)
    return path


DIGEST_KEY = b"dexter_lm.digest"
REQUIRED = ("grasp_id", "object_id", "object_path", "layout")  # non-null in every row


def _digest_array(h, arr: pa.Array) -> None:
    h.update(np.asarray(arr.is_null(), dtype=bool).tobytes())
    t = arr.type
    if pa.types.is_list(t) or pa.types.is_large_list(t) or pa.types.is_fixed_size_list(t):
        h.update(np.asarray(pc.list_value_length(arr).fill_null(0), dtype=np.int64).tobytes())
        _digest_array(h, pc.list_flatten(arr))
    elif pa.types.is_struct(t):
        for i in range(t.num_fields):
            _digest_array(h, pc.struct_field(arr, [i]))
    elif pa.types.is_string(t) or pa.types.is_large_string(t):
        h.update("\x00".join(arr.fill_null("").to_pylist()).encode())
    else:
        h.update(np.asarray(arr.fill_null(0)).tobytes())


def content_digest(arrow: pa.Table) -> str:
    """SHA-256 of a table's metadata and values (names, nulls, list lengths, data), not of
    its encoding: the same rows give the same digest however parquet chunked them."""
    h = hashlib.sha256()
    meta = {k: v for k, v in (arrow.schema.metadata or {}).items() if k != DIGEST_KEY}
    for key in sorted(meta):  # the table-level metadata (the extra JSON) too
        h.update(key + b"=" + meta[key] + b"\x00")
    for name in arrow.column_names:
        h.update(name.encode() + b"\x00")
        _digest_array(h, arrow.column(name).combine_chunks())
    return h.hexdigest()


def read_table_checked(path: str | Path) -> pa.Table:
    """The parquet file at ``path`` as Arrow, verified (page checksums; the content digest
    when the file has one), or a ValueError naming the file and what is wrong with it."""
    path = Path(path)
    if not path.is_file():
        if path.is_dir():
            raise ValueError(f"{path}: is a folder, not a grasp table (.parquet)")
        raise FileNotFoundError(f"grasp table not found: {path}")
    try:
        arrow = pq.read_table(path, page_checksum_verification=True)
    except (pa.ArrowException, OSError, ValueError) as err:
        raise ValueError(f"{path}: not a readable parquet grasp table (truncated or corrupt: "
                         f"{err})") from err  # fmt: skip
    want = (arrow.schema.metadata or {}).get(DIGEST_KEY)
    try:
        ok = want is None or content_digest(arrow) == want.decode(errors="replace")
    except (UnicodeDecodeError, pa.ArrowException) as err:  # a column name or value rotted
        raise ValueError(f"{path}: not a readable parquet grasp table (corrupt: {err})") from err
    if not ok:
        raise ValueError(
            f"{path}: the table's content does not match the digest written with it: the file "
            "is corrupt (bit rot, or a partial or altered copy); regenerate or re-copy it. A "
            "table edited on purpose must be written with dexter_lm.grasp.table."
            "write_grasp_table (or without the dexter_lm.digest metadata it copied)"
        )
    return arrow


def check_rows(cols: dict[str, list], path: Path) -> None:
    """Every row names its grasp and object and has a positive finite scale (ValueError
    naming the file, the column and the first bad row)."""
    for name in REQUIRED:
        if name not in cols:
            continue
        bad = [i for i, v in enumerate(cols[name]) if v is None]
        if bad:
            raise ValueError(f"{path}: column {name!r} is null in {len(bad)} row(s), first row "
                             f"{bad[0]}; every grasp needs one")  # fmt: skip
    for i, v in enumerate(cols.get("object_scale", [])):
        if v is None or not np.isfinite(v) or v <= 0:
            raise ValueError(f"{path}: object_scale of row {i} is {v!r}; it must be a positive "
                             "number")  # fmt: skip


def _pose_array(column: list, name: str, path: Path, optional: bool) -> np.ndarray | None:
    if all(v is None for v in column):
        return None
    if any(v is None for v in column):
        if optional:
            return None  # partial stages are dropped as a whole: a batch is all or nothing
        raise ValueError(f"{path}: column {name!r} has missing values")
    arr = np.asarray(column, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != POSE_DIM:
        raise ValueError(f"{path}: column {name!r}: expected {POSE_DIM} values per row")
    return arr


def read_grasp_table(path: str | Path) -> GraspTable:
    """Read a grasp table; relative ``object_path`` values resolve against the file's folder."""
    path = Path(path)
    arrow = read_table_checked(path)
    missing = [f.name for f in SCHEMA if f.name not in arrow.column_names]
    if missing:
        raise ValueError(f"{path}: missing columns {missing}")
    if arrow.num_rows == 0:
        raise ValueError(f"{path}: the grasp table is empty (no rows)")
    cols = arrow.to_pydict()
    check_rows(cols, path)
    layouts = set(cols["layout"])
    if layouts != {"dexter29"}:
        raise ValueError(f"{path}: unsupported layout(s) {sorted(layouts)}; expected dexter29")
    grasps = Grasp(
        _pose_array(cols["grasp"], "grasp", path, optional=False),
        _pose_array(cols["pregrasp"], "pregrasp", path, optional=True),
        _pose_array(cols["squeeze"], "squeeze", path, optional=True),
    )
    object_path = [
        str(p) if os.path.isabs(p) else str((path.parent / p).resolve())
        for p in cols["object_path"]
    ]
    contacts = [
        None if c is None else [(e["link"], np.asarray(e["point"])) for e in c]
        for c in cols["contacts"]
    ]
    extra_raw = (arrow.schema.metadata or {}).get(b"dexter_lm.extra")
    return GraspTable(
        grasps=grasps,
        object_id=cols["object_id"],
        object_path=object_path,
        object_scale=np.asarray(cols["object_scale"]),
        object_pose=np.asarray(cols["object_pose"], dtype=np.float64),
        grasp_id=cols["grasp_id"],
        category=cols["category"],
        contacts=contacts,
        instruction=cols["instruction"],
        grasp_type=cols["grasp_type"],
        source=cols["source"],
        extra=json.loads(extra_raw) if extra_raw else {},
    )
