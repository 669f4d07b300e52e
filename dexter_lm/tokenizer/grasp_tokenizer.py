"""Grasp + contacts ↔ token strings (OpenVLA-style action tokenizer, DextER's token format).

Sequence grammar (token strings come from :mod:`dexter_lm.tokenizer.spec`)::

    [<|contact_start|> (<rh_link> [<pos_bin_x> <pos_bin_y> <pos_bin_z>])* <|contact_end|>]
    <|action_start|> <action_bin_k> × D <|action_end|>

- actions: per dimension, the training set's 1st–99th percentile [q01, q99] maps linearly to
  [-1, 1] (values outside are clipped), then [-1, 1] splits into ``n_action_bins`` uniform bins;
  a bin decodes to its centre, so inside [q01, q99] the error is at most half a bin;
- contact positions (object frame): the training set's min/max per axis splits into
  ``n_pos_bins`` uniform bins. A position outside [min, max] is an error by default
  (``clip=False``), because contact steering must not silently move a requested contact;
  training data passes ``clip=True``;
- a contact whose position is ``None`` is written as its link token alone (contact-position
  dropout in training, link-only steering at generation);
- with contact patches (``contact_patches`` K > 0; :mod:`dexter_lm.hand.patches`), every
  contact with a position also writes ``<patch_k>`` (k < K) after it: where on its link it
  sits;
- with ``actions_first`` the answer writes the action block before the contact block (the
  hand's shape first, then where it touches); decoding reads either order.

The statistics travel with the model (``grasp_tokenizer.json`` in the checkpoint folder).
"""

from __future__ import annotations

import json
import re
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dexter_lm.io.atomic import atomic_write_text
from dexter_lm.tokenizer.spec import TokenizerSpec, load_spec

FILENAME = "grasp_tokenizer.json"
FORMAT_VERSION = 1
AXES = ("x", "y", "z")
# A dimension that never varies in the training set still needs a non-empty range; this half
# width is far below anything a hand can resolve (µm / µrad) yet keeps the maths finite.
_MIN_HALF_SPAN = 5e-7

Contact = tuple[str, "np.ndarray | None"]


def _finite_array(name: str, value: Any, ndim: int, width: int | None = None) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: not a numeric array ({exc})") from None
    if arr.ndim != ndim or (width is not None and arr.shape[-1] != width):
        want = {1: f"({width},)", 2: f"(N, {width})"}[ndim]
        raise ValueError(f"{name}: expected shape {want}, got {tuple(arr.shape)}")
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"{name}: non-finite value {arr[idx]} at index {idx}")
    return arr


def _read_json(path: Path, what: str) -> dict[str, Any]:
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{what} {str(path)!r}: cannot read ({exc})") from None
    if not text.strip():
        raise ValueError(f"{what} {str(path)!r}: file is empty")
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{what} {str(path)!r}: invalid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{what} {str(path)!r}: expected a JSON object")
    return data


