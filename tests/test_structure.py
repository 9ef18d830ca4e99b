"""The package's shape, read from its source with ``ast``: imports flow one way through the
layers of ../shared/DESIGN.md (no circle between modules, no back arrow between packages —
imports inside functions and under TYPE_CHECKING count like any other), modules stay under
400 lines and functions under 80 lines of body."""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"

#: The layers, lowest first: a module may import its own package and packages of its layer or
#: below, never above (within a layer, the package graph must still be acyclic).
LAYERS = [
    {"visloc", "errors", "types", "config"},
    {"engine", "io"},
    {"features", "index", "geometry"},
    {"matching"},
    {"store"},
    {"methods"},
    {"mapping", "tracking"},
    {"session"},
    {"eval", "actions", "results", "api", "demo"},
    {"cli", "service", "__main__"},
]
MAX_MODULE_LINES = 400
MAX_FUNCTION_LINES = 80


def module_files() -> dict[str, Path]:
    """Every module of the package by its dotted name."""
    found = {}
    for path in sorted((SRC / "visloc").rglob("*.py")):
        parts = list(path.relative_to(SRC).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        found[".".join(parts)] = path
    return found


def imported(module: str, path: Path, known: set[str]) -> set[str]:
    """The package's modules ``module`` imports, anywhere in its source."""
    is_package = path.name == "__init__.py"
    targets: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = module.split(".") if is_package else module.split(".")[:-1]
                anchor = anchor[: len(anchor) - (node.level - 1)]
                base = ".".join([*anchor, *([node.module] if node.module else [])])
            # ``from package import module`` imports that module (a name's own package else).
            names = [
                f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names
            ]
        for name in names:
            while name and name not in known:
                name = name.rpartition(".")[0]
            if name and name != module:
                targets.add(name)
    return targets


def import_graph() -> dict[str, set[str]]:
    """Module -> the package's modules it imports."""
    files = module_files()
    known = set(files)
    return {module: imported(module, path, known) for module, path in files.items()}


def package_of(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "visloc"


def cycle_in(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of the graph (its nodes in order), or None."""
    state: dict[str, int] = {}
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return [*path[path.index(nxt) :], nxt]
            if nxt not in state:
                found = visit(nxt)
                if found:
                    return found
        state[node] = 2
        path.pop()
        return None

    for node in sorted(graph):
        if node not in state:
            found = visit(node)
            if found:
                return found
    return None


def test_the_layer_checks_find_a_cycle_and_a_back_arrow():
    assert cycle_in({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert cycle_in({"a": {"b"}, "b": set()}) is None
    rank = {p: k for k, layer in enumerate(LAYERS) for p in layer}
    assert rank["tracking"] < rank["session"] and rank["methods"] < rank["mapping"]


def test_no_module_imports_in_a_circle():
    assert cycle_in(import_graph()) is None


def test_packages_import_down_the_layers_only():
    rank = {package: k for k, layer in enumerate(LAYERS) for package in layer}
    packages: dict[str, set[str]] = defaultdict(set)
    for module, targets in import_graph().items():
        for target in targets:
            if package_of(target) != package_of(module):
                packages[package_of(module)].add(package_of(target))
    unknown = set(packages) - set(rank)
    assert not unknown, f"packages in no layer (add them to LAYERS): {sorted(unknown)}"
    upward = [
        f"{a} -> {b}" for a, targets in packages.items() for b in targets if rank[b] > rank[a]
    ]
    assert not upward, f"imports up the layers: {upward}"
    assert cycle_in(packages) is None


def body_lines(node: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    """Lines from the first statement after the docstring to the end of the function."""
    body = node.body
    first = body[0]
    if (
        isinstance(first, ast.Expr)
        and isinstance(first.value, ast.Constant)
        and isinstance(first.value.value, str)
        and len(body) > 1
    ):
        first = body[1]
    return int(node.end_lineno or node.lineno) - first.lineno + 1


@pytest.mark.parametrize("kind", ["modules", "functions"])
def test_modules_and_functions_stay_short(kind):
    too_long = []
    for module, path in module_files().items():
        text = path.read_text()
        if kind == "modules" and len(text.splitlines()) > MAX_MODULE_LINES:
            too_long.append(f"{module}: {len(text.splitlines())} lines")
        if kind == "functions":
            for node in ast.walk(ast.parse(text)):
                if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                    n = body_lines(node)
                    if n > MAX_FUNCTION_LINES:
                        too_long.append(f"{module}.{node.name}: {n} lines")
    assert not too_long, too_long
