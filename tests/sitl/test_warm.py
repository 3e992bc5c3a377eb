"""The rig compiles every kernel a flight's processes run before its first flight, so that no
daemon flies its first seconds without flow while it compiles them."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from ofpilot.sitl import flight
from ofpilot.sitl.flight import FlightSpec, fly


def test_the_warm_up_fills_a_cold_cache_with_the_flow_render_and_world_kernels_once(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    cache = tmp_path / "numba"
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(cache))  # the daemon's environment carries it
    monkeypatch.setattr(flight, "_warmed", False)
    flight.warm_kernels()
    modules = {p.name.split(".")[0] for p in cache.rglob("*.nbi")}
    assert {"_kernels", "render", "world"} <= modules, modules

    started: list[Any] = []
    monkeypatch.setattr(subprocess, "run", lambda *a, **k: started.append(a))
    flight.warm_kernels()
    assert started == []  # once per process


def test_a_failed_warm_up_is_a_flight_not_flown_as_scripted(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(flight, "_warmed", False)
    monkeypatch.setattr(sys, "executable", "/bin/false")  # a child that exits 1, saying nothing
    r = fly(FlightSpec(world="l-shape", seed=0, autopilot="fake", out_dir=tmp_path / "out"))
    assert r.summary.status == "error"
    assert r.error == "the kernel warm-up failed (rc 1): no output"
    assert not flight._warmed


def test_sitl_fly_json_prints_the_flight_that_was_not_flown_and_exits_1(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import json

    from ofpilot.cli import main

    monkeypatch.setattr(flight, "_warmed", False)
    monkeypatch.setattr(sys, "executable", "/bin/false")
    rc = main(["sitl", "fly", "--autopilot", "fake", "--json", "--out", str(tmp_path)])
    assert rc == 1
    out = json.loads(capsys.readouterr().out)
    assert out["summary"]["status"] == "error"
    assert out["error"] == "the kernel warm-up failed (rc 1): no output"
