"""Both backends against the fake autopilot in each personality, on real sockets: connect, get
telemetry, engage on the operator's mode switch, fly a square with yaw, and stop commanding the
instant the operator takes over."""

from __future__ import annotations

import asyncio
import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from ofpilot.fakeap.autopilot import FakeAutopilot
from ofpilot.link import SetpointStreamer, open_link
from ofpilot.link.config import LinkConfig
from ofpilot.link.engage import EngageEvent
from ofpilot.messages import Setpoint
from ofpilot.sim.vehicle import VehicleParams

from .conftest import flying, start_rig, wait_until

# A brisk but plausible tune (PX4 parameters are tunable) so the square takes seconds.
FAST = VehicleParams(mpc_xy_p=2.0, mc_yaw_p=4.0, mpc_yawrauto_max_rad_s=math.radians(150))
SQUARE = [(0.8, 0.0, 0.0), (0.8, 0.8, math.pi / 2), (0.0, 0.8, math.pi), (0.0, 0.0, -math.pi / 2)]


def rel_pose(ap: FakeAutopilot, origin: tuple[float, float, float]) -> tuple[float, float, float]:
    n, e, d, _ = ap.reported_pose()
    return n - origin[0], e - origin[1], d - origin[2]


@pytest.mark.parametrize(
    ("personality", "backend"),
    [("px4", "pymavlink"), ("px4", "mavsdk"), ("ardupilot", "pymavlink")],
)
async def test_engage_fly_square_and_takeover(personality: str, backend: str) -> None:
    ap, rig = await start_rig(personality, vehicle=FAST)
    ap.params["MIS_TAKEOFF_ALT"] = (1.0, mavlink.MAV_PARAM_TYPE_REAL32)
    try:
        cfg = rig.link_config(backend=backend)
        async with open_link(cfg) as link, rig.operator() as op:
            assert link.kind == personality
            first = await asyncio.wait_for(anext(aiter(link.vehicle_states())), 3.0)
            assert math.isfinite(first.north_m)
            assert math.isfinite(first.yaw_rad)
            st = SetpointStreamer(link, cfg)
            events: list[EngageEvent] = []
            sent: list[Setpoint] = []

            async def collect_events() -> None:
                async for e in st.subscribe_events():
                    events.append(e)

            async def collect_sent() -> None:
                async for s in st.sent.subscribe():
                    sent.append(s)

            tasks = [asyncio.create_task(c) for c in (st.run(), collect_events(), collect_sent())]
            try:
                # An engage is a mode change this process sees: let it see the mode before it.
                await wait_until(lambda: st.machine.mode is not None, 3.0, "first heartbeat")
                # The operator takes off, then switches into OFFBOARD / GUIDED.
                if personality == "px4":
                    assert await op.arm() == mavlink.MAV_RESULT_ACCEPTED
                    assert await op.takeoff(1.0) == mavlink.MAV_RESULT_ACCEPTED
                    await wait_until(lambda: ap.mode == "AUTO.LOITER", 6.0, "PX4 takeoff")
                    await asyncio.sleep(cfg.engage_min_stream_s)
                    await wait_until(lambda: st.machine.landed == "in_air", 2.0, "in air seen")
                    assert not st.machine.engaged
                    assert await op.set_mode("OFFBOARD") == mavlink.MAV_RESULT_ACCEPTED
                else:
                    assert await op.set_mode("GUIDED") == mavlink.MAV_RESULT_ACCEPTED
                    assert await op.arm() == mavlink.MAV_RESULT_ACCEPTED
                    assert not st.machine.engaged  # armed on the ground: never engages there
                    assert await op.takeoff(1.0) == mavlink.MAV_RESULT_ACCEPTED
                await asyncio.wait_for(st.wait_engaged(), 8.0)
                o = st.machine.origin
                assert o is not None
                origin = (o.north_m, o.east_m, o.down_m)
                assert ap.truth.down_m < -0.8  # engaged in the air

                for n, e, yaw in SQUARE:
                    st.write(Setpoint(0.0, n, e, 0.0, yaw))

                    def there(n: float = n, e: float = e, yaw: float = yaw) -> bool:
                        rn, re_, rd = rel_pose(ap, origin)
                        dyaw = math.remainder(ap.truth.yaw_rad - yaw, 2 * math.pi)
                        return (
                            math.hypot(rn - n, re_ - e) < 0.12
                            and abs(dyaw) < 0.1
                            and abs(rd) < 0.15
                        )

                    await wait_until(there, 6.0, f"corner {(n, e, yaw)}")

                # Mid-leg toward a far target, the operator takes over.
                st.write(Setpoint(0.0, 3.0, 0.0, 0.0, 0.0))
                await wait_until(lambda: rel_pose(ap, origin)[0] > 0.4, 3.0, "leg under way")
                hold_mode = "POSCTL" if personality == "px4" else "LOITER"
                assert await op.set_mode(hold_mode) == mavlink.MAV_RESULT_ACCEPTED
                t_switch = ap.now_s
                await wait_until(lambda: st.machine.state == "taken_over", 3.0, "takeover seen")
                n_sent_at_takeover = len(sent)
                await asyncio.sleep(1.0)
            finally:
                for t in tasks:
                    t.cancel()
                await asyncio.gather(*tasks, return_exceptions=True)

        takeover = [e for e in events if e.name == "takeover"]
        assert len(takeover) == 1
        assert takeover[0].detail["mode"] == hold_mode
        after = sent[n_sent_at_takeover:]
        t_told = min(t for t, mode, _ in ap.heartbeat_log if t >= t_switch and mode == hold_mode)
        wire_after = [s for s in ap.setpoints if s.time_s > t_told + 0.1]
        if personality == "ardupilot":
            # Outside GUIDED ArduPilot ignores targets: after the takeover nothing at all.
            assert after == []
            assert wire_after == []
        else:
            assert after, "hold-here keeps streaming after takeover (hold_after_takeover is on)"
            assert wire_after
        assert all(s.kind == "hold" for s in after)
        # On the wire: once the fake's heartbeat has told the link, nothing but hold-here, i.e.
        # the vehicle's own position (within the hold-here leash, plus the pose's age), never
        # the 3 m target guidance was flying to.
        near = LinkConfig().hold_leash_m + 0.2
        for s in wire_after:
            assert math.hypot(s.north_m - s.vehicle_north_m, s.east_m - s.vehicle_east_m) < near
            assert s.north_m - origin[0] < 2.0
        assert ap.heartbeats_from_companion > 0
    finally:
        await ap.__aexit__(None, None, None)


