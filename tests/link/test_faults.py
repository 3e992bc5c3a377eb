"""Faults on real sockets: link drop and reconnect, telemetry stall, a refused mode, garbage on
the wire, NaN telemetry. Each has a defined reaction (docs/design.md §6)."""

from __future__ import annotations

import asyncio
import math
import random

import pytest

from ofpilot.link import LinkConfig, LinkError, SetpointStreamer, open_link
from ofpilot.link.config import parse_url
from ofpilot.link.transport import make_transport
from ofpilot.messages import Setpoint
from ofpilot.sim.vehicle import VehicleParams

from .conftest import FAST_VEHICLE, flying, start_rig, wait_until

FAST = VehicleParams(**FAST_VEHICLE)  # type: ignore[arg-type]
FAR = Setpoint(0.0, 5.0, 0.0, 0.0, 0.0)  # guidance target far ahead (engage frame)


# Hold-here lies within the hold-here leash of the vehicle, plus what it moves in a pose's age.
NEAR_M = LinkConfig().hold_leash_m + 0.2


def near_vehicle(s: object, tol_m: float = NEAR_M) -> bool:
    return math.hypot(s.north_m - s.vehicle_north_m, s.east_m - s.vehicle_east_m) < tol_m  # type: ignore[attr-defined]


async def keep_writing(st: SetpointStreamer, sp: Setpoint) -> None:
    """Guidance at 5 Hz, always the same decision."""
    while True:
        st.write(sp)
        await asyncio.sleep(0.2)


async def test_link_drop_and_reconnect_holds_until_fresh_engage() -> None:
    ap, rig = await start_rig("px4", vehicle=FAST)
    try:
        cfg = rig.link_config(backend="pymavlink", link_timeout_s=1.2)
        async with flying(rig, cfg) as f:
            writer = asyncio.create_task(keep_writing(f.st, FAR))
            await wait_until(
                lambda: f.st.machine.pose is not None and f.st.machine.pose.north_m > 0.3,
                3.0,
                "under way",
            )
            ap.drop_link(2.5)
            t_drop = ap.now_s
            await wait_until(lambda: "link_lost" in f.st.machine.faults, 3.0, "link lost")
            assert f.st.machine.state == "faulted"
            # The fake's offboard-loss failsafe fires ~COM_OF_LOSS_T after the drop ...
            await wait_until(lambda: ap.mode == "AUTO.LOITER", 2.5, "offboard-loss failsafe")
            t_fs = next(
                t for t, m in ap.commander.mode_history if m == "AUTO.LOITER" and t >= t_drop
            )
            assert 0.9 < t_fs - t_drop < 1.5
            # ... and when our stream reaches it again it re-enters OFFBOARD by itself.
            await wait_until(lambda: ap.mode == "OFFBOARD", 3.0, "PX4 back in OFFBOARD")
            await wait_until(lambda: "link_lost" not in f.st.machine.faults, 3.0, "link back")
            t_back = ap.now_s
            await asyncio.sleep(2.5)
            assert f.st.machine.state == "faulted"  # no guidance resumed on its own
            after = [s for s in ap.setpoints if s.time_s > t_back]
            assert after
            assert all(near_vehicle(s) for s in after)
            assert (
                "engaged"
                not in [e.name for e in f.events if e.time_s > 0 and e.name == "engaged"][1:]
            )
            # A fresh operator engage resumes guidance.
            await f.op.set_mode("POSCTL")
            await wait_until(lambda: f.st.machine.mode == "POSCTL", 2.0, "POSCTL seen")
            await f.op.set_mode("OFFBOARD")
            await wait_until(lambda: f.st.machine.engaged, 3.0, "re-engaged")
            n0 = len(ap.setpoints)
            await asyncio.sleep(0.5)
            assert any(not near_vehicle(s) for s in ap.setpoints[n0:])  # guidance target again
            writer.cancel()
        names = f.event_names()
        assert names.count("engaged") == 2
        assert "fault" in names
    finally:
        await ap.__aexit__(None, None, None)


