"""DexterProcessor: everything between raw inputs and the model's tensors, and back.

It owns the text tokenizer (spec tokens as single ids), the :class:`GraspTokenizer` (with the
normalization statistics) and the point-cloud preprocessing:

- **sampling**: a cloud of any size becomes exactly ``num_points`` points (random subset without
  replacement, or all points plus random repeats when the cloud is smaller);
- **centring**: the *object centre* is the mean of the full cloud given (before sampling, so it
  does not depend on the sample); points, grasp translations and contact positions are all
  expressed relative to it. The metric scale is kept (no rescaling to a unit sphere), so the
  model sees the object's size. Grasps predicted in this centred frame are shifted back by
  :meth:`uncentre_action` / :meth:`decode`. The grasp tokenizer's statistics are fitted on
  centred actions and contact positions, by :func:`fit_grasp_tokenizer`.

The action layout must start with the translation ``tx, ty, tz`` (all spec layouts do).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dexter_lm.geometry.normals import estimate_normals
from dexter_lm.hand.patches import LinkPatches
from dexter_lm.io.atomic import atomic_write_json
from dexter_lm.retrieval import RetrievalIndex
from dexter_lm.tokenizer.anchored import AnchoredEncoding
from dexter_lm.tokenizer.grasp_tokenizer import Contact, DecodedGrasp, GraspTokenizer
from dexter_lm.tokenizer.spec import TokenizerSpec, load_spec
from dexter_lm.tokenizer.text_tokenizer import build_answer, build_prompt, load_text_tokenizer
from dexter_lm.training.augment import rotate_contacts, rotate_pose

CONFIG_NAME = "dexter_processor.json"
PATCHES_NAME = "link_patches.json"
POINT_FEATURES = ("xyz", "xyz_normal")
IGNORE_INDEX = -100


@dataclass(frozen=True)
class GrammarIds:
    """Token ids of the grasp grammar, resolved once from the text tokenizer."""

    contact_start: int
    contact_end: int
    action_start: int
    action_end: int
    im_end: int
    pad: int
    links: tuple[int, ...]  # spec.links order
    pos_bins: tuple[int, ...]
    action_bins: tuple[int, ...]
    patches: tuple[int, ...] = ()  # the contact patch tokens a model writes (none: no patches)

    @property
    def after_link(self) -> int:
        """How many tokens follow a contact's link token: its three position bins, and its
        patch in a model with contact patches."""
        return 4 if self.patches else 3


def check_points(points: Any, name: str = "points") -> np.ndarray:
    """(P, 3) finite float array with P >= 1, else ValueError naming ``name``."""
    arr = np.asarray(points, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3 or len(arr) == 0:
        raise ValueError(f"{name}: expected shape (P, 3) with P >= 1, got {tuple(arr.shape)}")
    bad = ~np.isfinite(arr)
    if bad.any():
        r, c = (int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"{name}: non-finite value {arr[r, c]} at row {r}, column {c}")
    return arr


class DexterProcessor:
    """Text tokenizer + grasp tokenizer + point preprocessing of one DextER model."""

    def __init__(
        self,
        tokenizer,
        grasp_tokenizer: GraspTokenizer,
        num_points: int = 1024,
        num_visual_tokens: int = 64,
        spec: TokenizerSpec | None = None,
        with_contacts: bool = True,
        point_features: str = "xyz",
        retrieval: RetrievalIndex | None = None,
        bin_features: bool = False,
        patches: LinkPatches | None = None,
    ) -> None:
        if int(num_points) < 1:
            raise ValueError(f"num_points: must be >= 1, got {num_points}")
        if int(num_visual_tokens) < 1 or int(num_visual_tokens) > int(num_points):
            raise ValueError(
                f"num_visual_tokens: must be in 1..num_points ({num_points}), "
                f"got {num_visual_tokens}"
            )
        self.tokenizer = tokenizer
        self.grasp_tokenizer = grasp_tokenizer
        self.spec = spec if spec is not None else grasp_tokenizer.spec
        self.num_points = int(num_points)
        self.num_visual_tokens = int(num_visual_tokens)
        # False: a w/o-ER model (answers are the action section only)
        self.with_contacts = bool(with_contacts)
        # "xyz": the points alone; "xyz_normal": each point with its unit surface normal
        if point_features not in POINT_FEATURES:
            raise ValueError(f"point_features: expected one of {POINT_FEATURES}, got "
                             f"{point_features!r}")  # fmt: skip
        self.point_features = point_features
        # retrieval in context: each prompt shows a grasp of the training object nearest in
        # shape (dexter_lm.retrieval), written in the answer's token format
        self.retrieval = retrieval
        # a model with numeric bin embeddings reads each token's bin slot and value too
        self.bin_features = bool(bin_features)
        # the tokens' layout, and the layout grasps come in and go out in (the same, unless
        # the tokens are anchored: then they decode into the layout they are anchored from)
        self.layout = grasp_tokenizer.layout
        self.data_layout = (
            self.spec.layout(self.layout.decodes_to) if self.layout.anchored else self.layout
        )
        if tuple(self.data_layout.fields[:3]) != ("tx", "ty", "tz"):
            raise ValueError(
                f"layout: {self.data_layout.name!r} does not start with tx, ty, tz; the "
                f"processor shifts the translation into the centred frame"
            )
        # contact patches: where on its link each contact sits, written after its position
        k = grasp_tokenizer.contact_patches
        self.patches = None
        if k:
            if not self.layout.anchored or not self.with_contacts:
                raise ValueError(f"contact patches: need contacts and an anchored layout that "
                                 f"solves the rotation, not {self.layout.name!r}")  # fmt: skip
            if self.bin_features:
                raise ValueError("contact patches: not available with numeric bin features")
            self.patches = patches if patches is not None else LinkPatches.build(k)
            if self.patches.count != k:
                raise ValueError(f"contact patches: {self.patches.count} centres per link for a "
                                 f"grasp tokenizer with {k}")  # fmt: skip
        elif patches is not None:
            raise ValueError("patches: this grasp tokenizer writes no contact patches")
        self.anchored = (
            AnchoredEncoding(layout=self.layout.name, patches=self.patches)
            if self.layout.anchored
            else None
        )
        s = self.spec
        self.vision_pad_id = self._id(s.vision_pad)
        self.ids = GrammarIds(
            contact_start=self._id(s.contact_start),
            contact_end=self._id(s.contact_end),
            action_start=self._id(s.action_start),
            action_end=self._id(s.action_end),
            im_end=self._id(s.im_end),
            pad=self._id(s.pad_token),
            links=tuple(self._id(t) for t in s.link_tokens),
            pos_bins=tuple(self._id(t) for t in s.pos_tokens),
            action_bins=tuple(self._id(t) for t in s.action_tokens),
            patches=tuple(self._id(t) for t in s.patch_tokens[:k]),
        )
        self._id_to_token = {i: t for t, i in self._vocab_items()}

    def _vocab_items(self):
        for t in self.spec.special_tokens():
            yield t, self._id(t)

    def _id(self, token: str) -> int:
        ids = self.tokenizer.encode(token, add_special_tokens=False)
        if len(ids) != 1:
            raise ValueError(f"tokenizer: spec token {token!r} is not a single id ({ids})")
        return int(ids[0])

    @property
    def vocab_size(self) -> int:
        return len(self.tokenizer)

    # -- points -------------------------------------------------------------------------------

    @staticmethod
    def object_centre(points: Any) -> np.ndarray:
        """(3,) mean of the full cloud: the origin of the model's centred frame."""
        return check_points(points).mean(axis=0)

    def sample_indices(self, n: int, rng: np.random.Generator | None = None) -> np.ndarray:
        """``num_points`` indices into a cloud of ``n``: a random subset (with repeats only if
        the cloud is smaller)."""
        rng = rng if rng is not None else np.random.default_rng(0)
        if n >= self.num_points:
            return rng.choice(n, self.num_points, replace=False)
        return np.concatenate([rng.permutation(n), rng.integers(0, n, self.num_points - n)])

    def sample_points(self, points: Any, rng: np.random.Generator | None = None) -> np.ndarray:
        """(P, 3) → (num_points, 3) float64, a random subset (with repeats only if P is small)."""
        pts = check_points(points)
        return pts[self.sample_indices(len(pts), rng)]

    @property
    def point_dim(self) -> int:
        """Features per point the model reads: 3 (xyz) or 6 (xyz and normal)."""
        return 6 if self.point_features == "xyz_normal" else 3

    def prepare_points(
        self,
        points: Any,
        rng: np.random.Generator | None = None,
        centre: np.ndarray | None = None,
        normals: Any = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Sampled, centred float32 cloud (num_points, point_dim) and the centre (3,) it was
        shifted by. A model that reads normals takes them from ``normals`` (P, 3), or estimates
        them from the cloud when they are not given."""
        pts = check_points(points)
        c = self.object_centre(pts) if centre is None else np.asarray(centre, dtype=np.float64)
        idx = self.sample_indices(len(pts), rng)
        xyz = pts[idx] - c
        if self.point_features == "xyz":
            return xyz.astype(np.float32), c
        nrm = estimate_normals(pts) if normals is None else check_points(normals, "normals")
        if len(nrm) != len(pts):
            raise ValueError(f"normals: {len(nrm)} for {len(pts)} points")
        nrm = nrm[idx] / np.linalg.norm(nrm[idx], axis=1, keepdims=True).clip(1e-12)
        return np.concatenate([xyz, nrm], axis=1).astype(np.float32), c

    # -- frames ---------------------------------------------------------------------------------

    @staticmethod
    def centre_action(action: np.ndarray, centre: np.ndarray) -> np.ndarray:
        a = np.array(action, dtype=np.float64)
        a[..., :3] -= centre
        return a

    @staticmethod
    def uncentre_action(action: np.ndarray, centre: np.ndarray) -> np.ndarray:
        a = np.array(action, dtype=np.float64)
        a[..., :3] += centre
        return a

    @staticmethod
    def centre_contacts(contacts: Sequence[Contact], centre: np.ndarray) -> list[Contact]:
        return [
            (link, None if xyz is None else np.asarray(xyz, dtype=np.float64) - centre)
            for link, xyz in contacts
        ]

    # -- text ---------------------------------------------------------------------------------

    def prompt_ids(self, instruction: str, example: list[int] | None = None) -> list[int]:
        """ChatML prompt ids with the single <|vision_pad|> expanded to num_visual_tokens;
        ``example`` (a retrieved grasp's token ids, :meth:`example_ids`) goes at the end of
        the user's turn."""
        text = build_prompt(instruction, self.spec)
        ids = self.tokenizer.encode(text, add_special_tokens=False)
        at = [i for i, t in enumerate(ids) if t == self.vision_pad_id]
        if len(at) != 1:
            raise ValueError(f"prompt: expected one <|vision_pad|>, found {len(at)}")
        k = at[0]
        ids = ids[:k] + [self.vision_pad_id] * self.num_visual_tokens + ids[k + 1 :]
        if example:
            ends = [i for i, t in enumerate(ids) if t == self.ids.im_end]
            if len(ends) < 2:
                raise ValueError("prompt: no user turn to put the retrieved example in")
            ids = ids[: ends[1]] + list(example) + ids[ends[1] :]
        return ids

    def example_ids(self, action: np.ndarray, contacts: Sequence[Contact] | None) -> list[int]:
        """A retrieved grasp (centred action in the data layout, centred contacts) as token ids
        in the answer's format (anchored like an answer, for an anchored model)."""
        patches = self.patch_labels(action, contacts)
        if self.anchored is not None:
            action = self.anchored.encode(
                np.asarray(action)[None], [contacts or []], None if patches is None else [patches]
            )[0]
        tokens = self.grasp_tokenizer.encode(
            action, contacts if self.with_contacts else None, clip=True, patches=patches
        )
        return self.grasp_token_ids(tokens)

    def patch_labels(
        self, action: np.ndarray, contacts: Sequence[Contact] | None
    ) -> list[int | None] | None:
        """Each contact's patch at the grasp's own pose (centred action in the data layout);
        None for a processor without contact patches."""
        if self.patches is None or contacts is None:
            return None
        return self.anchored.patch_labels(np.asarray(action)[None], [contacts])[0]

    def grasp_token_ids(self, tokens: Sequence[str]) -> list[int]:
        return [self._id(t) for t in tokens]

    def answer_ids(
        self,
        action: np.ndarray,
        contacts: Sequence[Contact] | None,
        *,
        clip: bool = True,
        anchored: bool = False,
        patches: Sequence[int | None] | None = None,
    ) -> list[int]:
        """Assistant answer ids for a *centred* action (in the data layout) and contacts
        (None: actions only); an anchored processor writes the action relative to them
        (``anchored=True``: ``action`` is already the anchored vector, and ``patches`` the
        contacts' patches where the processor has them; else they are the action's own)."""
        if self.patches is not None and not anchored:
            patches = self.patch_labels(action, contacts)
        if self.anchored is not None and not anchored:
            action = self.anchored.encode(
                np.asarray(action)[None], [contacts or []], None if patches is None else [patches]
            )[0]
        tokens = self.grasp_tokenizer.encode(action, contacts, clip=clip, patches=patches)
        text = build_answer(tokens, self.spec)
        return self.tokenizer.encode(text, add_special_tokens=False)

    def build_example(self, *args, **kwargs) -> dict[str, Any]:
        """One training example; see :meth:`prepare_example` for the arguments."""
        return self.finish_examples([self.prepare_example(*args, **kwargs)])[0]

    def finish_examples(self, prepared: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
        """:meth:`prepare_example` outputs → training examples (input ids, labels, points,
        centre); an anchored processor anchors the whole batch's actions at once."""
        n = len(prepared)
        actions = [e["action"] for e in prepared]
        contacts = [e["contacts"] for e in prepared]
        examples = [e.get("example") for e in prepared]
        with_example = [i for i, x in enumerate(examples) if x is not None]
        ex_actions = [examples[i][0] for i in with_example]
        ex_contacts = [list(examples[i][1]) if self.with_contacts else [] for i in with_example]
        patches = [None] * n
        ex_patches = [None] * len(ex_actions)
        if self.anchored is not None and prepared:
            every_c = [c or [] for c in contacts] + ex_contacts
            every_a = np.stack(actions + ex_actions)
            every_p = None
            if self.patches is not None:
                every_p = self.anchored.patch_labels(every_a, every_c)
                patches, ex_patches = every_p[:n], every_p[n:]
            both = self.anchored.encode(every_a, every_c, every_p)
            actions, ex_actions = list(both[:n]), list(both[n:])
        example_of = dict(zip(with_example, zip(ex_actions, ex_contacts, ex_patches)))
        out = []
        for i, (e, a, cs) in enumerate(zip(prepared, actions, contacts)):
            shown = None
            if i in example_of:
                ea, ec, ep = example_of[i]
                tokens = self.grasp_tokenizer.encode(ea, ec if self.with_contacts else None,
                                                     clip=True, patches=ep)  # fmt: skip
                shown = self.grasp_token_ids(tokens)
            prompt = self.prompt_ids(e["instruction"], shown)
            answer = self.answer_ids(a, cs, clip=True, anchored=self.anchored is not None,
                                     patches=patches[i])  # fmt: skip
            out.append({
                "input_ids": prompt + answer,
                "labels": [IGNORE_INDEX] * len(prompt) + answer,
                "points": e["points"],
                "centre": e["centre"],
            })  # fmt: skip
        return out

    def prepare_example(
        self,
        points: Any,
        instruction: str,
        action: np.ndarray,
        contacts: Sequence[Contact] | None,
        *,
        rng: np.random.Generator | None = None,
        centre: np.ndarray | None = None,
        shuffle_contacts: bool = False,
        position_dropout: float = 0.0,
        rotation: np.ndarray | None = None,
        normals: Any = None,
        example: tuple[np.ndarray, Sequence[Contact]] | None = None,
    ) -> dict[str, Any]:
        """One training example; ``action`` (data layout) and ``contacts`` in the object frame.

        ``contacts=None`` is the w/o-ER mode (actions only). Each contact's position is dropped
        (link token kept) with probability ``position_dropout``; the loss covers the answer only.
        ``rotation`` (3, 3) turns the whole example about the object's centre (augmentation;
        dexter29 data only).
        """
        rng = rng if rng is not None else np.random.default_rng(0)
        if not self.with_contacts:
            contacts = None
        pts, c = self.prepare_points(points, rng, centre, normals)
        a = self.centre_action(action, c)
        cs = None
        if contacts is not None:
            cs = self.centre_contacts(contacts, c)
            if shuffle_contacts and len(cs) > 1:
                cs = [cs[i] for i in rng.permutation(len(cs))]
            if position_dropout > 0:
                keep = rng.random(len(cs)) >= position_dropout
                cs = [(link, xyz if k else None) for (link, xyz), k in zip(cs, keep)]
        if rotation is not None:
            if self.data_layout.name != "dexter29":
                raise ValueError(f"rotation: augmentation needs dexter29 data, not "
                                 f"{self.data_layout.name!r}")  # fmt: skip
            rot = np.asarray(rotation, dtype=np.float64)
            turned = pts.astype(np.float64).reshape(len(pts), -1, 3) @ rot.T  # xyz (, normal)
            pts = turned.reshape(len(pts), -1).astype(np.float32)
            a = rotate_pose(a, rot)
            cs = None if cs is None else rotate_contacts(cs, rot)
            if example is not None:
                example = (rotate_pose(example[0], rot), rotate_contacts(example[1], rot))
        return {
            "instruction": instruction,
            "example": example,
            "action": a,
            "contacts": cs,
            "points": pts,
            "centre": c,
        }

    def collate(self, examples: Sequence[dict[str, Any]]) -> dict[str, torch.Tensor]:
        """Right-pad a list of :meth:`build_example` outputs into batch tensors."""
        if not examples:
            raise ValueError("examples: empty batch")
        n = max(len(e["input_ids"]) for e in examples)
        b = len(examples)
        input_ids = torch.full((b, n), self.ids.pad, dtype=torch.long)
        labels = torch.full((b, n), IGNORE_INDEX, dtype=torch.long)
        attention = torch.zeros((b, n), dtype=torch.long)
        for i, e in enumerate(examples):
            k = len(e["input_ids"])
            input_ids[i, :k] = torch.tensor(e["input_ids"])
            labels[i, :k] = torch.tensor(e["labels"])
            attention[i, :k] = 1
        points = torch.from_numpy(np.stack([e["points"] for e in examples]).astype(np.float32))
        out = {
            "input_ids": input_ids,
            "labels": labels,
            "attention_mask": attention,
            "points": points,
        }
        if self.bin_features:
            slots = torch.zeros((b, n), dtype=torch.long)
            values = torch.zeros((b, n), dtype=torch.float32)
            for i, e in enumerate(examples):
                sl, va = self.bin_slots(e["input_ids"])
                slots[i, : len(sl)] = torch.tensor(sl)
                values[i, : len(va)] = torch.tensor(va)
            out["bin_slots"], out["bin_values"] = slots, values
        return out

    # -- numeric bin features ------------------------------------------------------------------

    @property
    def num_bin_slots(self) -> int:
        """0 (not a bin), 1-3 (a contact position's x, y, z), 4.. (action field 0..D-1)."""
        return 4 + self.grasp_tokenizer.action_dim

    def bin_slots(self, ids: Sequence[int]) -> tuple[list[int], list[float]]:
        """Each token's bin slot and value in [0, 1] (0 and 0 for other tokens), read off the
        grammar: positions follow a link token, actions follow <|action_start|>."""
        if not hasattr(self, "_bin_kind"):
            i = self.ids
            self._bin_kind = {**{t: (1, k) for k, t in enumerate(i.pos_bins)},
                              **{t: (2, k) for k, t in enumerate(i.action_bins)},
                              **{t: (3, 0) for t in i.links}, i.action_start: (4, 0)}  # fmt: skip
        n_pos = max(len(self.ids.pos_bins) - 1, 1)
        n_act = max(len(self.ids.action_bins) - 1, 1)
        last = self.grasp_tokenizer.action_dim - 1
        slots, values = [], []
        pos_count = act_count = 0
        for t in ids:
            kind, k = self._bin_kind.get(int(t), (0, 0))
            if kind == 1:
                slots.append(1 + min(pos_count, 2))
                values.append(k / n_pos)
                pos_count += 1
                continue
            if kind == 2:
                slots.append(4 + min(act_count, last))
                values.append(k / n_act)
                act_count += 1
                continue
            slots.append(0)
            values.append(0.0)
            if kind == 3:
                pos_count = 0
            elif kind == 4:
                act_count = 0
        return slots, values

    # -- decoding -------------------------------------------------------------------------------

    def ids_to_tokens(self, ids: Sequence[int]) -> list[str]:
        return [
            self._id_to_token.get(int(i)) or self.tokenizer.convert_ids_to_tokens(int(i))
            for i in ids
        ]

    def decode(
        self, ids: Sequence[int], centre: np.ndarray | None = None, pinned: Sequence[bool] = ()
    ) -> DecodedGrasp:
        """Answer ids → action (in the data layout) and contacts, shifted back to the object
        frame by ``centre``. ``pinned[i]`` marks contact i as a user's (steering, its point
        given), which an anchored layout's patch fit pins."""
        g = self.grasp_tokenizer.decode(self.ids_to_tokens(ids))
        if self.anchored is not None:
            patches = [g.patches] if self.patches is not None else None
            action = self.anchored.decode(g.action[None], [g.contacts], patches,
                                          [list(pinned)])[0]  # fmt: skip
            g = DecodedGrasp(action, g.contacts, self.data_layout.name, g.has_contact_block,
                             g.patches)  # fmt: skip
        if centre is None:
            return g
        c = np.asarray(centre, dtype=np.float64)
        contacts = [(link, None if xyz is None else xyz + c) for link, xyz in g.contacts]
        return DecodedGrasp(
            self.uncentre_action(g.action, c), contacts, g.layout, g.has_contact_block, g.patches
        )

    # -- persistence ----------------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        return {
            "processor_class": type(self).__name__,
            "num_points": self.num_points,
            "num_visual_tokens": self.num_visual_tokens,
            "centre": "mean",
            "with_contacts": self.with_contacts,
            "point_features": self.point_features,
            "retrieval": self.retrieval is not None,
            "bin_features": self.bin_features,
            "spec_version": self.spec.version,
        }

    def save_pretrained(self, directory: str | Path) -> Path:
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        self.tokenizer.save_pretrained(str(d))
        self.grasp_tokenizer.save_pretrained(d)
        if self.retrieval is not None:
            self.retrieval.save(d)
        if self.patches is not None:
            atomic_write_json(d / PATCHES_NAME, self.patches.to_dict())
        atomic_write_json(d / CONFIG_NAME, self.to_dict())
        return d

    @classmethod
    def from_pretrained(cls, directory: str | Path, **kwargs) -> DexterProcessor:
        d = Path(directory)
        path = d / CONFIG_NAME
        if not path.is_file():
            raise ValueError(f"processor: {str(path)!r} not found (not a DextER model folder?)")
        try:
            cfg = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"processor: cannot read {str(path)!r} ({exc})") from None
        spec = load_spec()
        if cfg.get("spec_version") not in spec.reads:
            raise ValueError(
                f"processor: spec_version {cfg.get('spec_version')!r} is not one the installed "
                f"tokenizer spec reads ({list(spec.reads)})"
            )
        grasp_tokenizer = GraspTokenizer.from_pretrained(d, spec)
        patches = None
        if grasp_tokenizer.contact_patches:
            path = d / PATCHES_NAME
            try:
                patches = LinkPatches.from_dict(json.loads(path.read_text(encoding="utf-8")))
            except (OSError, json.JSONDecodeError, ValueError) as exc:
                raise ValueError(f"processor: cannot read {str(path)!r} ({exc})") from None
        return cls(
            load_text_tokenizer(d, spec),
            grasp_tokenizer,
            num_points=int(cfg["num_points"]),
            num_visual_tokens=int(cfg["num_visual_tokens"]),
            spec=spec,
            with_contacts=bool(cfg.get("with_contacts", True)),
            point_features=str(cfg.get("point_features", "xyz")),
            retrieval=RetrievalIndex.load(d) if cfg.get("retrieval") else None,
            bin_features=bool(cfg.get("bin_features", False)),
            patches=patches,
        )


class BinSlotTracker:
    """Bin slots and values of tokens fed one step at a time to ``batch`` rows (decoding)."""

    def __init__(self, processor: DexterProcessor, batch: int, prefix: Sequence[int] = ()) -> None:
        ids = processor.ids
        v = processor.vocab_size
        self.kind = torch.zeros(v, dtype=torch.long)  # 1 pos bin, 2 action bin, 3 link, 4 act start
        self.index = torch.zeros(v, dtype=torch.long)
        self.kind[list(ids.pos_bins)] = 1
        self.index[list(ids.pos_bins)] = torch.arange(len(ids.pos_bins))
        self.kind[list(ids.action_bins)] = 2
        self.index[list(ids.action_bins)] = torch.arange(len(ids.action_bins))
        self.kind[list(ids.links)] = 3
        self.kind[ids.action_start] = 4
        self.n_pos = max(len(ids.pos_bins) - 1, 1)
        self.n_act = max(len(ids.action_bins) - 1, 1)
        self.last = processor.grasp_tokenizer.action_dim - 1
        self.pos_count = torch.zeros(batch, dtype=torch.long)
        self.act_count = torch.zeros(batch, dtype=torch.long)
        for t in prefix:  # the prompt and any forced head, shared by every row
            self.step(torch.full((batch,), int(t), dtype=torch.long))

    def step(self, tokens: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B,) token ids → their (B,) slots and (B,) values; advances the rows' counters."""
        tokens = tokens.long().cpu()
        k = self.kind[tokens]
        slots = torch.zeros_like(tokens)
        values = torch.zeros(tokens.shape, dtype=torch.float32)
        pos, act = k == 1, k == 2
        slots[pos] = 1 + self.pos_count[pos].clamp(max=2)
        values[pos] = self.index[tokens[pos]].float() / self.n_pos
        slots[act] = 4 + self.act_count[act].clamp(max=self.last)
        values[act] = self.index[tokens[act]].float() / self.n_act
        self.pos_count[pos] += 1
        self.pos_count[k == 3] = 0
        self.act_count[act] += 1
        self.act_count[k == 4] = 0
        return slots, values


def fit_grasp_tokenizer(
    actions: np.ndarray,
    contact_points: np.ndarray,
    centres: np.ndarray,
    contact_centres: np.ndarray,
    layout: str = "dexter29",
    spec: TokenizerSpec | None = None,
    anchored_contacts: Sequence[Sequence[Contact]] | None = None,
    patches: LinkPatches | None = None,
    actions_first: bool = False,
) -> GraspTokenizer:
    """Fit the statistics in the processor's centred frame.

    ``actions`` (N, D) object frame in the data layout with their objects' centres (N, 3);
    ``contact_points`` (M, 3) with their objects' centres ``contact_centres`` (M, 3). For an
    anchored token ``layout``, ``anchored_contacts[i]`` are the (centred) contacts row i is
    written with (as training writes them, positions dropped alike), which its residual is
    measured from. ``patches``: the contact patches the answers write (their rotation solve
    is then the point-to-point fit, with each training grasp's own patches). ``actions_first``:
    the answers write their action block before their contacts.
    """
    spec = spec if spec is not None else load_spec()
    a = np.array(actions, dtype=np.float64)
    a[:, :3] -= np.asarray(centres, dtype=np.float64)
    p = np.asarray(contact_points, dtype=np.float64) - np.asarray(contact_centres, np.float64)
    if spec.layout(layout).anchored:
        if anchored_contacts is None or len(anchored_contacts) != len(a):
            raise ValueError(f"anchored_contacts: layout {layout!r} needs each row's contacts")
        a = AnchoredEncoding(layout=layout, patches=patches).encode(a, anchored_contacts)
    return GraspTokenizer.fit(a, p, layout, spec, 0 if patches is None else patches.count,
                              actions_first)  # fmt: skip