async def test_mavsdk_without_hold_after_takeover_repeats_no_guidance_target() -> None:
    # MAVSDK's offboard plugin re-sends the last setpoint by itself: with hold_after_takeover
    # off the streamer must still replace the guidance target, and keep the replacement at the
    # vehicle's position, or PX4 would go on receiving the 3 m target after the takeover.
    ap, rig = await start_rig("px4", vehicle=FAST)
    try:
        cfg = rig.link_config(backend="mavsdk", hold_after_takeover=False)
        async with flying(rig, cfg) as f:
            o = f.st.machine.origin
            assert o is not None
            f.st.write(Setpoint(0.0, 3.0, 0.0, 0.0, 0.0))
            await wait_until(lambda: ap.reported_pose()[0] - o.north_m > 0.4, 3.0, "leg")
            assert await f.op.set_mode("POSCTL") == mavlink.MAV_RESULT_ACCEPTED
            t_switch = ap.now_s
            await wait_until(lambda: f.st.machine.state == "taken_over", 3.0, "takeover seen")
            await asyncio.sleep(1.5)
        t_told = min(t for t, mode, _ in ap.heartbeat_log if t >= t_switch and mode == "POSCTL")
        wire_after = [s for s in ap.setpoints if t_told + 0.1 < s.time_s]
        assert wire_after, "MAVSDK keeps sending after the takeover (its own re-send)"
        near = cfg.hold_leash_m + 0.2  # the hold-here leash, plus the pose's age
        for s in wire_after:
            assert math.hypot(s.north_m - s.vehicle_north_m, s.east_m - s.vehicle_east_m) < near
            assert abs(s.down_m - s.vehicle_down_m) < near
    finally:
        await ap.__aexit__(None, None, None)
