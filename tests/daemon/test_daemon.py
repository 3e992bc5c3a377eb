"""The whole daemon on real sockets against the fake autopilot, the camera rendering a world."""

from __future__ import annotations

import asyncio
import math
import signal
import socket
import sys
from pathlib import Path
from typing import Any

import pytest

from ofpilot.cli import main
from ofpilot.config import OfpilotConfig
from ofpilot.daemon.supervisor import Daemon, default_camera
from ofpilot.fakeap.autopilot import FakeAutopilot, FakeAutopilotConfig
from ofpilot.link import open_link
from ofpilot.messages import Setpoint
from ofpilot.record import LogReader, Recorder
from ofpilot.record.config import RecordConfig
from ofpilot.record.replay import replay_log
from tests.link.conftest import Operator, free_udp_port, wait_until


def daemon_config(
    link_port: int, *, flow: dict[str, Any] | None = None, **link: Any
) -> OfpilotConfig:
    return OfpilotConfig.model_validate(
        {
            "camera": {
                "source": "sim:l-shape",
                "width_px": 160,
                "height_px": 120,
                "hfov_deg": 90.0,
            },
            "flow": {
                "width_px": 80,
                "height_px": 60,
                "iterations": 30,
                "derotate": True,
                **(flow or {}),
            },
            "link": {
                "url": f"udpin://127.0.0.1:{link_port}",
                "autopilot": "px4",
                "backend": "pymavlink",
                "connect_timeout_s": 5.0,
                **link,
            },
            "guidance": {"rate_hz": 2.0},
            "daemon": {"waypoints": [{"north_m": 8.0, "east_m": 0.0, "up_m": 1.5}]},
        }
    )


def start_daemon(
    config: OfpilotConfig, link: Any, stop: asyncio.Event, *, recorder: Any = None
) -> tuple[Daemon, asyncio.Task[int]]:
    """A daemon on ``link`` with the camera rendering the configured world, running until
    ``stop`` is set; the event loop's clock is the daemon's (as the link's)."""
    clock = asyncio.get_running_loop().time
    daemon = Daemon(
        config,
        camera=default_camera(config, link, clock),
        link=link,
        recorder=recorder,
        clock=clock,
    )
    return daemon, asyncio.create_task(daemon.run(stop.wait()))


async def test_flies_on_engage_and_sends_no_guidance_after_takeover(
    px4: tuple[FakeAutopilot, int], tmp_path: Path
) -> None:
    ap, port = px4
    config = daemon_config(port, engage="auto", start_altitude_m=1.5)
    path = tmp_path / "flight.mcap"
    recorder = Recorder.open(path, config=RecordConfig(), resolved_config=config.model_dump())
    stop = asyncio.Event()
    async with open_link(config.link) as link:
        daemon, task = start_daemon(config, link, stop, recorder=recorder)
        await wait_until(lambda: daemon.stats.commands >= 6, 120, "six guidance commands")
        north_before = ap.reported_pose()[0]
        assert daemon.stats.engagements == 1
        # The operator takes over.
        ap.operator_set_mode("POSCTL")
        await wait_until(lambda: not daemon.streamer.machine.engaged, 3, "takeover")
        guidance_sent = daemon.streamer.sent_counts["guidance"]
        received_at_takeover = len(ap.setpoints)
        await asyncio.sleep(1.5)
        assert daemon.streamer.sent_counts["guidance"] == guidance_sent
        # What reached the autopilot after takeover: only hold-here, within the hold-here leash
        # of the vehicle's own position plus the pose's age (a guidance setpoint leads the
        # vehicle by about a metre).
        after = ap.setpoints[received_at_takeover:]
        assert len(after) > 10, "hold-here keeps streaming after takeover"
        lead = [
            math.dist((a.north_m, a.east_m), (a.vehicle_north_m, a.vehicle_east_m)) for a in after
        ]
        assert max(lead) < config.link.hold_leash_m + 0.2
        stop.set()
        assert await asyncio.wait_for(task, 10) == 0
    recorder.close()

    assert north_before > 0.5, "the vehicle flew north toward the waypoint"
    entries = list(LogReader(path).entries())
    topics = {e.topic for e in entries}
    assert {"/flow/sample", "/guidance/output", "/vehicle/state", "/setpoint"} <= topics
    events = [e.value for e in entries if e.topic == "/events"]
    takeover_t = next(ev.time_s for ev in events if ev.name == "engage.takeover")
    late = [
        e.value
        for e in entries
        if e.topic == "/setpoint" and isinstance(e.value, Setpoint) and e.value.time_s >= takeover_t
    ]
    assert late
    assert all(sp.kind == "hold" for sp in late)
    commands = [e.value.output for e in entries if e.topic == "/guidance/output"]
    assert any(type(c).__name__ == "Command" for c in commands)
    # The real-time flight replays through the same flow and guidance code, identically.
    report = replay_log(LogReader(path))
    assert report.identical, report.summary()
    assert report.guidance_ticks == len(commands)