async def test_setpoint_loss_failsafe_and_auto_return_do_not_re_engage() -> None:
    # One-way loss: the fake loses our setpoints for longer than COM_OF_LOSS_T while heartbeats
    # and telemetry flow and our sends succeed. It failsafes to Hold, then re-enters OFFBOARD by
    # itself when setpoints reach it again: that is no operator engage.
    ap, rig = await start_rig("px4", vehicle=FAST)
    try:
        cfg = rig.link_config(backend="pymavlink")
        async with flying(rig, cfg) as f:
            writer = asyncio.create_task(keep_writing(f.st, FAR))
            await wait_until(lambda: f.st.machine.state == "engaged", 1.0, "engaged")
            ap.drop_setpoints(1.6)
            await wait_until(lambda: ap.mode == "AUTO.LOITER", 2.5, "offboard-loss failsafe")
            await wait_until(lambda: ap.mode == "OFFBOARD", 3.0, "PX4 back in OFFBOARD")
            await wait_until(lambda: f.st.machine.mode == "OFFBOARD", 2.0, "return seen")
            t_back = ap.now_s
            await asyncio.sleep(1.0)
            writer.cancel()
            assert f.st.machine.state == "taken_over"
        refused = [e for e in f.events if e.name == "engage_refused"]
        assert refused
        assert str(refused[-1].detail["reason"]).startswith("unrequested_exit_to:AUTO.LOITER")
        assert f.event_names().count("engaged") == 1
        after = [s for s in ap.setpoints if s.time_s > t_back + 0.1]
        assert after
        assert all(near_vehicle(s) for s in after)  # hold-here, never the 5 m target
    finally:
        await ap.__aexit__(None, None, None)


async def test_telemetry_stall_holds_where_the_vehicle_was() -> None:
    ap, rig = await start_rig("px4", vehicle=FAST)
    try:
        cfg = rig.link_config(backend="pymavlink")
        async with flying(rig, cfg) as f:
            writer = asyncio.create_task(keep_writing(f.st, FAR))
            await wait_until(
                lambda: f.st.machine.pose is not None and f.st.machine.pose.north_m > 0.3,
                3.0,
                "under way",
            )
            ap.stall_telemetry(2.0)
            await wait_until(lambda: "telemetry_stale" in f.st.machine.faults, 1.5, "stale seen")
            last = f.st.machine.pose
            assert last is not None
            n0 = len(f.sent)
            await asyncio.sleep(0.8)  # still stalled
            held = f.sent[n0:]
            assert held
            assert all(s.kind == "hold" for s in held)
            assert all(abs(s.north_m - last.north_m) < 1e-9 for s in held)
            await asyncio.sleep(1.5)  # telemetry is back: still holding (latched)
            assert f.st.machine.state == "faulted"
            assert all(s.kind == "hold" for s in f.sent[n0:])
            # The vehicle stopped near where the last pose put it, not at the far target.
            assert abs(ap.reported_pose()[0] - last.north_m) < 0.6
            writer.cancel()
    finally:
        await ap.__aexit__(None, None, None)


async def test_nan_telemetry_holds_and_never_sends_nan() -> None:
    ap, rig = await start_rig("px4", vehicle=FAST)
    try:
        cfg = rig.link_config(backend="pymavlink")
        async with flying(rig, cfg) as f:
            writer = asyncio.create_task(keep_writing(f.st, FAR))
            await asyncio.sleep(0.4)
            ap.inject_nan(1.0)
            await wait_until(lambda: "telemetry_nonfinite" in f.st.machine.faults, 1.0, "NaN seen")
            n0 = len(ap.setpoints)
            await asyncio.sleep(1.5)
            got = ap.setpoints[n0:]
            assert got
            assert all(math.isfinite(s.north_m) and math.isfinite(s.down_m) for s in got)
            assert f.st.machine.state == "faulted"
            assert all(s.kind == "hold" for s in f.sent[-10:])
            writer.cancel()
    finally:
        await ap.__aexit__(None, None, None)


