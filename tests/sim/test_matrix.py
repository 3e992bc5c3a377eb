"""``ofpilot sim matrix``: cells from a matrix file, flown through the sweep engine; the
table, heat map and JSON; the same figures as ``sim table``; resumes; bad names exit 2 before
anything flies."""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path
from typing import Any

import pytest

from ofpilot.cli import main
from ofpilot.errors import ConfigError
from ofpilot.sim.config import load_sim_config
from ofpilot.sim.sweep import config_digest
from ofpilot.sim.sweep.matrix import DEFAULT_MATRIX, format_matrix, load_matrix, matrix_stats
from ofpilot.sim.sweep.store import rows_table
from ofpilot.sim.table import RunSummary, run_table
from ofpilot.sim.world import builtin_world_names

TINY = """
[matrix]
target = 0.9

[base]
"sim.time_limit_s" = 3.0

[protocol]
worlds = ["l-shape"]
seeds = 2
seed0 = 1

[parameters]
"guidance.cruise_speed_m_s" = [1.0, 1.5]
"""
"""2 cells (the base cruise speed and 1.5 m/s) x 1 world x 2 seeds of 3 s: 4 flights."""

TWO_AXES = """
[protocol]
worlds = ["l-shape", "ramp"]
seeds = 1

[parameters]
"guidance.cruise_speed_m_s" = [0.5, 1.0, 2.0]
"camera.hfov_deg" = [50.0, 90.0]
"""


