"""``ofpilot sim run`` / ``sim table`` / ``bench sim`` from the command line."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ofpilot.cli import build_parser, main
from ofpilot.commands.sim import PAPER_WORLDS, format_by_world, resolve_worlds
from ofpilot.sim.table import RunSummary, map_stats
from ofpilot.sim.world import builtin_world_names, load_world

WORLDS = builtin_world_names()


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


def test_all_resolves_to_every_builtin_world_the_papers_first() -> None:
    everything = resolve_worlds(["all"])
    assert sorted(everything) == WORLDS
    assert tuple(everything[:4]) == PAPER_WORLDS
    assert resolve_worlds(["ramp", "all", "ramp"])[0] == "ramp"
    assert len(resolve_worlds(["ramp", "all"])) == len(WORLDS)


def test_sim_table_worlds_all_flies_every_builtin_world(capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(
        [
            "sim",
            "table",
            "--worlds",
            "all",
            "--runs",
            "1",
            "--workers",
            "1",
            "--json",
            "--set",
            "sim.time_limit_s=0.3",
        ]
    )
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    assert list(d["maps"]) == resolve_worlds(["all"])
    assert all(m["runs"] == 1 for m in d["maps"].values())


def test_sim_table_default_is_the_papers_four() -> None:
    args = build_parser().parse_args(["sim", "table"])
    assert tuple(args.worlds) == PAPER_WORLDS


def test_sim_table_rejects_an_unknown_world_listing_the_builtins(
    capsys: pytest.CaptureFixture[str],
) -> None:
    rc = main(["sim", "table", "--worlds", "l-shape", "no-such-world"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "no-such-world: not a built-in world and no such world file" in err
    assert "built-in worlds: " + ", ".join(WORLDS) in err
    assert "--worlds all" in err


def test_bench_sim_takes_all_and_rejects_an_unknown_world_in_one_line(
    capsys: pytest.CaptureFixture[str],
) -> None:
    rc = main(["bench", "sim", "--worlds", "all", "no-such-world", "--frames", "2"])
    assert rc == 2  # before any world is timed
    err = capsys.readouterr().err
    assert "no-such-world: not a built-in world and no such world file" in err
    assert "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert build_parser().parse_args(["bench", "sim"]).worlds == list(PAPER_WORLDS)


def test_sim_worlds_lists_every_world_with_its_description(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(["sim", "worlds"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert [ln.split()[0] for ln in lines] == resolve_worlds(["all"])
    for ln in lines:
        name = ln.split()[0]
        assert ln.endswith(load_world(name).spec.description)


def test_sim_worlds_check_reports_a_broken_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    good, bad = tmp_path / "good.toml", tmp_path / "bad.toml"
    l_shape = load_world("l-shape").source_text
    good.write_text(l_shape)
    bad.write_text(l_shape.replace("east_m = 13.0", "east_m = 17.0"))  # behind the end wall
    assert main(["sim", "worlds", "--check", str(good)]) == 0
    assert capsys.readouterr().out.strip() == f"{good}: ok"
    assert main(["sim", "worlds", "--check", str(good), str(bad)]) == 1
    out = capsys.readouterr().out
    assert (
        f"{bad}: problems:\n  waypoint 0 (north 12.00, east 17.00, up 1.50 m) is not reachable"
        in out
    )


def test_many_worlds_print_one_row_each_with_the_papers_figures_beside() -> None:
    def runs(world: str, statuses: list[str]) -> list[RunSummary]:
        return [RunSummary(world, i, st, 0.6, 20.0, 0, 5.0, 1.0) for i, st in enumerate(statuses)]

    table = {
        "maps": {
            "l-shape": map_stats(
                runs("l-shape", ["goal", "goal"]),
                paper={"success_rate": 1.0, "min_distance_mean_m": 0.62, "min_distance_sd_m": 0.07},
            ),
            "off-centre-opening": map_stats(runs("x", ["goal", "collision"]), paper=None),
        },
        "seconds": 3.0,
    }
    lines = format_by_world(table).splitlines()
    assert lines[0].split()[:3] == ["world", "runs", "success"]
    assert lines[1].split() == [
        "l-shape",
        "2",
        "100",
        "100",
        "100",
        "0.60",
        "0.000",
        "20.0",
        "0.00",
        "5.0",
        "100",
        "%,",
        "0.62",
    ]
    assert lines[2].split()[:5] == ["off-centre-opening", "2", "50", "50", "50"]
    assert lines[2].endswith("-")
    assert lines[-1] == "(3 s wall)"