async def test_foe_split_flight_uses_the_telemetry_velocity_and_replays_identically(
    px4: tuple[FakeAutopilot, int], tmp_path: Path
) -> None:
    _, port = px4
    config = daemon_config(port, flow={"foe_split": True}, engage="auto", start_altitude_m=1.5)
    path = tmp_path / "foe.mcap"
    recorder = Recorder.open(path, config=RecordConfig(), resolved_config=config.model_dump())
    stop = asyncio.Event()
    async with open_link(config.link) as link:
        daemon, task = start_daemon(config, link, stop, recorder=recorder)
        await wait_until(lambda: daemon.stats.commands >= 4, 120, "four guidance commands")
        stop.set()
        assert await asyncio.wait_for(task, 10) == 0
    recorder.close()

    entries = list(LogReader(path).entries(["/flow/sample", "/flow/body_rates"]))
    inputs = [e.value for e in entries if e.topic == "/flow/body_rates"]
    assert inputs, "the velocity handed to the flow is logged"
    assert all(i.body_velocity is not None for i in inputs)
    samples = [e.value for e in entries if e.topic == "/flow/sample"]
    # flying north at cruise: the windows split at the FOE the telemetry velocity predicts
    assert any(not math.isnan(s.foe_x_px) for s in samples)
    report = replay_log(LogReader(path))
    assert report.identical, report.summary()
    assert report.flow_compared > 10


async def test_stale_telemetry_turns_guidance_into_hold(
    px4: tuple[FakeAutopilot, int], tmp_path: Path
) -> None:
    ap, port = px4
    config = daemon_config(port, engage="auto", start_altitude_m=1.0)
    stop = asyncio.Event()
    async with open_link(config.link) as link:
        daemon, task = start_daemon(config, link, stop, recorder=None)
        await wait_until(lambda: daemon.stats.commands >= 1, 120, "a guidance command")
        ap.stall_telemetry(3.0)
        await wait_until(lambda: not daemon.streamer.machine.engaged, 3, "the stale fault")
        guidance_sent = daemon.streamer.sent_counts["guidance"]
        holds_sent = daemon.streamer.sent_counts["hold"]
        await asyncio.sleep(4.0)  # the stall ends after 3 s: telemetry is back
        assert daemon.streamer.sent_counts["guidance"] == guidance_sent
        assert daemon.streamer.sent_counts["hold"] > holds_sent + 40
        # Telemetry is back, but guidance does not resume without a fresh engage.
        assert not daemon.streamer.machine.engaged
        stop.set()
        assert await asyncio.wait_for(task, 10) == 0


def test_bad_config_fails_before_connecting(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    port = free_udp_port()
    cfg = tmp_path / "bad.toml"
    cfg.write_text(f'[link]\nurl = "udpin://127.0.0.1:{port}"\nsetpoint_rate_hz = 2\n')
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as listener:
        listener.bind(("127.0.0.1", port))  # would fail in the daemon if it got that far
        listener.settimeout(0.2)
        assert main(["run", "--config", str(cfg)]) == 2
        with pytest.raises(TimeoutError):
            listener.recv(1)
    assert "link.setpoint_rate_hz" in capsys.readouterr().err


async def test_sigterm_holds_finishes_the_log_and_exits_0(
    px4: tuple[FakeAutopilot, int], tmp_path: Path
) -> None:
    ap, port = px4
    cfg = tmp_path / "ofpilot.toml"
    cfg.write_text(
        '[camera]\nsource = "sim:l-shape"\nwidth_px = 160\nheight_px = 120\n'
        f'[link]\nurl = "udpin://127.0.0.1:{port}"\nautopilot = "px4"\n'
        'backend = "pymavlink"\n'
        f'[record]\ndirectory = "{tmp_path / "logs"}"\n'
    )
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "ofpilot",
        "run",
        "--config",
        str(cfg),
        stdout=asyncio.subprocess.DEVNULL,
        stderr=asyncio.subprocess.PIPE,
    )
    try:
        await wait_until(lambda: len(ap.setpoints) > 20, 30, "hold-here setpoints streaming")
        proc.send_signal(signal.SIGTERM)
        _, err = await asyncio.wait_for(proc.communicate(), 15)
    finally:
        if proc.returncode is None:
            proc.kill()
    text = err.decode()
    assert proc.returncode == 0, text
    assert "final_hold_sent" in text
    assert "daemon_stopped" in text
    (log_file,) = (tmp_path / "logs").glob("*.mcap")
    topics = {e.topic for e in LogReader(log_file).entries()}
    assert {"/setpoint", "/vehicle/state"} <= topics


