"""The opt-in ``auto`` engage policy (simulation): switch mode, arm, climb, engage."""

from __future__ import annotations

import asyncio

import pytest
from structlog.testing import capture_logs

from ofpilot.fakeap.autopilot import FakeAutopilot
from ofpilot.link import SetpointStreamer, open_link
from ofpilot.link.engage import EngageEvent
from ofpilot.sim.vehicle import VehicleParams

from .conftest import FAST_VEHICLE, start_rig, wait_until


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
async def test_auto_policy_takes_off_and_engages(personality: str) -> None:
    extra = {"arm_refused_for_s": 4.0} if personality == "ardupilot" else {}
    ap, rig = await start_rig(personality, vehicle=VehicleParams(**FAST_VEHICLE), **extra)  # type: ignore[arg-type]
    try:
        cfg = rig.link_config(
            backend="pymavlink", engage="auto", start_altitude_m=1.0, engage_min_stream_s=0.5
        )
        async with open_link(cfg) as link:
            st = SetpointStreamer(link, cfg)
            task = asyncio.create_task(st.run())
            try:
                await asyncio.wait_for(st.wait_engaged(), 8.0)
                await wait_until(lambda: ap.truth.down_m < -0.85, 8.0, "start altitude")
                assert ap.armed
                assert ap.mode == link.offboard_mode
                o = st.machine.origin
                assert o is not None
                assert o.down_m > -0.5  # engaged on the ground (auto policy only)
                if personality == "ardupilot":
                    assert ap.commander.arm_refusals >= 1  # pre-arm checks failed first: it retried
            finally:
                task.cancel()
                await asyncio.gather(task, return_exceptions=True)
    finally:
        await ap.__aexit__(None, None, None)


async def test_operator_policy_never_arms() -> None:
    ap, rig = await start_rig("px4")
    try:
        cfg = rig.link_config(backend="pymavlink")
        async with open_link(cfg) as link:
            st = SetpointStreamer(link, cfg)
            task = asyncio.create_task(st.run())
            await asyncio.sleep(2.5)
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)
        assert not ap.armed
        assert ap.mode == "POSCTL"
        assert st.sent_counts["guidance"] == 0
        assert st.sent_counts["hold"] > 30  # PX4: hold-here streams so OFFBOARD can be accepted
    finally:
        await ap.__aexit__(None, None, None)


async def test_a_denied_mode_request_is_retried() -> None:
    ap, rig = await start_rig("px4", vehicle=VehicleParams(**FAST_VEHICLE))
    try:
        ap.reject_mode("OFFBOARD", times=2)
        cfg = rig.link_config(
            backend="pymavlink", engage="auto", start_altitude_m=1.0, engage_min_stream_s=0.5
        )
        async with open_link(cfg) as link:
            st = SetpointStreamer(link, cfg)
            with capture_logs() as logs:
                task = asyncio.create_task(st.run())
                try:
                    await asyncio.wait_for(st.wait_engaged(), 15.0)
                finally:
                    task.cancel()
                    await asyncio.gather(task, return_exceptions=True)
        retries = [e for e in logs if e["event"] == "auto_engage_retry"]
        assert [(e["step"], e["result"]) for e in retries] == [("set_mode(OFFBOARD)", "DENIED")] * 2
        assert st.auto_engage_failed is None
        assert ap.armed
        assert ap.mode == "OFFBOARD"
    finally:
        await ap.__aexit__(None, None, None)


async def hold_streams_on(ap: FakeAutopilot, task: asyncio.Task[None], seconds: float) -> None:
    """The streamer task goes on, and hold-here setpoints keep reaching the autopilot."""
    received = len(ap.setpoints)
    await asyncio.sleep(seconds)
    assert not task.done(), "the stream goes on after the auto policy gave up"
    assert len(ap.setpoints) > received + 5


async def test_a_mode_request_denied_for_good_gives_up_and_holds() -> None:
    ap, rig = await start_rig("px4")
    try:
        ap.reject_mode("OFFBOARD", times=1000)
        cfg = rig.link_config(
            backend="pymavlink", engage="auto", engage_min_stream_s=0.5, arm_timeout_s=2.0
        )
        async with open_link(cfg) as link:
            st = SetpointStreamer(link, cfg)
            events: list[EngageEvent] = []
            with capture_logs() as logs:
                task = asyncio.create_task(st.run())
                sub = asyncio.create_task(collect_events(st, events))
                try:
                    await wait_until(lambda: st.auto_engage_failed is not None, 15.0, "give up")
                    await hold_streams_on(ap, task, 1.0)
                finally:
                    task.cancel()
                    sub.cancel()
                    await asyncio.gather(task, sub, return_exceptions=True)
        assert not ap.armed, "not armed after the mode was refused"
        assert st.sent_counts["guidance"] == 0
        (failed,) = [e for e in logs if e["event"] == "auto_engage_failed"]
        assert failed["log_level"] == "error"
        assert (failed["step"], failed["result"]) == ("set_mode(OFFBOARD)", "DENIED")
        assert "holding" in failed["message"]
        assert [e.name for e in events].count("auto_engage_failed") == 1  # for the log too
        assert any(e["event"] == "final_hold_sent" for e in logs)
    finally:
        await ap.__aexit__(None, None, None)


async def test_no_engage_after_arming_gives_up_says_why_and_holds() -> None:
    ap, rig = await start_rig("px4")
    try:
        cfg = rig.link_config(backend="pymavlink", engage="auto", engage_min_stream_s=1.5)
        async with open_link(cfg) as link:
            st = SetpointStreamer(link, cfg)
            m = st.machine
            with capture_logs() as logs:
                task = asyncio.create_task(st.run())
                try:
                    await wait_until(
                        lambda: m.pose is not None and bool(m.mode) and m.link_up, 10.0, "pose"
                    )
                    # The policy asks for the mode 1.7 s from now; the pose is stale (a fault)
                    # 0.5 s from now, so the engage after arming is refused.
                    ap.stall_telemetry(60.0)
                    await wait_until(lambda: st.auto_engage_failed is not None, 20.0, "give up")
                    await hold_streams_on(ap, task, 1.0)
                finally:
                    task.cancel()
                    await asyncio.gather(task, return_exceptions=True)
        assert ap.armed, "mode and arming were accepted; the engage was not"
        assert not m.engaged
        (failed,) = [e for e in logs if e["event"] == "auto_engage_failed"]
        assert failed["step"] == "engage"
        assert "not engaged 5 s after arming" in failed["message"]
        assert "telemetry_stale" in failed["message"], "the engage refusal says why"
        assert not [e for e in logs if e.get("exc_info")], "no traceback"
    finally:
        await ap.__aexit__(None, None, None)


async def collect_events(st: SetpointStreamer, out: list[EngageEvent]) -> None:
    async for e in st.subscribe_events():
        out.append(e)
