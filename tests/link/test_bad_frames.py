"""Malformed MAVLink: parsed in slices for a time budget a loop step, the event loop free
between the steps, counted, and
said in one line per burst (SPEC §6)."""

from __future__ import annotations

import asyncio
import itertools
import math
import random
import time

import pytest
from pymavlink.dialects.v20 import all as mavlink
from structlog.testing import capture_logs

from ofpilot.link import LinkConfig, mavlink_backend
from ofpilot.link.mavlink_backend import MavlinkLink
from ofpilot.messages import Setpoint

from .conftest import flying, start_rig, wait_until
from .test_faults import FAST, keep_writing


def _heartbeat() -> bytes:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    return mav.heartbeat_encode(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 4, 4
    ).pack(mav)


async def test_a_garbage_burst_is_parsed_for_a_budget_per_loop_step_and_the_loop_runs_between(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # Each slice parsed "takes" 1 ms on the parser's budget clock: 5 slices a loop step, then
    # the loop's other tasks run. A fixed 2 KB a step fell behind PX4's stream on a loaded
    # machine, whose loop steps take 0.1-0.3 s; in one go the loop would stall.
    ticks = itertools.count()
    monkeypatch.setattr(mavlink_backend, "_budget_clock", lambda: next(ticks) * 1e-3)
    monkeypatch.setattr(mavlink_backend, "PARSE_BUDGET_S", 0.005)
    now = [5.0]
    link = MavlinkLink(
        LinkConfig(url="tcp://127.0.0.1:5760", autopilot="ardupilot"), clock=lambda: now[0]
    )
    rng = random.Random(5)
    burst = bytes(rng.getrandbits(8) for _ in range(100_000)) + _heartbeat()
    steps = 0

    async def other_task() -> None:
        nonlocal steps
        while True:
            steps += 1
            await asyncio.sleep(0)

    parser = link._spawn(link._parse_loop(), name="link-parse")
    other = asyncio.create_task(other_task())
    try:
        await asyncio.sleep(0)
        link._on_bytes(burst)  # one read off the socket: 100 KB of garbage, then a heartbeat
        steps = 0
        now[0] = 9.0  # parsed later than it came
        await asyncio.wait_for(link._heard.wait(), 30.0)
    finally:
        for t in (parser, other):
            t.cancel()
        await asyncio.gather(parser, other, return_exceptions=True)
    slices = math.ceil(len(burst) / mavlink_backend.PARSE_SLICE_BYTES)
    # 5 slices a step, and a few steps of waking up (the event, the wait) around them
    assert slices / 5 - 1 <= steps <= slices / 5 + 4
    assert link.bad_frames > 0
    assert link._last_heartbeat_s == 5.0, "stamped when it came, not when it was parsed"


def test_bad_frames_are_said_once_per_burst_with_their_count() -> None:
    link = MavlinkLink(LinkConfig(url="tcp://127.0.0.1:5760", autopilot="ardupilot"))
    with capture_logs() as logs:
        link._note_bad_frames(0.0, 0)
        for k, total in enumerate((40, 90, 120)):  # a burst over three health samples
            link._note_bad_frames(0.1 * (k + 1), total)
        assert logs == []
        link._note_bad_frames(0.4, 120)  # over: said
        link._note_bad_frames(0.5, 120)
        assert [(e["event"], e["count"], e["total"]) for e in logs] == [("bad_frames", 120, 120)]
        logs.clear()
        # A flood that goes on: at most one line per period while it lasts, then the rest.
        t, total = 10.0, 120
        while t < 22.0:
            total += 10
            link._note_bad_frames(t, total)
            t += 0.1
        link._note_bad_frames(t, total)
    said = [e["count"] for e in logs if e["event"] == "bad_frames"]
    assert len(said) == 3  # at 15 s, 20 s and at its end
    assert sum(said) == total - 120


async def test_garbage_on_the_ardupilot_link_is_counted_said_and_ends_nothing() -> None:
    ap, rig = await start_rig("ardupilot", vehicle=FAST)
    try:
        cfg = rig.link_config(backend="pymavlink")
        async with flying(rig, cfg) as f:
            writer = asyncio.create_task(keep_writing(f.st, Setpoint(0.0, 0.5, 0.2, 0.0, 0.3)))
            await asyncio.sleep(0.5)
            with capture_logs() as logs:
                ap.send_garbage(n_bytes=100_000, seed=11)
                await wait_until(
                    lambda: any(e["event"] == "bad_frames" for e in logs), 10.0, "bad_frames"
                )
                sent = len(ap.setpoints)
                await wait_until(lambda: len(ap.setpoints) > sent + 5, 5.0, "the stream on")
            writer.cancel()
            assert f.st.machine.engaged
            assert not f.st.machine.faults, "a garbage burst is no telemetry fault"
            said = [e["count"] for e in logs if e["event"] == "bad_frames"]
            assert sum(said) == f.link.bad_frames > 0
            assert len(said) < f.link.bad_frames / 50, "a line per burst, not per frame"
    finally:
        await ap.__aexit__(None, None, None)


async def test_a_burst_that_takes_long_to_parse_is_late_input_not_a_fault() -> None:
    # A busy machine parses a garbage burst many times slower than an idle one: the poses
    # queued behind it come out of the parser older than the telemetry timeout. They were
    # late, never missing: hold while the link catches up, then guide on; no fault latches.
    ap, rig = await start_rig("px4", vehicle=FAST)
    try:
        cfg = rig.link_config(backend="pymavlink")
        async with flying(rig, cfg) as f:
            link = f.link
            parse = link._parse

            def starved_parse(data: bytes, sender: str | None, received_s: float) -> None:
                time.sleep(len(data) * 10e-6)  # 10 s/MB: the 100 KB burst takes over 1 s
                parse(data, sender, received_s)

            link._parse = starved_parse  # type: ignore[method-assign]
            writer = asyncio.create_task(keep_writing(f.st, Setpoint(0.0, 0.5, 0.2, 0.0, 0.3)))
            await wait_until(lambda: f.st.sent_counts["guidance"] > 0, 5.0, "guidance")
            ap.send_garbage(n_bytes=100_000, seed=11)
            await wait_until(lambda: "telemetry_late" in f.event_names(), 10.0, "late telemetry")
            t_late = next(e.time_s for e in f.events if e.name == "telemetry_late")
            await wait_until(
                lambda: "telemetry_caught_up" in f.event_names(), 30.0, "the link caught up"
            )
            sent = f.st.sent_counts["guidance"]
            await wait_until(lambda: f.st.sent_counts["guidance"] > sent + 5, 10.0, "guiding")
            writer.cancel()
            assert f.st.machine.engaged
            assert not f.st.machine.faults
            assert "fault" not in f.event_names()
            assert any(s.kind == "hold" for s in f.sent if s.time_s >= t_late), (
                "a late pose is held on, not guided from"
            )
    finally:
        await ap.__aexit__(None, None, None)


def test_a_real_px4s_messages_this_dialect_lacks_are_not_bad_frames() -> None:
    from pymavlink import mavutil

    from ofpilot.link.mavlink_backend import unknown_frame_source

    from ..fakeap.recordings import TRACE, recordings_dir

    # A real PX4 v1.16 SIH's traffic to a companion, as recorded: its unknown ids (8, 380,
    # 410, 411) came ~2 a second, every one of them a "bad frame" before.
    tlog = mavutil.mavlink_connection(str(recordings_dir() / TRACE))
    frames: list[bytes] = []
    while (msg := tlog.recv_match()) is not None:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if isinstance(msg, mavlink.MAVLink_unknown):
            decoded = unknown_frame_source(msg)
            assert decoded is not None
            src = decoded[:2]
        if src == (1, 1):  # the autopilot's own; the tlog has the companion's too
            frames.append(bytes(msg.get_msgbuf()))
    link = MavlinkLink(LinkConfig(url="udp://:14540", autopilot="px4", backend="pymavlink"))
    with capture_logs() as logs:
        for frame in frames:
            link._parse(frame, "127.0.0.1:14580", 0.0)
    assert link.unknown_messages >= 100
    assert link.bad_frames == 0
    said = sorted(e["msg_id"] for e in logs if e["event"] == "mavlink_unknown_message")
    assert said == [8, 380, 410, 411]  # once per id
    # The same frames from another system are bad frames: nothing vouches for them.
    stranger = MavlinkLink(LinkConfig(url="udp://:14540", autopilot="px4", backend="pymavlink"))
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    px4_heartbeat = mav.heartbeat_encode(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 4
    ).pack(mav)
    stranger._parse(px4_heartbeat, "127.0.0.1:14580", 0.0)  # latched on system 1
    spoof = bytearray(frames[next(i for i, f in enumerate(frames) if f[7] == 154 and f[8] == 1)])
    spoof[5] = 42  # system id 42
    stranger._parse(bytes(spoof), "127.0.0.1:14580", 0.0)
    assert stranger.unknown_messages == 0
    assert stranger.bad_frames == 1