@pytest.mark.parametrize("backend", ["pymavlink", "mavsdk"])
async def test_refused_mode_is_a_clear_error_and_nothing_is_commanded(backend: str) -> None:
    ap, rig = await start_rig("px4", vehicle=FAST)
    try:
        ap.reject_mode("OFFBOARD", times=1000)
        cfg = rig.link_config(backend=backend, engage="auto", command_retries=1, arm_timeout_s=2.0)
        async with open_link(cfg) as link:
            p = await asyncio.wait_for(anext(aiter(link.vehicle_states())), 3.0)
            # Setpoints flowing (MAVSDK refuses by itself otherwise: NO_SETPOINT_SET).
            await link.send_setpoint(
                Setpoint(p.time_s, p.north_m, p.east_m, p.down_m, p.yaw_rad, "hold")
            )
            with pytest.raises(LinkError) as err:
                await link.set_mode("OFFBOARD")
            assert err.value.origin == "set_mode(OFFBOARD)"
            assert err.value.result in ("DENIED", "COMMAND_DENIED")
            # The auto policy retries, then gives up and goes on holding (no crash).
            st = SetpointStreamer(link, cfg)
            task = asyncio.create_task(st.run())
            try:
                await wait_until(lambda: st.auto_engage_failed is not None, 20.0, "give up")
                assert not task.done(), "the stream goes on after the auto policy gave up"
            finally:
                task.cancel()
                await asyncio.gather(task, return_exceptions=True)
            assert isinstance(st.auto_engage_failed, LinkError)
        assert not st.machine.engaged
        assert st.sent_counts["guidance"] == 0
        assert ap.mode == "POSCTL"
        assert not ap.armed
        assert ap.setpoints
        assert all(near_vehicle(s, 0.05) for s in ap.setpoints)  # hold-here only
    finally:
        await ap.__aexit__(None, None, None)


@pytest.mark.parametrize(
    ("personality", "backend"),
    [("px4", "pymavlink"), ("px4", "mavsdk"), ("ardupilot", "pymavlink")],
)
async def test_garbage_on_the_wire_changes_nothing(personality: str, backend: str) -> None:
    ap, rig = await start_rig(personality, vehicle=FAST)
    try:
        cfg = rig.link_config(backend=backend)
        async with flying(rig, cfg) as f:
            target = Setpoint(0.0, 0.5, 0.2, 0.0, 0.3)
            writer = asyncio.create_task(keep_writing(f.st, target))
            wanted = f.st.machine.to_local(target)

            def on_target(s: object) -> bool:
                got = (s.north_m, s.east_m, s.down_m, s.yaw_rad)  # type: ignore[attr-defined]
                return got == pytest.approx(
                    (wanted.north_m, wanted.east_m, wanted.down_m, wanted.yaw_rad), abs=1e-5
                )

            await wait_until(
                lambda: bool(ap.setpoints) and on_target(ap.setpoints[-1]), 10.0, "guidance"
            )
            before = ap.setpoints[-1]
            sent = ap.send_garbage(n_bytes=100_000, seed=7)  # autopilot -> link
            assert sent > 100_000
            # ... and link -> autopilot, from a stranger on the autopilot's own port.
            rng = random.Random(3)
            port = (
                rig.link_url.rsplit(":", 1)[1]
                if personality == "ardupilot"
                else str(ap.addresses["offboard"][1])
            )
            stranger = make_transport(
                parse_url(
                    f"{'tcp' if personality == 'ardupilot' else 'udpout'}://127.0.0.1:{port}"
                ),
                lambda _b: None,
            )
            await stranger.start()
            for _ in range(100):
                stranger.send(rng.randbytes(1000))
            await stranger.close()
            # Both ends have met the garbage and the link has parsed all it received (on a
            # busy machine that takes long: wait for it, not for a fixed time) ...
            await wait_until(
                lambda: (
                    ap.bad_frames > 0
                    and (
                        backend != "pymavlink"
                        or (f.link.bad_frames > 0 and not f.link.input_pending)
                    )
                ),
                30.0,
                "the garbage parsed",
            )
            # ... then watch a second of the stream as the autopilot receives it.
            t_parsed = ap.now_s
            await wait_until(
                lambda: ap.setpoints[-1].time_s > t_parsed + 1.0, 30.0, "a second of stream"
            )
            assert f.st.machine.engaged
            assert not f.st.machine.faults
            after = ap.setpoints[-5:]
            for s in after:
                assert (s.north_m, s.east_m, s.down_m, s.yaw_rad) == pytest.approx(
                    (before.north_m, before.east_m, before.down_m, before.yaw_rad), abs=1e-6
                )
            if backend == "pymavlink":
                assert f.link.bad_frames > 0  # seen, counted, dropped
            assert ap.bad_frames > 0
            writer.cancel()
    finally:
        await ap.__aexit__(None, None, None)
