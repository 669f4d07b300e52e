"""The layers point one way, and no module imports itself in a circle.

Every import is parsed, at the top of a module or inside a function:

    application   dexter_lm.cli (the dexter command and its drivers)   may import everything
    data_prep     objects, synthesis, contacts, dataset, importers      imports eval, dexter_lm
    eval          scene, protocols, metrics, report                     imports dexter_lm
    dexter_lm     hand, grasp, tokenizer, modeling, training,           imports none of those
                  generation, refinement (and tokenizer_spec, data)
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("dexter_lm", "eval", "data_prep", "tokenizer_spec")
# what each layer may import (besides itself)
ALLOWED = {
    "library": {"library"},
    "eval": {"library", "eval"},
    "data_prep": {"library", "eval", "data_prep"},
    "application": {"library", "eval", "data_prep", "application"},
}


def layer(module: str) -> str:
    if module == "dexter_lm.cli" or module.startswith("dexter_lm.cli."):
        return "application"
    top = module.split(".")[0]
    return {"eval": "eval", "data_prep": "data_prep"}.get(top, "library")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def project_modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in (ROOT / pkg).rglob("*.py"):
            out[_module_name(path)] = path
    return out


def imports_of(path: Path, module: str, known: set[str]) -> list[tuple[str, int, bool]]:
    """(imported project module, line, inside a function) for every import in ``path``."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    is_pkg = path.name == "__init__.py"
    found = []

    def visit(node: ast.AST, nested: bool) -> None:
        for child in ast.iter_child_nodes(node):
            inner = nested or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef))
            if isinstance(child, ast.Import):
                names = [a.name for a in child.names]
            elif isinstance(child, ast.ImportFrom):
                base = child.module or ""
                if child.level:
                    parts = module.split(".")
                    keep = len(parts) - child.level + (1 if is_pkg else 0)
                    base = ".".join(parts[:keep] + ([base] if base else []))
                # `from pkg import sub` imports the submodule pkg.sub when there is one
                names = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base
                         for a in child.names]  # fmt: skip
            else:
                visit(child, inner)
                continue
            for name in names:
                if name.split(".")[0] in PACKAGES:
                    # the longest project module that the dotted name starts with
                    parts = name.split(".")
                    while parts and ".".join(parts) not in known:
                        parts.pop()
                    if parts:
                        found.append((".".join(parts), child.lineno, nested))

    visit(tree, False)
    return found


MODULES = project_modules()
GRAPH = {
    m: imports_of(p, m, set(MODULES)) for m, p in sorted(MODULES.items())
}  # module → [(imported, line, nested)]


def test_the_parser_sees_both_kinds_of_import():
    # a known top-level import and a known import inside a function
    edges = {(m, t) for m, imps in GRAPH.items() for t, _, _ in imps}
    assert ("dexter_lm.grasp.grasp", "dexter_lm.grasp.constants") in edges
    nested = {(m, t) for m, imps in GRAPH.items() for t, _, n in imps if n}
    assert any(m.startswith("dexter_lm.cli.") for m, _ in nested)


@pytest.mark.parametrize("importer", sorted(MODULES))
def test_layers_point_one_way(importer):
    bad = [
        f"{MODULES[importer].relative_to(ROOT)}:{line} imports {target} "
        f"({layer(importer)} → {layer(target)})"
        for target, line, _ in GRAPH[importer]
        if layer(target) not in ALLOWED[layer(importer)]
    ]
    assert not bad, "\n".join(bad)


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, on, stack, out = {}, {}, set(), [], []
    counter = [0]

    def strong(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            strong(v)
    return out


def test_no_import_cycles():
    graph = {m: {t for t, _, _ in imps if t != m} for m, imps in GRAPH.items()}
    assert _cycles(graph) == []


def test_cycle_finder_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
