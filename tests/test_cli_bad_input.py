"""Bad input to `ofpilot config` and `ofpilot run`: one clear line, exit 2, nothing connected."""

from __future__ import annotations

import codecs
import socket
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest

from ofpilot.cli import main
from ofpilot.sim.world import builtin_world_names
from tests.link.conftest import free_udp_port


def run_config(port: int, body: str = "") -> str:
    """A config whose link would listen on ``port`` (held by the test), plus ``body``."""
    return f'[link]\nurl = "udpin://127.0.0.1:{port}"\nconnect_timeout_s = 2.0\n{body}'


def a_directory(tmp_path: Path, port: int) -> Path:
    (tmp_path / "conf.d").mkdir()
    return tmp_path / "conf.d"


def a_binary_file(tmp_path: Path, port: int) -> Path:
    p = tmp_path / "picture.toml"
    ok, png = cv2.imencode(".png", np.zeros((8, 8), np.uint8))
    assert ok
    p.write_bytes(png.tobytes())
    return p


def a_utf16_file(tmp_path: Path, port: int) -> Path:
    p = tmp_path / "utf16.toml"
    p.write_bytes(run_config(port).encode("utf-16"))
    assert p.read_bytes().startswith(codecs.BOM_UTF16_LE)
    return p


def a_missing_file(tmp_path: Path, port: int) -> Path:
    return tmp_path / "nope.toml"


def an_unknown_world(tmp_path: Path, port: int) -> Path:
    p = tmp_path / "world.toml"
    p.write_text(run_config(port, '[camera]\nsource = "sim:nosuchworld"\n'))
    return p


def a_missing_video(tmp_path: Path, port: int) -> Path:
    p = tmp_path / "video.toml"
    p.write_text(run_config(port, f'[camera]\nsource = "{tmp_path / "flight.mp4"}"\n'))
    return p


def a_video_directory(tmp_path: Path, port: int) -> Path:
    (tmp_path / "clips").mkdir()
    p = tmp_path / "video.toml"
    p.write_text(run_config(port, f'[camera]\nsource = "{tmp_path / "clips"}"\n'))
    return p


BAD_FILES: dict[str, tuple[Callable[[Path, int], Path], list[str]]] = {
    "directory": (a_directory, ["conf.d: is a directory"]),
    "binary": (a_binary_file, ["picture.toml: not UTF-8 text", "byte 0x89 at offset 0"]),
    "utf-16": (a_utf16_file, ["utf16.toml: UTF-16 text", "must be UTF-8"]),
    "missing": (a_missing_file, ["nope.toml: config file not found"]),
    "unknown world": (
        an_unknown_world,
        ["camera.source", "unknown world 'nosuchworld'", ", ".join(builtin_world_names())],
    ),
    "missing video": (a_missing_video, ["camera.source: no such video file", "flight.mp4"]),
    "video directory": (a_video_directory, ["camera.source: a directory", "clips"]),
}


def assert_one_clear_line(err: str, expected: list[str]) -> None:
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("ofpilot: invalid configuration: ")
    for text in expected:
        assert text in lines[0]


@pytest.mark.parametrize("case", BAD_FILES)
def test_config_command_names_the_problem_and_exits_2(
    case: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    make, expected = BAD_FILES[case]
    assert main(["config", str(make(tmp_path, free_udp_port()))]) == 2
    assert_one_clear_line(capsys.readouterr().err, expected)


def run_without_connecting(config: Path, port: int) -> int:
    """``ofpilot run --config config`` while the test holds the link's port: the daemon would
    fail to bind it, and nothing may be sent to it, if it got as far as connecting."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as listener:
        listener.bind(("127.0.0.1", port))
        listener.settimeout(0.2)
        rc = main(["run", "--config", str(config)])
        with pytest.raises(TimeoutError):
            listener.recv(1)
    return rc


@pytest.mark.parametrize("case", BAD_FILES)
def test_run_names_the_problem_and_exits_2_before_connecting(
    case: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    make, expected = BAD_FILES[case]
    port = free_udp_port()
    assert run_without_connecting(make(tmp_path, port), port) == 2
    assert_one_clear_line(capsys.readouterr().err, expected)


def under_a_file(tmp_path: Path) -> Path:
    (tmp_path / "plain-file").write_text("")
    return tmp_path / "plain-file" / "logs"  # cannot be created


def not_writable(tmp_path: Path) -> Path:
    # Exists, and nobody may create files in it, not even root (tests may run as root, for
    # whom a chmod-ed directory is writable).
    return Path("/proc")


@pytest.mark.parametrize("directory", [under_a_file, not_writable], ids=lambda f: f.__name__)
def test_run_with_a_log_directory_it_cannot_write_exits_2_before_connecting(
    directory: Callable[[Path], Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    port = free_udp_port()
    logs = directory(tmp_path)
    config = tmp_path / "ofpilot.toml"
    config.write_text(run_config(port, f'[record]\ndirectory = "{logs}"\n'))
    assert run_without_connecting(config, port) == 2
    assert_one_clear_line(
        capsys.readouterr().err,
        ["ofpilot.toml: record.directory", f"cannot write logs to '{logs}'", "--no-record"],
    )


def test_a_world_file_as_camera_source_passes_validation(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import importlib.resources

    world = tmp_path / "my-world.toml"
    builtin = importlib.resources.files("ofpilot.sim") / "worlds" / "l-shape.toml"
    world.write_text(builtin.read_text(encoding="utf-8"))
    config = tmp_path / "ofpilot.toml"
    config.write_text(f'[camera]\nsource = "sim:{world}"\n')
    assert main(["config", str(config)]) == 0
    assert "my-world.toml" in capsys.readouterr().out


def test_a_camera_device_elsewhere_passes_validation_and_run_stops_before_connecting(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # A vehicle's file may be validated on a machine without its camera; the daemon, which
    # would need it, says so and exits 1 before it connects (systemd restarts it).
    port = free_udp_port()
    config = tmp_path / "ofpilot.toml"
    device = "/dev/video-ofpilot-test-absent"
    config.write_text(run_config(port, f'[camera]\nsource = "{device}"\n'))
    assert main(["config", str(config)]) == 0
    capsys.readouterr()
    assert run_without_connecting(config, port) == 1
    captured = capsys.readouterr()
    out = captured.out + captured.err
    assert "camera_failed" in out
    assert f"no such device {device!r}" in out
    assert "Traceback" not in out
