"""``ofpilot log info|plot|export|replay`` on a recorded flight, and on bad files."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

import ofpilot
from ofpilot.cli import main
from tests.record._flight import record_flight

WORLD = Path(ofpilot.__file__).parent / "sim" / "worlds" / "l-shape.toml"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _record(path: Path, *, world_toml: str | None, tamper: bool = False) -> Path:
    meta = {"ofpilot.run": {"world": "l-shape", "seed": "1"}}
    if world_toml is not None:
        meta["ofpilot.world"] = {"toml": world_toml, "name": "l-shape"}
    record_flight(path, metadata=meta, tamper=tamper)
    return path


@pytest.fixture(scope="module")
def log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("cli")
    return _record(d / "flight.mcap", world_toml=WORLD.read_text(encoding="utf-8"))


def test_info_lists_channels_counts_rates_faults_and_digest(
    log: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["log", "info", str(log)]) == 0
    out = capsys.readouterr().out
    assert "complete" in out
    assert "duration: 4.000 s" in out
    assert "config digest: " in out
    rows = {line.split()[0]: line.split() for line in out.splitlines() if line.startswith("  /")}
    assert rows["/camera/image"][1:4] == ["foxglove.CompressedImage", "33", "8.00"]
    assert rows["/vehicle/state"][2:4] == ["65", "16.00"]
    assert rows["/guidance/output"][2] == "4"
    assert "faults: 1" in out
    assert "fault.camera_stall" in out
    assert "metadata ofpilot.run: world=l-shape, seed=1" in out


def test_export_writes_one_csv_per_scalar_channel(
    log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["log", "export", str(log), "--out", str(tmp_path / "csv")]) == 0
    files = sorted(p.name for p in (tmp_path / "csv").iterdir())
    assert files == [
        "events.csv",
        "flow_sample.csv",
        "guidance.csv",
        "setpoint.csv",
        "vehicle_state.csv",
    ]
    with (tmp_path / "csv" / "guidance.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4
    assert "terms.sigma_rl" in rows[0]
    assert float(rows[0]["time_s"]) == pytest.approx(11.0)
    with (tmp_path / "csv" / "vehicle_state.csv").open() as f:
        tel = list(csv.DictReader(f))
    assert len(tel) == 65
    assert float(tel[16]["north_m"]) == pytest.approx(11.0)


def test_plot_writes_the_figures_with_the_world(
    log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["log", "plot", str(log), "--out", str(tmp_path)]) == 0
    out, err = capsys.readouterr()
    paths = [Path(p) for p in out.split()]
    assert [p.name for p in paths] == ["flight-trajectory.png", "flight-timeseries.png"]
    for p in paths:
        assert p.read_bytes()[:8] == PNG_MAGIC
        assert p.stat().st_size > 20_000
    assert err == ""  # the world was drawn


def test_plot_without_a_parsable_world_still_plots_and_says_why(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = _record(tmp_path / "bad.mcap", world_toml="name = 3\n[[nonsense")
    assert main(["log", "plot", str(bad), "--out", str(tmp_path)]) == 0
    out, err = capsys.readouterr()
    assert len(out.split()) == 2
    assert "world in the log not drawn" in err


def test_replay_command(log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["log", "replay", str(log)]) == 0
    out = capsys.readouterr().out
    assert "guidance: 4 ticks, 0 differ" in out
    assert "identical to the recording" in out
    new = tmp_path / "new.toml"
    new.write_text("[guidance]\nk_p_rl = 0.5\ncruise_speed_m_s = 0.5\n", encoding="utf-8")
    # Differences are the expected result of a new configuration: exit 0.
    assert main(["log", "replay", str(log), "--config", str(new)]) == 0
    out = capsys.readouterr().out
    assert "configuration changes (2):" in out
    assert "guidance.k_p_rl 2.0 -> 0.5" in out  # laid over the recorded configuration
    assert "first differences:" in out
    assert "commanded yaw rate: mean |change|" in out
    assert "guidance: 4 ticks, 0 differ" not in out


def test_replay_of_a_log_the_code_does_not_reproduce_fails(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = _record(tmp_path / "tampered.mcap", world_toml=None, tamper=True)
    assert main(["log", "replay", str(bad)]) == 1
    assert "first differences:" in capsys.readouterr().out


def test_replay_with_an_invalid_config_names_the_field(
    log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    new = tmp_path / "bad.toml"
    new.write_text("[guidance]\nk_p_rl = -1\n", encoding="utf-8")
    assert main(["log", "replay", str(log), "--config", str(new)]) == 2
    assert "guidance.k_p_rl" in capsys.readouterr().err


@pytest.mark.parametrize("action", ["info", "plot", "export", "replay"])
@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"", "empty file"),
        (b"name,value\n1,2\n", "not an MCAP file"),
        (None, "truncated MCAP file"),
        ("missing", "no such file"),
    ],
)
def test_bad_files_give_one_clear_error_line(
    log: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    action: str,
    content: bytes | str | None,
    message: str,
) -> None:
    path = tmp_path / "bad.mcap"
    if content is None:
        path.write_bytes(log.read_bytes()[: log.stat().st_size // 2])
    elif isinstance(content, bytes):
        path.write_bytes(content)
    assert main(["log", action, str(path)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert message in err
    assert str(path) in err


def test_a_truncated_log_is_reviewed_with_recover(
    log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "cut.mcap"
    path.write_bytes(log.read_bytes()[: log.stat().st_size // 2])
    assert main(["log", "info", str(path), "--recover"]) == 0
    out = capsys.readouterr().out
    assert "truncated at byte" in out
    rows = {line.split()[0]: line.split() for line in out.splitlines() if line.startswith("  /")}
    assert 0 < int(rows["/camera/image"][2]) < 33
