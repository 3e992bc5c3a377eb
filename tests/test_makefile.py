"""``make venv``, the first thing a new user runs, says what it does while it takes minutes."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def venv_recipe(tmp_path: Path) -> list[str]:
    """The commands ``make venv`` would run for a fresh venv (``make -n``: printed, not run)."""
    if shutil.which("make") is None:
        pytest.fail("make is needed to check the Makefile")
    out = subprocess.run(
        ["make", "-n", "-C", str(ROOT), "venv", f"VENV={tmp_path / 'venv'}"],
        capture_output=True,
        text=True,
        check=True,
        timeout=30,
    )
    return [line for line in out.stdout.splitlines() if not line.startswith("make")]


def test_the_install_is_not_silent(venv_recipe: list[str]) -> None:
    installs = [line for line in venv_recipe if "pip install" in line]
    assert len(installs) >= 3
    assert not any("--quiet" in line or " -q " in line for line in installs)


def test_every_long_step_is_announced_with_what_it_takes(venv_recipe: list[str]) -> None:
    text = "\n".join(venv_recipe)
    assert "about 1.3 GB, 3-5 minutes" in text
    # the numba compile runs in the install, announced, not in the first flight's flow step
    warmup = next(i for i, line in enumerate(venv_recipe) if "ofpilot.warmup" in line)
    assert "compiling the Horn-Schunck kernels" in venv_recipe[warmup - 1]


def test_the_warmup_compiles_into_a_cache_a_later_process_uses(tmp_path: Path) -> None:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    run = [sys.executable, "-m", "ofpilot.warmup"]
    first = subprocess.run(run, capture_output=True, text=True, check=True, env=env, timeout=120)
    assert first.stdout.startswith("flow kernels compiled and cached in ")
    assert list(tmp_path.rglob("*.nbi"))  # numba's cache index, one per kernel
    again = subprocess.run(run, capture_output=True, text=True, check=True, env=env, timeout=120)
    seconds = float(again.stdout.split(" in ")[1].split()[0])
    assert seconds < 3.0  # loaded, not compiled again (compiling takes 10-20 s)
