"""The package's import graph: no cycles, and every import points down the pipeline's layers.

Read from the source with :mod:`ast` (module-level imports and the lazy ones inside functions
alike, since a lazy import that climbs back up is still a cycle a reader has to follow). The
layers are the ones docs/ARCHITECTURE.md draws; a module may import its own layer's modules
and lower layers, never a higher one, and stage packages (layer 5) never import each other.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "teachers"

#: Module-name prefix -> layer, most specific first (docs/ARCHITECTURE.md, "Dependencies").
#: Inside data/ (layer 1) the roles are ordered too: geometry, then the on-disk formats, then
#: the model-facing view, then the sources and the tools on top.
LAYERS: tuple[tuple[str, float], ...] = (
    ("teachers.errors", 0), ("teachers.config", 0), ("teachers.progress", 0),
    ("teachers.parallel", 0),
    ("teachers.data.geometry", 1.0), ("teachers.data.formats", 1.1),
    ("teachers.data.view", 1.2), ("teachers.data.sources", 1.3), ("teachers.data.tools", 1.3),
    ("teachers.data", 1.0),
    ("teachers.metrics", 2), ("teachers.losses", 2),
    ("teachers.models", 3),
    ("teachers.train", 4),
    ("teachers.ensemble", 5), ("teachers.cluster", 5), ("teachers.evaluate", 5),
    ("teachers.plotting", 5),
    ("teachers.pipeline", 6), ("teachers.ablate", 6), ("teachers.report", 6),
    ("teachers.cli", 7), ("teachers.__main__", 7),
    ("teachers", 0),  # the package itself: only __version__
)
#: Layers whose packages never import each other: the stages, and data's sources and tools.
SIBLING_FREE = {5: 2, 1.3: 3}  # layer -> how many name parts make one package


def module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def layer(module: str) -> float:
    for prefix, rank in LAYERS:
        if module == prefix or module.startswith(prefix + "."):
            return rank
    raise AssertionError(f"{module}: no layer in tests/test_imports.py LAYERS")


def sibling_package(module: str, parts: int) -> str:
    """``teachers.cluster.stage`` -> ``teachers.cluster`` (2 parts); ``teachers.evaluate`` as is."""
    return ".".join(module.split(".")[:parts])


def imports_of(path: Path, modules: set[str]) -> set[str]:
    """The package modules ``path`` imports, lazy imports included.

    ``from teachers.x import y`` counts ``teachers.x.y`` where that is a module, else
    ``teachers.x``.
    """
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names if alias.name in modules)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            for alias in node.names:
                sub = f"{node.module}.{alias.name}"
                if sub in modules:
                    found.add(sub)
                elif node.module in modules:
                    found.add(node.module)
    return found


def import_graph() -> dict[str, set[str]]:
    paths = sorted(PACKAGE.rglob("*.py"))
    modules = {module_name(p) for p in paths}
    graph = {}
    for path in paths:
        name = module_name(path)
        graph[name] = {m for m in imports_of(path, modules) if m != name}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


# Hand-worked cases of the checker itself, so that a broken checker cannot pass silently.
@pytest.mark.parametrize(("graph", "expected"), [
    ({"a": {"b"}, "b": set()}, []),
    ({"a": {"b"}, "b": {"a"}}, [["a", "b"]]),
    ({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}, [["a", "b", "c"]]),
    ({"a": {"b"}, "b": {"a"}, "c": {"d"}, "d": {"c"}}, [["a", "b"], ["c", "d"]]),
], ids=["chain", "pair", "triangle-plus-tail", "two-pairs"])
def test_cycle_finder(graph: dict[str, set[str]], expected: list[list[str]]) -> None:
    assert sorted(cycles(graph)) == expected


@pytest.mark.parametrize(("module", "expected"), [
    ("teachers.errors", 0), ("teachers.data", 1.0), ("teachers.data.geometry", 1.0),
    ("teachers.data.formats.scenario", 1.1), ("teachers.data.view.features", 1.2),
    ("teachers.data.sources.womd.adapter", 1.3), ("teachers.data.tools.summary", 1.3),
    ("teachers.metrics.names", 2), ("teachers.evaluate", 5), ("teachers.cli.main", 7),
])
def test_layer_of_module(module: str, expected: float) -> None:
    assert layer(module) == expected


@pytest.mark.parametrize(("module", "parts", "expected"), [
    ("teachers.cluster.stage", 2, "teachers.cluster"),
    ("teachers.evaluate", 2, "teachers.evaluate"),
    ("teachers.data.sources.womd.adapter", 3, "teachers.data.sources"),
])
def test_sibling_package(module: str, parts: int, expected: str) -> None:
    assert sibling_package(module, parts) == expected


def test_checker_sees_lazy_imports(tmp_path: Path) -> None:
    source = tmp_path / "m.py"
    source.write_text("import os\n\ndef f():\n    from teachers.data.formats import shards\n"
                      "    from teachers.errors import ConfigError\n")
    modules = {"teachers.data", "teachers.data.formats", "teachers.data.formats.shards",
               "teachers.errors"}
    assert imports_of(source, modules) == {"teachers.data.formats.shards", "teachers.errors"}


def test_no_import_cycles() -> None:
    assert cycles(import_graph()) == []


def test_imports_point_down_the_layers() -> None:
    upward = []
    for module, targets in sorted(import_graph().items()):
        for target in sorted(targets):
            if layer(target) > layer(module):
                upward.append(f"{module} (layer {layer(module)}) imports {target} "
                              f"(layer {layer(target)})")
            elif layer(module) == layer(target) and layer(module) in SIBLING_FREE:
                parts = SIBLING_FREE[layer(module)]
                if sibling_package(module, parts) != sibling_package(target, parts):
                    upward.append(f"{module} imports its sibling {target}")
    assert upward == []
