"""Retrieval in context: the training grasps of the object nearest in shape, shown to the model.

Nearest-neighbour retrieval of a training grasp is a strong baseline on unseen objects of
known families: a bottle's grasp mostly fits another bottle. A model with retrieval in context
sees one such grasp in its prompt (its contacts and action, written in the answer's own token
format) and writes its own answer for the object in front of it: it can keep what fits and
change what does not.

:class:`RetrievalIndex` holds, for every training object, a small subsample of its cloud and
its grasps, all in the object's centred frame (the frame the model works in). The nearest
object is the one whose subsampled cloud has the smallest symmetric Chamfer distance to the
query's. In training, an example is shown a grasp of the nearest *other* training object (never
its own: the model must not learn to copy), of the same grasp type where that object has one.
The index travels with the model (``retrieval_index.npz`` and ``.json`` in its folder); it is
data, loaded without pickle.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from dexter_lm.io.atomic import atomic_path, atomic_write_json

INDEX_ARRAYS = "retrieval_index.npz"
INDEX_META = "retrieval_index.json"
CLOUD_POINTS = 256  # per object: enough to tell shapes of one family apart by Chamfer
FORMAT_VERSION = 1

Contact = tuple[str, "np.ndarray | None"]


class RetrievalIndex:
    """Training objects (centred clouds) and their grasps (centred, in the data layout)."""

    def __init__(
        self,
        object_ids: Sequence[str],
        clouds: np.ndarray,
        actions: Sequence[np.ndarray],
        contacts: Sequence[Sequence[Sequence[Contact]]],
        grasp_types: Sequence[Sequence[str]],
    ) -> None:
        self.object_ids = list(object_ids)
        self.clouds = np.asarray(clouds, dtype=np.float32)  # (O, CLOUD_POINTS, 3)
        self.actions = [np.asarray(a, dtype=np.float64) for a in actions]  # per object (G, D)
        self.contacts = [list(map(list, c)) for c in contacts]
        self.grasp_types = [list(t) for t in grasp_types]
        n = len(self.object_ids)
        if not (len(self.clouds) == len(self.actions) == len(self.contacts) == n):
            raise ValueError(
                "retrieval index: objects, clouds, actions and contacts differ in count"
            )
        if n < 2:
            raise ValueError(f"retrieval index: needs at least two objects, got {n}")
        for k, (a, c, t) in enumerate(zip(self.actions, self.contacts, self.grasp_types)):
            if not (len(a) == len(c) == len(t)) or len(a) == 0:
                raise ValueError(f"retrieval index: object {self.object_ids[k]!r} has no grasps "
                                 "or mismatched grasp lists")  # fmt: skip
        self._trees = [cKDTree(c) for c in self.clouds]
        self._neighbours: list[int] | None = None

    # -- building -----------------------------------------------------------------------------

    @classmethod
    def build(
        cls,
        object_ids: Sequence[str],
        actions: np.ndarray,
        contacts: Sequence[Sequence[Contact]],
        grasp_types: Sequence[str | None],
        clouds: dict[str, np.ndarray],
        centres: dict[str, np.ndarray],
        seed: int = 0,
    ) -> RetrievalIndex:
        """From training rows (object-frame ``actions`` in the data layout, their contacts and
        types) and each object's full cloud and centre."""
        rng = np.random.default_rng(seed)
        order = sorted(set(object_ids))
        rows: dict[str, list[int]] = {o: [] for o in order}
        for i, o in enumerate(object_ids):
            rows[o].append(i)
        subs, acts, cons, types = [], [], [], []
        for o in order:
            c = np.asarray(centres[o], np.float64)
            pts = np.asarray(clouds[o], np.float64)
            idx = rng.choice(len(pts), min(CLOUD_POINTS, len(pts)), replace=False)
            sub = pts[idx] - c
            if len(sub) < CLOUD_POINTS:  # a small cloud: repeat points to a fixed size
                sub = sub[np.arange(CLOUD_POINTS) % len(sub)]
            subs.append(sub)
            a = np.asarray(actions, np.float64)[rows[o]].copy()
            a[:, :3] -= c
            acts.append(a)
            cons.append([[(link, None if x is None else np.asarray(x, np.float64) - c)
                          for link, x in contacts[i]] for i in rows[o]])  # fmt: skip
            types.append([str(grasp_types[i] or "") for i in rows[o]])
        return cls(order, np.stack(subs), acts, cons, types)

    # -- queries ------------------------------------------------------------------------------

    def nearest(self, points: np.ndarray, exclude: int | None = None) -> int:
        """Index of the object nearest in shape to a centred cloud (``exclude``: never it)."""
        pts = np.asarray(points, np.float64)
        if len(pts) > 4 * CLOUD_POINTS:
            pts = pts[np.linspace(0, len(pts) - 1, 4 * CLOUD_POINTS).astype(int)]
        tree = cKDTree(pts)
        best, best_d = -1, np.inf
        for k in range(len(self.object_ids)):
            if k == exclude:
                continue
            d = self._trees[k].query(pts)[0].mean() + tree.query(self.clouds[k])[0].mean()
            if d < best_d:
                best, best_d = k, d
        return best

    def neighbour(self, object_id: str) -> int:
        """The nearest *other* training object of a training object (computed once)."""
        if self._neighbours is None:
            self._neighbours = [self.nearest(c, exclude=k) for k, c in enumerate(self.clouds)]
        return self._neighbours[self.object_ids.index(object_id)]

    def draw(
        self, k: int, rng: np.random.Generator, grasp_type: str | None = None
    ) -> tuple[np.ndarray, list[Contact]]:
        """One grasp of object ``k`` (centred action, centred contacts): of ``grasp_type``
        where the object has one, else any."""
        types = self.grasp_types[k]
        pool = [i for i, t in enumerate(types) if grasp_type and t == grasp_type]
        i = int(rng.choice(pool)) if pool else int(rng.integers(len(types)))
        return self.actions[k][i].copy(), list(self.contacts[k][i])

    # -- persistence --------------------------------------------------------------------------

    def save(self, directory: str | Path) -> None:
        d = Path(directory)
        counts = np.array([len(a) for a in self.actions], dtype=np.int64)
        links, points, owners = [], [], []
        for k, per_object in enumerate(self.contacts):
            for g, cs in enumerate(per_object):
                for link, x in cs:
                    links.append(link)
                    points.append(np.full(3, np.nan) if x is None else np.asarray(x, np.float64))
                    owners.append((k, g))
        with atomic_path(d / INDEX_ARRAYS, suffix=".npz") as tmp:
            np.savez(
                tmp,
                clouds=self.clouds,
                actions=np.concatenate(self.actions),
                counts=counts,
                contact_points=np.asarray(points, np.float64).reshape(-1, 3),
                contact_owner=np.asarray(owners, np.int64).reshape(-1, 2),
            )
        meta = {
            "format_version": FORMAT_VERSION,
            "object_ids": self.object_ids,
            "grasp_types": self.grasp_types,
            "contact_links": links,
        }
        atomic_write_json(d / INDEX_META, meta, indent=None)

    @classmethod
    def load(cls, directory: str | Path) -> RetrievalIndex:
        d = Path(directory)
        try:
            meta = json.loads((d / INDEX_META).read_text(encoding="utf-8"))
            with np.load(d / INDEX_ARRAYS, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        except (OSError, ValueError, KeyError) as exc:
            raise ValueError(f"retrieval index in {str(d)!r}: cannot read ({exc})") from None
        if meta.get("format_version") != FORMAT_VERSION:
            raise ValueError(
                f"retrieval index in {str(d)!r}: format {meta.get('format_version')!r}"
            )
        counts = arrays["counts"]
        starts = np.r_[0, np.cumsum(counts)]
        actions = [arrays["actions"][a:b] for a, b in zip(starts[:-1], starts[1:])]
        contacts: list[list[list[Contact]]] = [[[] for _ in range(n)] for n in counts]
        for link, p, (k, g) in zip(meta["contact_links"], arrays["contact_points"],
                                   arrays["contact_owner"]):  # fmt: skip
            contacts[int(k)][int(g)].append((link, None if np.isnan(p).any() else p.copy()))
        return cls(meta["object_ids"], arrays["clouds"], actions, contacts, meta["grasp_types"])

    @staticmethod
    def exists(directory: str | Path) -> bool:
        return (Path(directory) / INDEX_META).is_file()
