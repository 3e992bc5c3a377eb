"""``ofpilot sim run`` / ``sim table`` / ``bench sim`` from the command line."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ofpilot.cli import main


def test_sim_run_writes_log_and_plot_and_prints_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "demo"
    rc = main(
        ["sim", "run", "--world", "ramp", "--seed", "2", "--out", str(out), "--time-limit", "4"]
    )
    assert rc == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith("ramp seed 2: timeout after 4.0 s")
    assert (out / "flight.png").stat().st_size > 10_000
    from ofpilot.record import LogReader

    reader = LogReader(out / "flight.mcap")
    meta = reader.metadata()
    assert meta["ofpilot.run"] == {"world": "ramp", "seed": "2"}
    assert 'name = "ramp"' in meta["ofpilot.world"]["toml"]
    counts: dict[str, int] = {}
    for e in reader.entries(["/flow/sample", "/flow/overlay"], decode=False):
        counts[e.topic] = counts.get(e.topic, 0) + 1
    assert counts["/flow/sample"] >= 30  # 8 Hz for 4 s
    assert counts["/flow/overlay"] == counts["/flow/sample"]  # the field drawn for Foxglove


def test_sim_run_json_and_overrides(capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(
        [
            "sim",
            "run",
            "--world",
            "l-shape",
            "--seed",
            "1",
            "--time-limit",
            "3",
            "--json",
            "--set",
            "guidance.cruise_speed_m_s=0.5",
        ]
    )
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    assert d["status"] == "timeout"
    assert d["path_length_m"] < 2.0  # 0.5 m/s for under 2 s of flight


def test_bad_world_file_exits_2_naming_the_field(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    f = tmp_path / "w.toml"
    f.write_text(
        'name = "w"\n[textures.t]\nkind = "noise"\nscale_m = -1\n[[waypoints]]\n'
        "north_m = 1.0\neast_m = 0.0\nup_m = 1.0\n"
    )
    rc = main(["sim", "run", "--world", str(f)])
    assert rc == 2
    assert "textures.t.scale_m" in capsys.readouterr().err


def test_bad_override_names_the_field(capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["sim", "run", "--time-limit", "1", "--set", "guidance.k_p_rl=-3"])
    assert rc == 2
    assert "guidance.k_p_rl" in capsys.readouterr().err


def test_sim_table_json_shape_in_parallel(capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(
        [
            "sim",
            "table",
            "--runs",
            "2",
            "--worlds",
            "ramp",
            "l-shape",
            "--json",
            "--workers",
            "2",
            "--set",
            "sim.time_limit_s=3",
        ]
    )
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    assert set(d) == {"maps", "seconds"}
    ramp = d["maps"]["ramp"]
    assert ramp["runs"] == 2
    # 3 s is too short to reach the goal: every run times out, none collides.
    assert ramp["statuses"] == {"goal": 0, "collision": 0, "timeout": 2}
    assert ramp["success_rate"] == 0.0
    assert ramp["collision_free_rate"] == 1.0
    assert 0.3 < ramp["min_distance_mean_m"] < 2.0
    assert ramp["paper"] == {
        "success_rate": 1.0,
        "min_distance_mean_m": 0.34,
        "min_distance_sd_m": 0.0108,
    }
    assert d["maps"]["l-shape"]["paper"]["min_distance_mean_m"] == 0.62
