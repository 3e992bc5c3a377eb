"""The package graph has no cycle, the configurations are leaves, and docs/architecture.md lists
every dependency the code has.

The graph is read from the source: every import, at the top, inside functions and under
``TYPE_CHECKING``, and every ``importlib.import_module`` of a literal name. Its nodes are the
packages and top-level modules under ``ofpilot``, except that ``ofpilot.config``,
``ofpilot.presets`` and each package's ``config`` module make one node, ``config``.
"""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import pytest

import ofpilot

ROOT = Path(ofpilot.__file__).parent
MODULES = {
    ".".join(p.parts[:-1] if p.name == "__init__.py" else p.with_suffix("").parts): ROOT.parent / p
    for p in (path.relative_to(ROOT.parent) for path in ROOT.rglob("*.py"))
}
CONFIG_LAYER = {"ofpilot.config", "ofpilot.presets"} | {
    m for m in MODULES if re.fullmatch(r"ofpilot\.(?!commands\.)\w+\.config", m)
}
HEAVY = ("pymavlink", "mavsdk", "numba", "cv2", "mcap", "matplotlib", "numpy")


def imports_of(module: str) -> set[str]:
    """The modules ``module`` imports (a ``from`` import of a name that is no module counts as
    an import of the module it comes from)."""
    path = MODULES[module]
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                head = package.split(".")[: package.count(".") + 2 - node.level]
                base = ".".join(head + ([node.module] if node.module else []))
            subs = (f"{base}.{a.name}" for a in node.names)
            names.update(sub if sub in MODULES else base for sub in subs)
        elif isinstance(node, ast.Call) and ast.unparse(node.func) == "importlib.import_module":
            arg = node.args[0]
            if isinstance(arg, ast.JoinedStr):  # f"ofpilot.commands.{name}": its literal head
                arg = arg.values[0]
            if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
                names.add(arg.value.rstrip("."))
    return names


def node_of(module: str) -> str:
    return "config" if module in CONFIG_LAYER else module.split(".")[1]


def package_graph() -> dict[str, set[str]]:
    """node -> the nodes it imports (``ofpilot`` itself, which holds only the version, left
    out)."""
    graph: dict[str, set[str]] = defaultdict(set)
    for module in MODULES:
        for name in imports_of(module):
            if module == "ofpilot" or not name.startswith("ofpilot."):
                continue
            if (target := node_of(name)) != node_of(module):
                graph[node_of(module)].add(target)
    return dict(graph)


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """A cycle of ``graph`` as the nodes along it, the first repeated at the end; None if
    there is none."""
    done: set[str] = set()

    def visit(node: str, path: list[str]) -> list[str] | None:
        if node in path:
            return [*path[path.index(node) :], node]
        if node in done:
            return None
        for target in sorted(graph.get(node, ())):
            if cycle := visit(target, [*path, node]):
                return cycle
        done.add(node)
        return None

    return next((c for n in sorted(graph) if (c := visit(n, [])) is not None), None)


def test_no_package_imports_a_package_that_imports_it() -> None:
    cycle = find_cycle(package_graph())
    assert cycle is None, "package cycle: " + " -> ".join(cycle or [])


def test_the_check_sees_a_cycle() -> None:
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a", "d"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": {"c"}}) is None
    assert "commands" in package_graph()["cli"]  # imported by name (importlib)


@pytest.mark.parametrize("module", sorted(CONFIG_LAYER))
def test_a_configuration_imports_only_the_standard_library_pydantic_and_configurations(
    module: str,
) -> None:
    allowed = {"pydantic", "pydantic_settings", *sys.stdlib_module_names}
    bad = sorted(
        name
        for name in imports_of(module)
        if name.split(".")[0] not in allowed
        and name not in CONFIG_LAYER | {"ofpilot.messages", "ofpilot.errors"}
    )
    assert not bad, f"{module} imports {bad}"


def test_importing_the_configuration_loads_no_heavy_library() -> None:
    probe = "".join(f"import {m}\n" for m in sorted(CONFIG_LAYER))
    probe += f"import sys\nprint(' '.join(m for m in {HEAVY!r} if m in sys.modules))"
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, check=True, timeout=60
    )
    assert out.stdout.split() == []


def test_the_architecture_document_lists_every_dependency_and_package() -> None:
    text = (ROOT.parent / "docs" / "architecture.md").read_text(encoding="utf-8")
    lines = re.findall(r"^(\w+) -> (.+)$", text, re.M)
    assert {a: set(b.split()) for a, b in lines} == package_graph()
    nodes = {node_of(m) for m in MODULES if m != "ofpilot"}
    assert not [n for n in sorted(nodes) if f"\n- `{n}`" not in text]
    leaves = nodes - {a for a, _ in lines}
    for i, (a, b) in enumerate(lines):  # bottom up: each line names only what is above it
        assert set(b.split()) <= leaves | {x for x, _ in lines[:i]}, a