@dataclass
class NormalizationStats:
    """Training-set statistics: per action dim q01/q99, per contact axis min/max."""

    layout: str
    action_q01: np.ndarray  # (D,)
    action_q99: np.ndarray  # (D,)
    contact_min: np.ndarray  # (3,)
    contact_max: np.ndarray  # (3,)
    num_actions: int = 0  # how many samples the statistics came from (provenance only)
    num_contacts: int = 0

    def __post_init__(self) -> None:
        if not isinstance(self.layout, str) or not self.layout:
            raise ValueError(f"layout: expected a layout name, got {self.layout!r}")
        self.action_q01 = _finite_array("action_q01", self.action_q01, 1)
        dim = len(self.action_q01)
        self.action_q99 = _finite_array("action_q99", self.action_q99, 1, dim)
        self.contact_min = _finite_array("contact_min", self.contact_min, 1, 3)
        self.contact_max = _finite_array("contact_max", self.contact_max, 1, 3)
        bad = np.flatnonzero(self.action_q99 <= self.action_q01)
        if len(bad):
            i = int(bad[0])
            raise ValueError(
                f"action_q99: dim {i} has q99 {self.action_q99[i]} <= q01 {self.action_q01[i]}"
            )
        bad = np.flatnonzero(self.contact_max <= self.contact_min)
        if len(bad):
            i = int(bad[0])
            raise ValueError(
                f"contact_max: axis {AXES[i]} has max {self.contact_max[i]} <= "
                f"min {self.contact_min[i]}"
            )

    @property
    def dim(self) -> int:
        return len(self.action_q01)

    def to_dict(self) -> dict[str, Any]:
        return {
            "layout": self.layout,
            "action_q01": self.action_q01.tolist(),
            "action_q99": self.action_q99.tolist(),
            "contact_min": self.contact_min.tolist(),
            "contact_max": self.contact_max.tolist(),
            "num_actions": int(self.num_actions),
            "num_contacts": int(self.num_contacts),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> NormalizationStats:
        if not isinstance(data, dict):
            raise ValueError(f"normalization stats: expected a mapping, got {type(data).__name__}")
        required = ("layout", "action_q01", "action_q99", "contact_min", "contact_max")
        missing = [k for k in required if k not in data]
        if missing:
            raise ValueError(f"normalization stats: missing field(s) {missing}")
        return cls(
            layout=data["layout"],
            action_q01=data["action_q01"],
            action_q99=data["action_q99"],
            contact_min=data["contact_min"],
            contact_max=data["contact_max"],
            num_actions=int(data.get("num_actions", 0)),
            num_contacts=int(data.get("num_contacts", 0)),
        )

    def save(self, path: str | Path) -> None:
        atomic_write_text(Path(path), json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> NormalizationStats:
        return cls.from_dict(_read_json(Path(path), "normalization stats"))


def _widen_degenerate(lo: np.ndarray, hi: np.ndarray, what: str) -> tuple[np.ndarray, np.ndarray]:
    centre = (lo + hi) / 2
    half = np.maximum(_MIN_HALF_SPAN, 1e-9 * np.abs(centre))
    flat = (hi - lo) < 2 * half
    if flat.any():
        warnings.warn(
            f"{what}: dims {np.flatnonzero(flat).tolist()} do not vary in the training set; "
            f"their range is widened to ±{_MIN_HALF_SPAN:g} around the value",
            stacklevel=3,
        )
        lo = np.where(flat, centre - half, lo)
        hi = np.where(flat, centre + half, hi)
    return lo, hi


@dataclass
class DecodedGrasp:
    """What :meth:`GraspTokenizer.decode` returns.

    ``contacts`` keeps the sequence order; a link written without position tokens has
    ``None``. ``has_contact_block`` tells an empty contact block from an absent one.
    """

    action: np.ndarray  # (D,)
    contacts: list[Contact] = field(default_factory=list)
    layout: str = ""
    has_contact_block: bool = True
    patches: list[int | None] = field(default_factory=list)  # per contact, with patches only


class GraspTokenizer:
    """Quantizes grasp actions and contact positions into the spec's bin tokens and back."""

    def __init__(
        self,
        stats: NormalizationStats,
        spec: TokenizerSpec | None = None,
        contact_patches: int = 0,
        actions_first: bool = False,
    ) -> None:
        self.spec = spec if spec is not None else load_spec()
        self.stats = stats
        self.actions_first = bool(actions_first)
        if not 0 <= int(contact_patches) <= self.spec.n_patches:
            raise ValueError(f"contact_patches: {contact_patches} is not in "
                             f"0..{self.spec.n_patches} (the spec's patch tokens)")  # fmt: skip
        self.contact_patches = int(contact_patches)
        self.layout = self.spec.layout(stats.layout)
        if stats.dim != self.layout.dim:
            raise ValueError(
                f"stats: {stats.dim} action dims, layout {self.layout.name!r} has {self.layout.dim}"
            )
        s = self.spec
        self._link_of = {tok: link for tok, link in zip(s.link_tokens, s.links, strict=True)}
        self._pos_of = {tok: i for i, tok in enumerate(s.pos_tokens)}
        self._action_of = {tok: i for i, tok in enumerate(s.action_tokens)}
        self._patch_of = {tok: i for i, tok in enumerate(s.patch_tokens[: self.contact_patches])}
        self._bin_re = re.compile(rf"^<({s.pos_prefix}|{s.action_prefix})_(-?\d+)>$")
        # Tokens allowed after <|action_end|>: the end of the assistant turn / padding.
        self._trailing = {s.im_end, s.endoftext, s.pad_token, s.eos_token}

    # -- fitting ----------------------------------------------------------------------------

    @classmethod
    def fit(
        cls,
        actions: np.ndarray,
        contact_points: np.ndarray,
        layout: str,
        spec: TokenizerSpec | None = None,
        contact_patches: int = 0,
        actions_first: bool = False,
    ) -> GraspTokenizer:
        """Statistics from a training set: ``actions`` (N, D) in ``layout``, contacts (M, 3)."""
        spec = spec if spec is not None else load_spec()
        dim = spec.layout(layout).dim
        actions = _finite_array("actions", actions, 2, dim)
        points = _finite_array("contact_points", contact_points, 2, 3)
        if len(actions) == 0:
            raise ValueError("actions: empty (0 rows); need at least one grasp to fit")
        if len(points) == 0:
            raise ValueError("contact_points: empty (0 rows); need at least one contact to fit")
        q01, q99 = np.quantile(actions, [0.01, 0.99], axis=0)
        q01, q99 = _widen_degenerate(q01, q99, "actions")
        lo, hi = _widen_degenerate(points.min(axis=0), points.max(axis=0), "contact_points")
        stats = NormalizationStats(layout, q01, q99, lo, hi, len(actions), len(points))
        return cls(stats, spec, contact_patches, actions_first)

    # -- batched numeric paths --------------------------------------------------------------

    @property
    def action_dim(self) -> int:
        return self.layout.dim

    def action_bin_width(self) -> np.ndarray:
        """(D,) width of one action bin in action units (inside [q01, q99])."""
        return (self.stats.action_q99 - self.stats.action_q01) / self.spec.n_action_bins

    def position_bin_width(self) -> np.ndarray:
        """(3,) width of one position bin per axis, in metres."""
        return (self.stats.contact_max - self.stats.contact_min) / self.spec.n_pos_bins

    def normalize_actions(self, actions: np.ndarray) -> np.ndarray:
        """(N, D) actions → (N, D) in [-1, 1] (quantile normalization, clipped)."""
        a = _finite_array("actions", actions, 2, self.action_dim)
        q01, q99 = self.stats.action_q01, self.stats.action_q99
        return np.clip(2 * (a - q01) / (q99 - q01) - 1, -1.0, 1.0)

    def unnormalize_actions(self, normalized: np.ndarray) -> np.ndarray:
        n = _finite_array("normalized actions", normalized, 2, self.action_dim)
        q01, q99 = self.stats.action_q01, self.stats.action_q99
        return (n + 1) / 2 * (q99 - q01) + q01

    def actions_to_bins(self, actions: np.ndarray) -> np.ndarray:
        """(N, D) float actions → (N, D) int64 bins in 0 .. n_action_bins-1."""
        a = _finite_array("actions", actions, 2, self.action_dim)
        q01, q99 = self.stats.action_q01, self.stats.action_q99
        # Same as normalize_actions() mapped to [0, 1], without the extra rounding steps.
        u = np.clip((a - q01) / (q99 - q01), 0.0, 1.0)
        return self._unit_to_bins(u, self.spec.n_action_bins)

    def bins_to_actions(self, bins: np.ndarray) -> np.ndarray:
        """(N, D) int bins → (N, D) actions at the bin centres."""
        b = self._check_bins("action bins", bins, self.action_dim, self.spec.n_action_bins)
        n = (b + 0.5) / self.spec.n_action_bins * 2 - 1
        return self.unnormalize_actions(n)

    def positions_to_bins(self, xyz: np.ndarray, clip: bool = False) -> np.ndarray:
        """(M, 3) object-frame positions → (M, 3) int64 bins.

        Outside the fitted [min, max] per axis is a ValueError unless ``clip`` is true.
        """
        p = _finite_array("positions", xyz, 2, 3)
        return self._positions_to_bins(p, clip, lambda r: f"positions[{r}]")

    def _positions_to_bins(
        self, p: np.ndarray, clip: bool, label: Callable[[int], str]
    ) -> np.ndarray:
        lo, hi = self.stats.contact_min, self.stats.contact_max
        if not clip:
            outside = (p < lo) | (p > hi)
            if outside.any():
                r, c = (int(i) for i in np.argwhere(outside)[0])
                raise ValueError(
                    f"{label(r)}: {AXES[c]} = {float(p[r, c])!r} outside the tokenizer's range "
                    f"[{float(lo[c])!r}, {float(hi[c])!r}] (pass clip=True for training data)"
                )
        u = np.clip((p - lo) / (hi - lo), 0.0, 1.0)
        return self._unit_to_bins(u, self.spec.n_pos_bins)

    def bins_to_positions(self, bins: np.ndarray) -> np.ndarray:
        """(M, 3) int bins → (M, 3) positions at the bin centres."""
        b = self._check_bins("position bins", bins, 3, self.spec.n_pos_bins)
        lo, hi = self.stats.contact_min, self.stats.contact_max
        return lo + (b + 0.5) / self.spec.n_pos_bins * (hi - lo)

    @staticmethod
    def _unit_to_bins(u: np.ndarray, n_bins: int) -> np.ndarray:
        # u == 1 exactly would be bin n_bins: it belongs to the last bin.
        return np.minimum(np.floor(u * n_bins), n_bins - 1).astype(np.int64)

    @staticmethod
    def _check_bins(name: str, bins: Any, width: int, n_bins: int) -> np.ndarray:
        arr = np.asarray(bins)
        if arr.ndim != 2 or arr.shape[1] != width:
            raise ValueError(f"{name}: expected shape (N, {width}), got {tuple(arr.shape)}")
        if arr.size and not np.issubdtype(arr.dtype, np.integer):
            raise ValueError(f"{name}: expected integer bins, got dtype {arr.dtype}")
        bad = (arr < 0) | (arr >= n_bins)
        if bad.any():
            idx = tuple(int(i) for i in np.argwhere(bad)[0])
            raise ValueError(f"{name}: bin {int(arr[idx])} at {idx} out of range 0..{n_bins - 1}")
        return arr.astype(np.float64)

    # -- token strings ----------------------------------------------------------------------

    def encode_contacts(
        self,
        contacts: Sequence[Contact],
        *,
        include_positions: bool = True,
        clip: bool = False,
        close: bool = True,
        patches: Sequence[int | None] | None = None,
    ) -> list[str]:
        """The contact block; ``close=False`` leaves it open (a steering prefix to continue).
        ``patches``: each contact's patch, needed with contact patches for every contact whose
        position is written."""
        s = self.spec
        if patches is not None and len(patches) != len(contacts):
            raise ValueError(f"patches: {len(patches)} for {len(contacts)} contacts")
        tokens = [s.contact_start]
        seen: set[str] = set()
        links: list[str] = []
        rows: list[int] = []
        points: list[np.ndarray] = []
        for i, contact in enumerate(contacts):
            if not isinstance(contact, (tuple, list)) or len(contact) != 2:
                raise ValueError(f"contacts[{i}]: expected (link, xyz or None), got {contact!r}")
            link, xyz = contact
            if link not in self.spec.links:
                raise ValueError(
                    f"contacts[{i}]: unknown hand link {link!r}; expected one of {s.links}"
                )
            if link in seen:
                raise ValueError(f"contacts[{i}]: link {link!r} appears more than once")
            seen.add(link)
            links.append(link)
            if xyz is not None and include_positions:
                rows.append(i)
                points.append(_finite_array(f"contacts[{i}] ({link}) position", xyz, 1, 3))
        bins: dict[int, np.ndarray] = {}
        if points:

            def label(k: int) -> str:
                return f"contacts[{rows[k]}] ({links[rows[k]]}) position"

            bins = dict(
                zip(rows, self._positions_to_bins(np.stack(points), clip, label), strict=True)
            )
        for i, link in enumerate(links):
            tokens.append(s.link_tokens[s.links.index(link)])
            if i in bins:
                tokens.extend(s.pos_tokens[int(b)] for b in bins[i])
                if self.contact_patches:
                    k = None if patches is None else patches[i]
                    if k is None or not 0 <= int(k) < self.contact_patches:
                        raise ValueError(f"contacts[{i}] ({link}): patch {k!r} is not in "
                                         f"0..{self.contact_patches - 1}")  # fmt: skip
                    tokens.append(s.patch_tokens[int(k)])
        if close:
            tokens.append(s.contact_end)
        return tokens

    def encode_action(self, action: np.ndarray) -> list[str]:
        a = _finite_array("action", action, 1, self.action_dim)
        bins = self.actions_to_bins(a[None])[0]
        s = self.spec
        return [s.action_start, *(s.action_tokens[int(b)] for b in bins), s.action_end]

    def encode(
        self,
        action: np.ndarray,
        contacts: Sequence[Contact] | None = None,
        *,
        include_positions: bool = True,
        clip: bool = False,
        patches: Sequence[int | None] | None = None,
    ) -> list[str]:
        """One grasp → token strings. ``contacts=None`` omits the contact block entirely.

        ``include_positions=False`` writes link tokens only; ``clip`` clamps contact positions
        into the fitted range instead of raising (training data only).
        """
        action_tokens = self.encode_action(action)
        if contacts is None:
            return action_tokens
        contact_tokens = self.encode_contacts(
            contacts, include_positions=include_positions, clip=clip, patches=patches
        )
        if self.actions_first:
            return action_tokens + contact_tokens
        return contact_tokens + action_tokens

    def decode(self, tokens: Sequence[str]) -> DecodedGrasp:
        """Token strings → :class:`DecodedGrasp`; a malformed sequence is a ValueError naming
        the index and the token where it goes wrong.

        Accepted: an optional contact block, the action block, then only end-of-turn / padding
        tokens (``<|im_end|>``, ``<|endoftext|>``).
        """
        s = self.spec
        toks = list(tokens)
        for i, t in enumerate(toks):
            if not isinstance(t, str):
                raise ValueError(f"tokens[{i}]: expected a token string, got {t!r}")
        i = 0
        contacts: list[Contact] = []
        patches: list[int | None] = []
        pos_bins: list[list[int]] = []
        pos_owner: list[int] = []
        has_block = bool(toks) and toks[0] == s.contact_start
        if has_block:
            i = self._read_contacts(toks, 1, contacts, patches, pos_bins, pos_owner)
        start_what = s.action_start if has_block else f"{s.contact_start} or {s.action_start}"
        if self._expect(toks, i, start_what) != s.action_start:
            self._fail(toks, i, start_what)
        i += 1
        bins: list[int] = []
        while i < len(toks) and toks[i] in self._action_of:
            if len(bins) == self.action_dim:
                raise ValueError(
                    f"tokens[{i}]: expected {s.action_end} after {self.action_dim} action bins "
                    f"(layout {self.layout.name!r}), got {toks[i]!r}"
                )
            bins.append(self._action_of[toks[i]])
            i += 1
        full = len(bins) == self.action_dim
        end_what = s.action_end if full else f"<{s.action_prefix}_*> or {s.action_end}"
        t = self._expect(toks, i, end_what)
        if t != s.action_end:
            self._fail(toks, i, end_what)
        if not full:
            raise ValueError(
                f"tokens[{i}]: {t!r} after {len(bins)} action bins; layout "
                f"{self.layout.name!r} needs {self.action_dim}"
            )
        if not has_block and i + 1 < len(toks) and toks[i + 1] == s.contact_start:
            # the actions-first order: the contact block after the action block
            has_block = True
            i = self._read_contacts(toks, i + 2, contacts, patches, pos_bins, pos_owner) - 1
        last = s.contact_end if has_block and toks[i] == s.contact_end else s.action_end
        for j in range(i + 1, len(toks)):
            if toks[j] not in self._trailing:
                self._fail(toks, j, "nothing but end-of-turn tokens after " + last)
        action = self.bins_to_actions(np.asarray([bins], dtype=np.int64))[0]
        if pos_bins:
            xyz = self.bins_to_positions(np.asarray(pos_bins, dtype=np.int64))
            for owner, p in zip(pos_owner, xyz, strict=True):
                contacts[owner] = (contacts[owner][0], p)
        return DecodedGrasp(action, contacts, self.layout.name, has_block, patches)

    def _read_contacts(self, toks, i, contacts, patches, pos_bins, pos_owner) -> int:
        """The contact block whose first link (or end) is at ``toks[i]`` (just after
        ``<|contact_start|>``), appended to the lists; → the index after its end."""
        s = self.spec
        seen: set[str] = set()
        while True:
            t = self._expect(toks, i, "a link token or " + s.contact_end)
            if t == s.contact_end:
                i += 1
                break
            if t not in self._link_of:
                self._fail(toks, i, "a link token or " + s.contact_end)
            link = self._link_of[t]
            if link in seen:
                raise ValueError(f"tokens[{i}]: {t!r} repeats a link already in the contacts")
            seen.add(link)
            i += 1
            if i < len(toks) and toks[i] in self._pos_of:
                xyz = []
                for axis in AXES:
                    what = f"<{s.pos_prefix}_*> for the {axis} of {t}"
                    p = self._expect(toks, i, what)
                    if p not in self._pos_of:
                        self._fail(toks, i, what)
                    xyz.append(self._pos_of[p])
                    i += 1
                pos_owner.append(len(contacts))
                pos_bins.append(xyz)
                if self.contact_patches:
                    what = (f"<{s.patch_prefix}_*> (a patch below {self.contact_patches}) "
                            f"after {t}'s position")  # fmt: skip
                    k = self._expect(toks, i, what)
                    if k not in self._patch_of:
                        self._fail(toks, i, what)
                    patches.append(self._patch_of[k])
                    i += 1
            elif self.contact_patches:
                patches.append(None)
            contacts.append((link, None))
        return i

    def _expect(self, toks: list[str], i: int, what: str) -> str:
        if i >= len(toks):
            raise ValueError(
                f"tokens[{i}]: sequence ends after {len(toks)} tokens, expected {what}"
            )
        return toks[i]

    def _fail(self, toks: list[str], i: int, what: str) -> None:
        t = toks[i]
        m = self._bin_re.match(t)
        if m:
            n = self.spec.n_pos_bins if m.group(1) == self.spec.pos_prefix else None
            n = n if n is not None else self.spec.n_action_bins
            if not 0 <= int(m.group(2)) < n:
                raise ValueError(f"tokens[{i}]: {t!r} is out of range (bins are 0..{n - 1})")
        known = t in self._link_of or t in self._pos_of or t in self._action_of
        known = known or t in self._patch_of
        known = known or t in self.spec.special_tokens()
        reason = "" if known else " (not a spec token)"
        raise ValueError(f"tokens[{i}]: expected {what}, got {t!r}{reason}")

    # -- persistence ------------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        return {
            "format_version": FORMAT_VERSION,
            "spec_version": self.spec.version,
            "layout": self.layout.name,
            "layout_fields": list(self.layout.fields),
            "n_action_bins": self.spec.n_action_bins,
            "n_pos_bins": self.spec.n_pos_bins,
            "contact_patches": self.contact_patches,
            "actions_first": self.actions_first,
            "stats": self.stats.to_dict(),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any], spec: TokenizerSpec | None = None) -> GraspTokenizer:
        spec = spec if spec is not None else load_spec()
        if data.get("spec_version") not in spec.reads:
            raise ValueError(
                f"grasp tokenizer: spec_version {data.get('spec_version')!r} is not one the "
                f"installed spec reads ({list(spec.reads)})"
            )
        for key, want in (
            ("n_action_bins", spec.n_action_bins),
            ("n_pos_bins", spec.n_pos_bins),
        ):
            if data.get(key) != want:
                raise ValueError(
                    f"grasp tokenizer: {key} {data.get(key)!r} does not match the spec ({want})"
                )
        if "stats" not in data:
            raise ValueError("grasp tokenizer: missing field 'stats'")
        tok = cls(NormalizationStats.from_dict(data["stats"]), spec,
                  int(data.get("contact_patches", 0)),
                  bool(data.get("actions_first", False)))  # fmt: skip
        fields = data.get("layout_fields")
        if fields is not None and list(fields) != list(tok.layout.fields):
            raise ValueError(
                f"grasp tokenizer: layout {tok.layout.name!r} fields differ from the spec's"
            )
        return tok

    def save_pretrained(self, directory: str | Path) -> Path:
        """Write ``<directory>/grasp_tokenizer.json`` atomically; returns its path."""
        path = Path(directory) / FILENAME
        atomic_write_text(path, json.dumps(self.to_dict(), indent=2) + "\n")
        return path

    @classmethod
    def from_pretrained(
        cls, directory: str | Path, spec: TokenizerSpec | None = None
    ) -> GraspTokenizer:
        """Load from a folder holding ``grasp_tokenizer.json`` (or from that file itself)."""
        path = Path(directory)
        if path.is_dir() or not path.suffix:
            path = path / FILENAME
        return cls.from_dict(_read_json(path, "grasp tokenizer"), spec)

    def __repr__(self) -> str:
        return (
            f"GraspTokenizer(layout={self.layout.name!r}, dim={self.action_dim}, "
            f"action_bins={self.spec.n_action_bins}, pos_bins={self.spec.n_pos_bins}, "
            f"contact_patches={self.contact_patches}, actions_first={self.actions_first})"
        )
