"""The tokenizer spec (``tokenizer_spec/spec.yaml``) as a frozen, validated dataclass.

The YAML file is the single source of truth for every special token, the bin counts and the
action layouts; everything that needs a token string asks a :class:`TokenizerSpec` for it.
"""

from __future__ import annotations

import functools
import importlib.resources
import re
import string
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

SUPPORTED_VERSIONS = (1, 2, 3)
SPEC_FILENAME = "spec.yaml"
_TOKEN_RE = re.compile(r"^<[^<>\s]+>$")
_PREFIX_RE = re.compile(r"^[a-z][a-z0-9_]*$")


@dataclass(frozen=True)
class ActionLayout:
    """A named action vector: one ``<action_bin_k>`` per field, in ``fields`` order."""

    name: str
    fields: tuple[str, ...]
    description: str = ""
    # an anchored layout writes the palm position relative to the contacts it follows and is
    # decoded into ``decodes_to`` (see dexter_lm.tokenizer.anchored)
    decodes_to: str | None = None

    @property
    def anchored(self) -> bool:
        return self.decodes_to is not None

    @property
    def dim(self) -> int:
        return len(self.fields)


@dataclass(frozen=True)
class TokenizerSpec:
    """Every special token of dexter-lm, in one place. Build it with :func:`load_spec`."""

    version: int
    im_start: str
    im_end: str
    endoftext: str
    pad_token: str
    eos_token: str
    vision_start: str
    vision_pad: str
    vision_end: str
    contact_start: str
    contact_end: str
    action_start: str
    action_end: str
    links: tuple[str, ...]
    pos_prefix: str
    n_pos_bins: int
    action_prefix: str
    n_action_bins: int
    layouts: Mapping[str, ActionLayout] = field(hash=False)
    system_prompt: str
    user_template: str
    source: str = field(default="", compare=False)
    # spec versions whose checkpoints this spec reads (same tokens, counts and layouts, and
    # possibly more layouts)
    reads: tuple[int, ...] = ()
    # contact patch tokens (version 3): "<patch_k>", k < n_patches; none in older specs
    patch_prefix: str = "patch"
    n_patches: int = 0

    # -- token lists ------------------------------------------------------------------------

    @property
    def chat_tokens(self) -> list[str]:
        return _unique([self.im_start, self.im_end, self.endoftext])

    @property
    def vision_tokens(self) -> list[str]:
        return [self.vision_start, self.vision_pad, self.vision_end]

    @property
    def delimiter_tokens(self) -> list[str]:
        return [self.contact_start, self.contact_end, self.action_start, self.action_end]

    @functools.cached_property
    def link_tokens(self) -> list[str]:
        return [f"<{link}>" for link in self.links]

    @functools.cached_property
    def pos_tokens(self) -> list[str]:
        return [f"<{self.pos_prefix}_{i}>" for i in range(self.n_pos_bins)]

    @functools.cached_property
    def action_tokens(self) -> list[str]:
        return [f"<{self.action_prefix}_{i}>" for i in range(self.n_action_bins)]

    @functools.cached_property
    def patch_tokens(self) -> list[str]:
        return [f"<{self.patch_prefix}_{i}>" for i in range(self.n_patches)]

    def special_tokens(self) -> list[str]:
        """All spec tokens in a fixed order: chat, vision, delimiters, links, pos, action bins,
        contact patches (last: a spec that adds them keeps every older token's place)."""
        return (
            self.chat_tokens
            + self.vision_tokens
            + self.delimiter_tokens
            + self.link_tokens
            + self.pos_tokens
            + self.action_tokens
            + self.patch_tokens
        )

    # -- single tokens ----------------------------------------------------------------------

    def link_token(self, link: str) -> str:
        if link not in self.links:
            raise ValueError(f"link: unknown hand link {link!r}; expected one of {self.links}")
        return f"<{link}>"

    def pos_token(self, i: int) -> str:
        if not 0 <= int(i) < self.n_pos_bins:
            raise ValueError(f"pos bin: {i} out of range 0..{self.n_pos_bins - 1}")
        return self.pos_tokens[int(i)]

    def action_token(self, i: int) -> str:
        if not 0 <= int(i) < self.n_action_bins:
            raise ValueError(f"action bin: {i} out of range 0..{self.n_action_bins - 1}")
        return self.action_tokens[int(i)]

    def layout(self, name: str) -> ActionLayout:
        if name not in self.layouts:
            raise ValueError(f"layout: unknown action layout {name!r}; known: {list(self.layouts)}")
        return self.layouts[name]

    def user_text(self, instruction: str) -> str:
        return self.user_template.format(instruction=instruction)


