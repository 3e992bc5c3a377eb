"""The pure core (flow/, guidance/) imports no I/O: no asyncio, MAVLink, camera, link, recorder,
not even through what it imports; and importing it changes nothing in the process."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from tests.test_layers import MODULES, imports_of

FORBIDDEN = (
    "asyncio",
    "os",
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
CORE = sorted(m for m in MODULES if m.split(".")[1:2] in (["flow"], ["guidance"]))


def reached_from(module: str) -> dict[str, set[str]]:
    """Every ofpilot module importing ``module`` runs (what it imports, their packages'
    ``__init__``, and so on), each with what it imports."""
    reached: dict[str, set[str]] = {}
    todo = [module]
    while todo:
        if (m := todo.pop()) not in reached:
            reached[m] = imports_of(m)
            names = [*reached[m], m]
            todo += [p for n in names for p in MODULES if n == p or n.startswith(p + ".")]
    return reached


@pytest.mark.parametrize("module", CORE)
def test_core_module_imports_no_io(module: str) -> None:
    bad = sorted(
        f"{m} imports {n}"
        for m, names in reached_from(module).items()
        for n in names
        if any(n == f or n.startswith(f + ".") for f in FORBIDDEN)
    )
    assert not bad, f"importing {module}: {bad}"


def test_the_check_sees_the_core_and_what_it_imports() -> None:
    assert {"ofpilot.flow.hs", "ofpilot.guidance.hybrid"} <= set(CORE)
    reached = set(reached_from("ofpilot.flow.sample"))
    assert {"ofpilot.messages", "ofpilot.flow._kernels", "ofpilot.flow", "ofpilot"} <= reached


def test_importing_the_core_leaves_the_environment_as_it_was() -> None:
    # The libraries first: OpenCV's import sets LD_LIBRARY_PATH, and that is not the core's.
    probe = "import os, cv2, numba, numpy, pydantic\nbefore = dict(os.environ)\n"
    probe += "".join(f"import {m}\n" for m in CORE)
    probe += "print(sorted(set(os.environ.items()) ^ set(before.items())))"
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CPU_FEATURES"}
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, check=True, env=env
    )
    assert out.stdout.strip() == "[]"