def _write(tmp_path: Path, text: str, name: str = "matrix.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _write(tmp_path_factory.mktemp("tiny"), TINY)


@pytest.fixture(scope="module")
def flown(tiny: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    """The tiny matrix flown once by the command, in this process: (its directory, stdout)."""
    out = tmp_path_factory.mktemp("out") / "m"
    buf = io.StringIO()  # capsys is per test; this run is shared by the module
    with contextlib.redirect_stdout(buf):
        rc = main(["sim", "matrix", str(tiny), "--out", str(out), "--workers", "1"])
    assert rc == 0
    return out, buf.getvalue()


# -- cells ---------------------------------------------------------------------------------


def test_one_at_a_time_varies_each_axis_alone_around_the_base(tmp_path: Path) -> None:
    m = load_matrix(_write(tmp_path, TWO_AXES))
    assert [a.name for a in m.axes] == ["cruise_speed_m_s", "hfov_deg"]
    assert [a.base for a in m.axes] == [1.0, 60.0]  # the shipped defaults
    assert [(c.varied, dict(c.values)) for c in m.cells] == [
        ("guidance.cruise_speed_m_s", {"guidance.cruise_speed_m_s": v, "camera.hfov_deg": 60.0})
        for v in (0.5, 1.0, 2.0)
    ] + [
        ("camera.hfov_deg", {"guidance.cruise_speed_m_s": 1.0, "camera.hfov_deg": v})
        for v in (50.0, 90.0)
    ]
    # Cell 1 (cruise 1.0, the base) is the base configuration: flown as it is.
    assert m.sweep.point_digests[1] == config_digest(load_sim_config())
    cfg = m.sweep.point_configs[4]
    assert (cfg.guidance.cruise_speed_m_s, cfg.camera.hfov_deg) == (1.0, 90.0)
    assert len(m.sweep.flights) == 5 * 2 * 1
    assert m.groups == {"l-shape": ("l-shape",), "ramp": ("ramp",)}  # no groups: one a world


def test_full_makes_a_cell_of_every_combination(tmp_path: Path) -> None:
    m = load_matrix(_write(tmp_path, TWO_AXES), full=True)
    assert len(m.cells) == 3 * 2
    assert {tuple(dict(c.values).values()) for c in m.cells} == {
        (s, f) for s in (0.5, 1.0, 2.0) for f in (50.0, 90.0)
    }
    assert all(c.varied is None for c in m.cells)


def test_the_options_replace_the_protocol_and_pick_axes(tmp_path: Path) -> None:
    m = load_matrix(
        _write(tmp_path, TWO_AXES), worlds=["all"], runs=3, seed0=7, axes=["camera.hfov_deg"]
    )
    assert m.worlds[:4] == ["l-shape", "t-junction", "ramp", "complex"]
    assert sorted(m.worlds) == builtin_world_names()
    assert m.seeds == [7, 8, 9]
    assert [a.setting for a in m.axes] == ["camera.hfov_deg"]
    assert len(m.cells) == 2


def test_the_shipped_matrix_flies_its_five_axes_on_every_world() -> None:
    m = load_matrix(DEFAULT_MATRIX)
    assert {a.setting: a.values for a in m.axes} == {
        "guidance.cruise_speed_m_s": (0.5, 1.0, 1.5, 2.0),
        "camera.hfov_deg": (50.0, 60.0, 80.0, 90.0),
        "camera.mount_pitch_deg": (-10.0, 0.0, 10.0),
        "sim.gyro_noise_sd_rad_s": (0.0, 0.01, 0.03),
        "sim.noise_sd": (0.0, 2.0, 4.0, 8.0),
    }
    base = load_sim_config()
    assert m.sweep.base == base  # nothing but the axes differs from the shipped defaults
    assert all(a.base in a.values for a in m.axes)
    assert sorted(m.worlds) == builtin_world_names()
    assert "other" not in m.groups  # every world is in a group (a new world needs one)
    assert len(m.cells) == 18
    assert len(m.sweep.configs) == 14  # the base cell of each axis is one configuration


# -- results -------------------------------------------------------------------------------


def test_the_command_prints_the_table_and_writes_the_heat_map(flown: tuple[Path, str]) -> None:
    out, text = flown
    lines = text.splitlines()
    assert lines[1].split() == ["axis", "value", "l-shape", "all", "goal", "coll.", "t/o"]
    assert lines[2].split()[:2] == ["cruise_speed_m_s", "1"]
    assert lines[2].split()[2] == "*"  # the base value
    assert lines[3].split()[0] == "1.5"
    assert "2 cells (2 configurations) x 1 world x 2 seeds = 4 flights: 4 flown" in text
    assert (out / "matrix.png").stat().st_size > 5_000
    assert (out / "flights.parquet").is_file()
    stats = json.loads((out / "matrix.json").read_text())
    assert [(r["axis"], r["value"], r["runs"]) for r in stats["rows"]] == [
        ("guidance.cruise_speed_m_s", 1.0, 2),
        ("guidance.cruise_speed_m_s", 1.5, 2),
    ]
    assert stats["seeds"] == [1, 2]
    assert stats["world_cells"] == 2


def test_a_cell_is_what_sim_table_flies_with_its_configuration(
    tiny: Path, flown: tuple[Path, str]
) -> None:
    stats = json.loads((flown[0] / "matrix.json").read_text())
    base = load_sim_config().with_overrides({"sim": {"time_limit_s": 3.0}})
    for row in stats["rows"]:
        cfg = base.with_overrides({"guidance": {"cruise_speed_m_s": row["value"]}})
        table = run_table(config=cfg, runs=2, worlds=["l-shape"], seed0=1, workers=1)
        want = table["maps"]["l-shape"]
        for key in ("runs", "success_rate", "statuses", "min_distance_mean_m", "u_turns_mean"):
            assert row[key] == want[key], key
        assert row["worlds"]["l-shape"]["statuses"] == want["statuses"]


def test_a_second_run_flies_nothing(
    tiny: Path,
    flown: tuple[Path, str],
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    from ofpilot.sim.sweep import runner

    def no_flight(*args: Any) -> RunSummary:
        raise AssertionError("flew again")

    monkeypatch.setattr(runner, "fly_summary", no_flight)
    out = flown[0]
    before = json.loads((out / "matrix.json").read_text())
    assert main(["sim", "matrix", str(tiny), "--out", str(out), "--workers", "1", "--json"]) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["rows"] == before["rows"]
    assert main(["sim", "matrix", str(tiny), "--out", str(out), "--no-plot"]) == 0
    assert "= 4 flights: 0 flown, 4 already in" in capsys.readouterr().out


def test_the_shared_base_cell_is_one_flight_a_world_and_seed(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _write(tmp_path, TWO_AXES.replace("[50.0, 90.0]", "[50.0, 60.0, 90.0]"))
    assert main(["sim", "matrix", str(path), "--dry-run", "--out", str(tmp_path / "o")]) == 0
    # 6 cells, 2 of them the base configuration: 5 configurations x 2 worlds x 1 seed.
    size = "6 cells (5 configurations) x 2 worlds x 1 seed = 10 flights"
    assert capsys.readouterr().out.strip().endswith(f"one axis at a time, {size}")
    assert not (tmp_path / "o").exists()


def test_full_rows_sum_over_every_cell_with_the_value(tmp_path: Path) -> None:
    from ofpilot.sim.sweep.store import flight_row

    m = load_matrix(_write(tmp_path, TWO_AXES), full=True)
    # Success only with the 90 degree field of view, and only on the ramp.
    rows = []
    for f in m.sweep.flights:
        hfov = dict(m.cells[f.point].values)["camera.hfov_deg"]
        status = "goal" if hfov == 90.0 and f.world == "ramp" else "collision"
        rows.append(
            flight_row(m.sweep, f, RunSummary(f.world, f.seed, status, 0.6, 20.0, 0, 1.0, 0.0))
        )
    stats = matrix_stats(m, rows_table(rows, m.sweep.parameter_names))
    by = {(r["axis"].rsplit(".")[-1], r["value"]): r for r in stats["rows"]}
    assert by[("hfov_deg", 90.0)]["success_rate"] == 0.5
    assert by[("hfov_deg", 90.0)]["cells"] == 3
    assert by[("hfov_deg", 90.0)]["worlds"]["ramp"]["success_rate"] == 1.0
    assert by[("hfov_deg", 50.0)]["statuses"] == {"goal": 0, "collision": 6, "timeout": 0}
    assert by[("cruise_speed_m_s", 0.5)]["success_rate"] == 0.25
    assert stats["cells_meeting_target"] == 0
    assert stats["world_cells"] == 6 * 2
    assert stats["world_cells_meeting_target"] == 3  # the ramp at 90 degrees, at each speed
    text = format_matrix(stats)
    assert "worst cells:" in text


# -- bad input: exit 2 before anything flies ------------------------------------------------


@pytest.fixture
def no_flights(monkeypatch: pytest.MonkeyPatch) -> None:
    from ofpilot.sim.sweep import runner

    def no_flight(*args: Any) -> RunSummary:
        raise AssertionError("flew")

    monkeypatch.setattr(runner, "fly_summary", no_flight)


@pytest.mark.parametrize(
    ("extra", "text", "needle"),
    [
        (["--axes", "cruise_sped"], TINY, "--axes: 'cruise_sped' is not an axis of "),
        ([], TINY.replace("cruise_speed_m_s", "cruise_sped_m_s"), "guidance.cruise_sped_m_s"),
        ([], TINY.replace("target = 0.9", "target = 90"), "matrix.target: "),
        (["--worlds", "no-such-world"], TINY, "--worlds: no-such-world: not a built-in world"),
        (["--runs", "0"], TINY, "--runs: at least one run"),
    ],
)
def test_a_bad_name_is_one_line_and_exit_2(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    no_flights: None,
    extra: list[str],
    text: str,
    needle: str,
) -> None:
    out = tmp_path / "out"
    path = _write(tmp_path, text)
    assert main(["sim", "matrix", str(path), "--out", str(out), *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("ofpilot: invalid configuration: ")
    assert needle in err[0]
    assert not out.exists()


def test_a_sampled_method_is_not_a_matrix(tmp_path: Path) -> None:
    path = _write(tmp_path, '[sweep]\nmethod = "sobol"\nsamples = 4\n' + TWO_AXES)
    with pytest.raises(ConfigError, match="a matrix's axes are lists of values"):
        load_matrix(path)