def _unique(tokens: list[str]) -> list[str]:
    return list(dict.fromkeys(tokens))


def _get(data: Mapping[str, Any], key: str, where: str, kind: type) -> Any:
    if not isinstance(data, Mapping) or key not in data:
        raise ValueError(f"{where}.{key}: missing")
    value = data[key]
    if kind is int and isinstance(value, bool) or not isinstance(value, kind):
        raise ValueError(f"{where}.{key}: expected {kind.__name__}, got {value!r}")
    return value


def _token(data: Mapping[str, Any], key: str, where: str) -> str:
    value = _get(data, key, where, str)
    if not _TOKEN_RE.match(value):
        raise ValueError(f"{where}.{key}: {value!r} is not a token of the form <...>")
    return value


def spec_from_dict(data: Mapping[str, Any], source: str = "<dict>") -> TokenizerSpec:
    """Validate a parsed spec file; every error names the offending key and value."""
    if not isinstance(data, Mapping):
        raise ValueError(f"tokenizer spec {source}: expected a mapping, got {type(data).__name__}")
    version = _get(data, "version", "spec", int)
    if version not in SUPPORTED_VERSIONS:
        raise ValueError(f"spec.version: {version} unsupported; supported: {SUPPORTED_VERSIONS}")
    chat = _get(data, "chat", "spec", Mapping)
    vision = _get(data, "vision", "spec", Mapping)
    grasp = _get(data, "grasp", "spec", Mapping)
    links = _get(data, "links", "spec", list)
    for i, link in enumerate(links):
        if not isinstance(link, str) or not _TOKEN_RE.match(f"<{link}>"):
            raise ValueError(f"spec.links[{i}]: invalid link name {link!r}")
    if len(set(links)) != len(links):
        dup = next(link for link in links if links.count(link) > 1)
        raise ValueError(f"spec.links: {dup!r} listed twice")

    bins = _get(data, "bins", "spec", Mapping)
    counts: dict[str, tuple[str, int]] = {}
    for kind in ("position", "action"):
        b = _get(bins, kind, "spec.bins", Mapping)
        prefix = _get(b, "prefix", f"spec.bins.{kind}", str)
        count = _get(b, "count", f"spec.bins.{kind}", int)
        if not _PREFIX_RE.match(prefix):
            raise ValueError(f"spec.bins.{kind}.prefix: invalid prefix {prefix!r}")
        if count < 2:
            raise ValueError(f"spec.bins.{kind}.count: {count} (need >= 2)")
        counts[kind] = (prefix, count)

    layouts: dict[str, ActionLayout] = {}
    for name, entry in _get(data, "layouts", "spec", Mapping).items():
        fields = _get(entry, "fields", f"spec.layouts.{name}", list)
        if not fields or not all(isinstance(f, str) for f in fields):
            raise ValueError(f"spec.layouts.{name}.fields: expected a list of names, got {fields}")
        if len(set(fields)) != len(fields):
            raise ValueError(f"spec.layouts.{name}.fields: duplicate field names")
        desc = entry.get("description", "")
        target = entry.get("decodes_to")
        if target is not None and not isinstance(target, str):
            raise ValueError(f"spec.layouts.{name}.decodes_to: expected a layout name")
        layouts[str(name)] = ActionLayout(str(name), tuple(fields), str(desc).strip(), target)
    if not layouts:
        raise ValueError("spec.layouts: no action layout defined")
    for name, layout in layouts.items():
        target = layouts.get(layout.decodes_to) if layout.anchored else None
        if layout.anchored and (target is None or target.anchored):
            raise ValueError(
                f"spec.layouts.{name}.decodes_to: {layout.decodes_to!r} is not a plain layout"
            )
    patch_prefix, n_patches = "patch", 0
    if "patches" in data:
        pt = _get(data, "patches", "spec", Mapping)
        patch_prefix = _get(pt, "prefix", "spec.patches", str)
        n_patches = _get(pt, "count", "spec.patches", int)
        if not _PREFIX_RE.match(patch_prefix):
            raise ValueError(f"spec.patches.prefix: invalid prefix {patch_prefix!r}")
        if n_patches < 1:
            raise ValueError(f"spec.patches.count: {n_patches} (need >= 1)")
    reads = data.get("reads", [])
    if not isinstance(reads, list) or not all(isinstance(v, int) for v in reads):
        raise ValueError(f"spec.reads: expected a list of versions, got {reads!r}")

    prompt = _get(data, "prompt", "spec", Mapping)
    template = _get(prompt, "user_template", "spec.prompt", str)
    placeholders = [f for _, f, _, _ in string.Formatter().parse(template) if f is not None]
    if placeholders != ["instruction"]:
        raise ValueError(
            f"spec.prompt.user_template: must contain exactly one {{instruction}} placeholder, "
            f"found {placeholders}"
        )

    spec = TokenizerSpec(
        version=version,
        im_start=_token(chat, "im_start", "spec.chat"),
        im_end=_token(chat, "im_end", "spec.chat"),
        endoftext=_token(chat, "endoftext", "spec.chat"),
        pad_token=_token(chat, "pad_token", "spec.chat"),
        eos_token=_token(chat, "eos_token", "spec.chat"),
        vision_start=_token(vision, "start", "spec.vision"),
        vision_pad=_token(vision, "pad", "spec.vision"),
        vision_end=_token(vision, "end", "spec.vision"),
        contact_start=_token(grasp, "contact_start", "spec.grasp"),
        contact_end=_token(grasp, "contact_end", "spec.grasp"),
        action_start=_token(grasp, "action_start", "spec.grasp"),
        action_end=_token(grasp, "action_end", "spec.grasp"),
        links=tuple(links),
        pos_prefix=counts["position"][0],
        n_pos_bins=counts["position"][1],
        action_prefix=counts["action"][0],
        n_action_bins=counts["action"][1],
        layouts=layouts,
        system_prompt=_get(prompt, "system", "spec.prompt", str),
        user_template=template,
        source=source,
        reads=tuple(sorted({version, *reads})),
        patch_prefix=patch_prefix,
        n_patches=n_patches,
    )
    for key in ("pad_token", "eos_token"):
        if getattr(spec, key) not in spec.chat_tokens:
            raise ValueError(f"spec.chat.{key}: {getattr(spec, key)!r} is not a chat token")
    tokens = spec.special_tokens()
    if len(set(tokens)) != len(tokens):
        dup = next(t for t in tokens if tokens.count(t) > 1)
        raise ValueError(f"tokenizer spec {source}: token {dup!r} defined twice")
    return spec


def load_spec(path: str | Path | None = None) -> TokenizerSpec:
    """Read and validate a spec file; ``None`` reads the packaged ``tokenizer_spec/spec.yaml``."""
    if path is None:
        return _default_spec()
    return _read_spec(Path(path))


@functools.lru_cache(maxsize=1)
def _default_spec() -> TokenizerSpec:
    resource = importlib.resources.files("tokenizer_spec").joinpath(SPEC_FILENAME)
    return spec_from_dict(_parse(resource.read_text(encoding="utf-8"), str(resource)), "default")


def _read_spec(path: Path) -> TokenizerSpec:
    if path.is_dir():
        path = path / SPEC_FILENAME
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"tokenizer spec {str(path)!r}: cannot read ({exc})") from None
    return spec_from_dict(_parse(text, str(path)), str(path))


def _parse(text: str, source: str) -> Any:
    if not text.strip():
        raise ValueError(f"tokenizer spec {source!r}: file is empty")
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ValueError(f"tokenizer spec {source!r}: invalid YAML ({exc})") from None