async def test_guidance_keeps_ticking_below_the_take_off_altitude(
    px4: tuple[FakeAutopilot, int],
) -> None:
    ap, port = px4
    # The waypoint alone steers the height (the balance would hold it up by the floor, as
    # the flow happens to be: 1 flight in 4 never went below 1.3 m).
    mission = OfpilotConfig.model_validate(
        {
            "guidance": {"rate_hz": 2.0, "vertical_balance": False, "frontal_climb": "off"},
            "daemon": {"waypoints": [{"north_m": 8.0, "east_m": 0.0, "up_m": 0.9}]},
        }
    )
    config = daemon_config(port, engage="auto", start_altitude_m=1.5).model_copy(
        update={"daemon": mission.daemon, "guidance": mission.guidance}
    )
    stop = asyncio.Event()
    async with open_link(config.link) as link:
        daemon, task = start_daemon(config, link, stop, recorder=None)
        # The mission descends from the 1.5 m take-off climb toward 0.9 m; below 1.35 m the
        # take-off climb's completion test would fail again.
        await wait_until(
            lambda: daemon.stats.commands >= 1, 120, "the first command after the climb"
        )
        await wait_until(lambda: -ap.reported_pose()[2] < 1.3, 120, "the descent below 1.3 m")
        ticks = daemon.stats.ticks
        await asyncio.sleep(2.2)
        assert daemon.stats.ticks >= ticks + 3, "guidance still ticks (2 Hz) below take-off height"
        stop.set()
        assert await asyncio.wait_for(task, 10) == 0


async def test_auto_policy_re_engaged_in_the_air_guides_without_a_second_climb(
    px4: tuple[FakeAutopilot, int],
) -> None:
    # The auto policy climbs once, after its own arm; an operator's takeover and switch back
    # to OFFBOARD in the air is a fresh engage that guides at once (it waited for a climb
    # relative to the new engage pose that nothing commands, and never ticked).
    ap, port = px4
    config = daemon_config(port, engage="auto", start_altitude_m=1.5)
    stop = asyncio.Event()
    async with open_link(config.link) as link:
        daemon, task = start_daemon(config, link, stop)
        await wait_until(lambda: daemon.stats.commands >= 3, 120, "three guidance commands")
        ap.operator_set_mode("POSCTL")
        await wait_until(lambda: not daemon.streamer.machine.engaged, 3, "takeover")
        await asyncio.sleep(1.0)
        commands_before = daemon.stats.commands
        altitude_before = -ap.reported_pose()[2]
        ap.operator_set_mode("OFFBOARD")
        await wait_until(lambda: daemon.streamer.machine.engaged, 5, "the re-engage")
        await wait_until(
            lambda: daemon.stats.commands >= commands_before + 3, 10, "guidance after re-engage"
        )
        assert daemon.stats.engagements == 2
        assert -ap.reported_pose()[2] < altitude_before + 0.5, "no second take-off climb"
        stop.set()
        assert await asyncio.wait_for(task, 10) == 0


async def test_operator_engage_and_the_fence(tmp_path: Path) -> None:
    port, gcs_port = free_udp_port(), free_udp_port()
    ap = FakeAutopilot(
        FakeAutopilotConfig(
            personality="px4",
            offboard_local=("127.0.0.1", 0),
            offboard_remote=("127.0.0.1", port),
            gcs_local=("127.0.0.1", 0),
            gcs_remote=("127.0.0.1", gcs_port),
        )
    )
    base = daemon_config(port)  # engage = "operator": ofpilot never arms or takes off
    config = base.model_copy(
        update={
            "daemon": base.daemon.model_copy(update={"fence_radius_m": 1.5}),
        }
    )
    stop = asyncio.Event()
    async with ap, open_link(config.link) as link:
        daemon, task = start_daemon(config, link, stop, recorder=None)
        async with Operator(f"udpout://127.0.0.1:{ap.addresses['gcs'][1]}", "px4") as op:
            await asyncio.sleep(3.0)
            assert not ap.armed, "ofpilot does not arm by itself"
            assert daemon.streamer.sent_counts["guidance"] == 0
            assert await op.arm() == 0  # MAV_RESULT_ACCEPTED: hold-here setpoints are flowing
            assert await op.takeoff(1.5) == 0
            await wait_until(lambda: -ap.reported_pose()[2] > 1.3, 20, "the operator's takeoff")
            await wait_until(lambda: ap.mode == "AUTO.LOITER", 10, "takeoff done")
            assert daemon.stats.engagements == 0
            assert await op.set_mode("OFFBOARD") == 0
            await wait_until(lambda: daemon.stats.commands >= 1, 10, "guidance after the engage")
            # Flying north, the vehicle leaves the 1.5 m fence around the engage pose: hold.
            await wait_until(lambda: "outside fence" in daemon.stats.holds, 20, "the fence hold")
            north = ap.reported_pose()[0]
            await asyncio.sleep(2.0)
            assert ap.reported_pose()[0] - north < 0.6, "held near the fence"
        stop.set()
        assert await asyncio.wait_for(task, 10) == 0
