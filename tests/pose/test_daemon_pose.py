"""The whole daemon flying on relayed pose against the fake autopilot: when the poses stop it
holds (a logged fault), when they come back it says so and holds on until the operator
engages again; everything relayed is in the log."""

from __future__ import annotations

import asyncio
import math
from pathlib import Path
from typing import Any

from ofpilot.fakeap.autopilot import FakeAutopilot
from ofpilot.link import open_link
from ofpilot.messages import RelayedPose, Setpoint
from ofpilot.pose.config import PoseConfig, UdpJsonConfig
from ofpilot.record import LogReader, Recorder
from ofpilot.record.config import RecordConfig
from ofpilot.record.reader import Event
from tests.daemon.conftest import px4
from tests.daemon.test_daemon import daemon_config, start_daemon
from tests.link.conftest import free_udp_port, wait_until
from tests.pose.helpers import Sender

__all__ = ["px4"]  # the fixture, shared with the daemon tests


async def test_stale_pose_holds_until_the_operator_engages_again(
    px4: tuple[FakeAutopilot, int], tmp_path: Path
) -> None:
    ap, port = px4
    pose_port = free_udp_port()
    pose = PoseConfig(source="udp-json", udp=UdpJsonConfig(port=pose_port), stale_s=0.5)
    config = daemon_config(port, engage="auto", start_altitude_m=1.5).model_copy(
        update={"pose": pose}
    )
    path = tmp_path / "pose.mcap"
    recorder = Recorder.open(path, config=RecordConfig(), resolved_config=config.model_dump())
    sender = Sender(pose_port, rate_hz=50.0)
    sending = asyncio.create_task(sender.run())
    stop = asyncio.Event()
    task: asyncio.Task[int] | None = None
    try:
        async with open_link(config.link) as link:
            daemon, task = start_daemon(config, link, stop, recorder=recorder)
            relay = daemon.pose_relay
            assert relay is not None
            machine = daemon.streamer.machine
            await wait_until(lambda: daemon.stats.commands >= 3, 120, "guidance commands")
            assert machine.engaged
            sender.paused = True  # the motion-capture stream stops
            await wait_until(lambda: not machine.engaged, 2.0, "the pose fault")
            assert "pose_stale" in machine.faults
            guidance_sent = daemon.streamer.sent_counts["guidance"]
            holds_sent = daemon.streamer.sent_counts["hold"]
            held_at = ap.reported_pose()
            await asyncio.sleep(1.5)
            assert daemon.streamer.sent_counts["guidance"] == guidance_sent
            assert daemon.streamer.sent_counts["hold"] > holds_sent + 15
            moved = math.dist(held_at[:2], ap.reported_pose()[:2])
            assert moved < 0.6, moved  # braking from cruise, then holding
            sender.paused = False  # poses are back
            await wait_until(lambda: "pose_stale" not in machine.faults, 2.0, "fault cleared")
            await asyncio.sleep(1.0)
            assert not machine.engaged  # no guidance without a fresh engage
            assert daemon.streamer.sent_counts["guidance"] == guidance_sent
            # The operator engages again: away from OFFBOARD and back.
            ap.operator_set_mode("AUTO.LOITER")
            await asyncio.sleep(0.5)
            ap.operator_set_mode("OFFBOARD")
            await wait_until(lambda: machine.engaged, 5.0, "re-engage")
            stop.set()
            assert await asyncio.wait_for(task, 10) == 0
    finally:
        stop.set()
        if task is not None:
            await asyncio.gather(task, return_exceptions=True)  # before the log is closed
        sending.cancel()
        await asyncio.gather(sending, return_exceptions=True)
        recorder.close()

    entries = list(LogReader(path).entries(["/events", "/pose/relayed", "/setpoint"]))
    events = [e.value for e in entries if isinstance(e.value, Event)]
    names = [e.name for e in events]
    stale_t = next(e.time_s for e in events if e.name == "pose.stale")
    fault = next(e for e in events if e.name == "engage.fault")
    assert fault.fields["reason"] == "pose_stale"
    assert fault.time_s >= stale_t
    assert names.index("pose.fresh") < names.index("engage.fault_cleared")
    assert names.count("engage.engaged") == 2
    cleared_t = next(e.time_s for e in events if e.name == "engage.fault_cleared")
    second_engage_t = [e.time_s for e in events if e.name == "engage.engaged"][1]
    between: list[Any] = [
        e.value
        for e in entries
        if isinstance(e.value, Setpoint) and stale_t + 0.1 < e.value.time_s < second_engage_t
    ]
    assert between
    assert all(sp.kind == "hold" for sp in between)  # nothing but hold while stale and after
    relayed = [e.value for e in entries if isinstance(e.value, RelayedPose)]
    assert len(relayed) == relay.sent
    assert {r.message for r in relayed} == {"ODOMETRY"}
    assert cleared_t > stale_t
