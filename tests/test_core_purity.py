"""The pure core (flow/, guidance/) imports no I/O: no asyncio, MAVLink, camera, link, recorder."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import ofpilot

FORBIDDEN = (
    "asyncio",
    "socket",
    "time",
    "threading",
    "multiprocessing",
    "subprocess",
    "pymavlink",
    "mavsdk",
    "mcap",
    "foxglove",
    "structlog",
    "ofpilot.link",
    "ofpilot.camera",
    "ofpilot.record",
    "ofpilot.sim",
    "ofpilot.commands",
)
ROOT = Path(ofpilot.__file__).parent
CORE_FILES = sorted(p for d in ("flow", "guidance") for p in (ROOT / d).rglob("*.py"))


def imported_modules(path: Path) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


@pytest.mark.parametrize("path", CORE_FILES, ids=lambda p: str(p.relative_to(ROOT)))
def test_core_module_imports_no_io(path: Path) -> None:
    bad = sorted(
        m for m in imported_modules(path) if any(m == f or m.startswith(f + ".") for f in FORBIDDEN)
    )
    assert not bad, f"{path.name} imports {bad}"


def test_the_check_sees_the_core() -> None:
    assert any(p.parent.name == "flow" for p in CORE_FILES)
    assert any(p.parent.name == "guidance" for p in CORE_FILES)
