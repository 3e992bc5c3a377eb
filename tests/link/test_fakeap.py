"""The fake autopilot honours the PX4 v1.16 / ArduCopter SITL facts of docs/design.md §4."""

from __future__ import annotations

import asyncio
import struct
from typing import Any

from pymavlink.dialects.v20 import all as mavlink_all
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from ofpilot.link.modes import px4_custom_mode, px4_mode_name, px4_mode_of

from .conftest import Operator, Rig, wait_until

ACCEPTED, DENIED = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED


def test_px4_custom_modes_match_observed_values() -> None:
    assert px4_custom_mode("OFFBOARD") == 393216
    assert px4_custom_mode("POSCTL") == 196608
    assert px4_custom_mode("AUTO.LOITER") == 50593792
    assert px4_custom_mode("AUTO.LAND") == 100925440
    assert px4_mode_name(50593792) == "AUTO.LOITER"
    assert px4_mode_name(12345).startswith("UNKNOWN")
    # DO_SET_MODE's main / sub numbers (the fake decodes them with the same table).
    assert px4_mode_of(4, 3) == "AUTO.LOITER"
    assert px4_mode_of(6, 0) == "OFFBOARD"
    assert px4_mode_of(4, 0) is None  # AUTO needs its sub mode


def hold_target(op: object, rig: Rig) -> object:
    n, e, d, yaw = rig.ap.reported_pose()
    return op.mav.set_position_target_local_ned_encode(  # type: ignore[attr-defined]
        0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0x9F8, n, e, d, 0, 0, 0, 0, 0, 0, yaw, 0
    )


def _rates_hz(op: Operator, t0: float, seconds: float, *names: str) -> dict[str, float]:
    return {k: len(op.of_type(k, t0)) / seconds for k in names}


async def test_px4_streams_heartbeat_and_telemetry_at_sitl_rates(px4_rig: Rig) -> None:
    # On the offboard-API link, where the daemon listens (PX4's onboard MAVLink mode).
    async with Operator(px4_rig.link_url, "px4") as op:
        await asyncio.sleep(0.3)
        t0 = asyncio.get_running_loop().time()
        await asyncio.sleep(2.0)
        names = ("ATTITUDE", "LOCAL_POSITION_NED", "ODOMETRY", "EXTENDED_SYS_STATE", "HEARTBEAT")
        rate = _rates_hz(op, t0, 2.0, *names)
        # Every stream flows, in PX4's proportions (ATTITUDE ~100 Hz, LOCAL_POSITION_NED and
        # ODOMETRY ~30 Hz, EXTENDED_SYS_STATE 5 Hz, HEARTBEAT 1 Hz). The absolute rates are
        # checked in lockstep (tests/fakeap); on a loaded machine the fake's ticks run late and
        # every stream slows alike, so here only the ratios are asserted.
        assert rate["HEARTBEAT"] >= 0.5
        # ATTITUDE goes out on every physics tick: late ticks slow it most.
        assert 1.5 <= rate["ATTITUDE"] / rate["LOCAL_POSITION_NED"] <= 4.5
        assert 0.8 <= rate["ODOMETRY"] / rate["LOCAL_POSITION_NED"] <= 1.25
        assert 4.0 <= rate["LOCAL_POSITION_NED"] / rate["EXTENDED_SYS_STATE"] <= 8.0
        assert rate["LOCAL_POSITION_NED"] >= 10.0
        hb = op.of_type("HEARTBEAT")[-1]
        assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
        assert hb.custom_mode == 196608  # POSCTL


async def test_px4s_ground_station_link_streams_its_normal_mode_set(px4_rig: Rig) -> None:
    # PX4 SITL's 18570 link runs MAVLink's "normal" mode: ATTITUDE 15 Hz, GLOBAL_POSITION_INT
    # 5 Hz, LOCAL_POSITION_NED 1 Hz; no ODOMETRY, no TIMESYNC requests.
    async with px4_rig.operator() as op:
        await asyncio.sleep(0.3)
        t0 = asyncio.get_running_loop().time()
        await asyncio.sleep(2.0)
        names = ("ATTITUDE", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "ODOMETRY", "TIMESYNC")
        rate = _rates_hz(op, t0, 2.0, *names)
        assert rate["ODOMETRY"] == 0.0
        assert rate["TIMESYNC"] == 0.0
        assert rate["GLOBAL_POSITION_INT"] >= 2.0
        assert 2.0 <= rate["ATTITUDE"] / rate["GLOBAL_POSITION_INT"] <= 4.0
        assert rate["LOCAL_POSITION_NED"] <= 1.5


async def test_a_minimal_ground_station_link_streams_what_px4s_minimal_mode_does() -> None:
    from .conftest import start_rig

    ap, rig = await start_rig("px4", gcs_mode="minimal")
    try:
        async with rig.operator() as op:
            await asyncio.sleep(0.3)
            t0 = asyncio.get_running_loop().time()
            await asyncio.sleep(2.0)
            names = ("ATTITUDE", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "HEARTBEAT")
            rate = _rates_hz(op, t0, 2.0, *names)
            assert rate["LOCAL_POSITION_NED"] == 0.0  # only when asked
            assert rate["HEARTBEAT"] >= 0.5
            assert 1.2 <= rate["ATTITUDE"] / rate["GLOBAL_POSITION_INT"] <= 3.0  # 10 / 5 Hz
            # Asked for at the default rate (interval 0), it is the link's default: none.
            acked = await op.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 32, 0)
            assert acked == ACCEPTED
            assert mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED not in ap.streams("gcs")
            acked = await op.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 32, 33_333)
            assert acked == ACCEPTED
            assert ap.streams("gcs")[mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED] < 0.04
        assert ap.streams("offboard")[mavlink.MAVLINK_MSG_ID_ATTITUDE] == 0.01  # onboard's
    finally:
        await ap.__aexit__(None, None, None)


class Px4Operator(Operator):
    """An operator whose parser knows CURRENT_MODE (436: the "all" dialect)."""

    def __init__(self, url: str) -> None:
        super().__init__(url, "px4")
        self._mav = mavlink_all.MAVLink(None, srcSystem=255, srcComponent=190)
        self._mav.robust_parsing = True

    async def __aenter__(self) -> Px4Operator:
        await super().__aenter__()
        return self

    def current_modes(self, since: float = 0.0) -> list[tuple[float, Any]]:
        return [(t, m) for t, m in self.messages if t >= since and m.get_type() == "CURRENT_MODE"]


OFFBOARD, LOITER = px4_custom_mode("OFFBOARD"), px4_custom_mode("AUTO.LOITER")


async def test_px4_current_mode_at_0_5_hz_and_as_asked(px4_rig: Rig) -> None:
    """PX4 streams CURRENT_MODE every 2 s by default, at the interval SET_MESSAGE_INTERVAL
    asks -- but only on a fresh vehicle_status (2 Hz): asked for 5 Hz, PX4 v1.16 sent 2 Hz."""
    async with Px4Operator(px4_rig.operator_url) as op:
        cm = mavlink_all.MAVLINK_MSG_ID_CURRENT_MODE
        # Interval 0 asks for the default rate (and restarts the stream: one comes at once).
        assert await op.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, cm, 0) == ACCEPTED
        await wait_until(lambda: len(op.current_modes()) >= 2, 3.0, "two CURRENT_MODE")
        (t1, m1), (t2, _) = op.current_modes()[:2]
        assert 1.7 <= t2 - t1 <= 2.4
        assert (m1.standard_mode, m1.custom_mode, m1.intended_custom_mode) == (
            mavlink_all.MAV_STANDARD_MODE_POSITION_HOLD,
            px4_custom_mode("POSCTL"),
            px4_custom_mode("POSCTL"),
        )
        assert await op.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, cm, 200_000) == ACCEPTED
        t0 = asyncio.get_running_loop().time()
        await asyncio.sleep(1.6)
        assert 2 <= len(op.current_modes(t0 + 0.1)) <= 4  # ~2 Hz, not 5 Hz


async def test_px4_failsafe_is_critical_keeps_the_intention_and_resumes(px4_rig: Rig) -> None:
    """Over UDP: offboard loss -> AUTO.LOITER with status CRITICAL and intended OFFBOARD;
    setpoints back -> OFFBOARD by itself; a commanded Hold -> intended LOITER, status ACTIVE."""
    ap = px4_rig.ap
    ap.params["COM_OF_LOSS_T"] = (0.3, mavlink.MAV_PARAM_TYPE_REAL32)
    ap.params["COM_OBL_RC_ACT"] = (5, mavlink.MAV_PARAM_TYPE_INT32)
    async with Px4Operator(px4_rig.operator_url) as op:
        cm = mavlink_all.MAVLINK_MSG_ID_CURRENT_MODE
        assert await op.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, cm, 100_000) == ACCEPTED
        for _ in range(4):
            op.send(hold_target(op, px4_rig))
            await asyncio.sleep(0.05)
        assert await op.set_mode("OFFBOARD") == ACCEPTED
        assert await op.arm() == ACCEPTED
        op.send(hold_target(op, px4_rig))
        await wait_until(lambda: ap.mode == "AUTO.LOITER", 1.5, "offboard-loss failsafe")
        loop = asyncio.get_running_loop()
        t_fs = loop.time()

        def latest(since: float) -> tuple[int, int] | None:
            c = op.current_modes(since)
            return (c[-1][1].custom_mode, c[-1][1].intended_custom_mode) if c else None

        def heartbeat_after(since: float) -> Any:
            hb = op.of_type("HEARTBEAT", since)
            return hb[-1] if hb else None

        await wait_until(lambda: latest(t_fs) == (LOITER, OFFBOARD), 0.8, "failsafe CURRENT_MODE")
        await wait_until(lambda: heartbeat_after(t_fs) is not None, 1.5, "a heartbeat")
        assert heartbeat_after(t_fs).system_status == mavlink.MAV_STATE_CRITICAL
        assert heartbeat_after(t_fs).custom_mode == LOITER
        # Setpoints resume: PX4 goes back to OFFBOARD by itself.
        op.send(hold_target(op, px4_rig))
        t_back = loop.time()
        await wait_until(lambda: latest(t_back) == (OFFBOARD, OFFBOARD), 0.8, "back in OFFBOARD")
        streaming = True

        async def stream() -> None:
            while streaming:
                op.send(hold_target(op, px4_rig))
                await asyncio.sleep(0.05)

        task = asyncio.create_task(stream())
        try:
            await wait_until(lambda: heartbeat_after(t_back) is not None, 1.5, "a heartbeat")
            assert heartbeat_after(t_back).system_status == mavlink.MAV_STATE_ACTIVE
            # An operator's (commanded) Hold changes the intention too, and is no failsafe.
            assert await op.set_mode("AUTO.LOITER") == ACCEPTED
            t_op = loop.time()
            await wait_until(lambda: latest(t_op) == (LOITER, LOITER), 0.8, "commanded Hold")
            await wait_until(lambda: heartbeat_after(t_op) is not None, 1.5, "a heartbeat")
            assert heartbeat_after(t_op).system_status == mavlink.MAV_STATE_ACTIVE
            assert ap.mode == "AUTO.LOITER"  # setpoints flowing do not bring it back
        finally:
            streaming = False
            await task


async def test_px4_int32_params_travel_as_raw_bits(px4_rig: Rig) -> None:
    async with px4_rig.operator() as op:
        op.send(op.mav.param_request_read_encode(1, 1, b"COM_OBL_RC_ACT", -1))
        await wait_until(lambda: bool(op.of_type("PARAM_VALUE")), 2.0, "PARAM_VALUE")
        pv = op.of_type("PARAM_VALUE")[-1]
        assert pv.param_type == mavlink.MAV_PARAM_TYPE_INT32
        assert struct.unpack("<i", struct.pack("<f", pv.param_value))[0] == 0
        raw5 = struct.unpack("<f", struct.pack("<i", 5))[0]
        op.send(
            op.mav.param_set_encode(1, 1, b"COM_OBL_RC_ACT", raw5, mavlink.MAV_PARAM_TYPE_INT32)
        )
        await wait_until(lambda: px4_rig.ap.params["COM_OBL_RC_ACT"][0] == 5, 2.0, "param set")
        op.send(op.mav.param_request_list_encode(1, 1))
        await wait_until(
            lambda: len(op.of_type("PARAM_VALUE")) >= 1 + 1 + len(px4_rig.ap.params),
            2.0,
            "param list",
        )


async def test_ardupilot_streams_only_when_asked_and_ignores_targets_outside_guided(
    ardupilot_rig: Rig,
) -> None:
    ap = ardupilot_rig.ap
    async with ardupilot_rig.operator() as op:
        await asyncio.sleep(1.2)
        assert op.of_type("HEARTBEAT")
        assert op.of_type("HEARTBEAT")[-1].autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        assert not op.of_type("LOCAL_POSITION_NED")
        assert not op.of_type("ATTITUDE")
        assert (
            await op.command(
                mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                50_000,
            )
            == ACCEPTED
        )
        await asyncio.sleep(0.5)
        assert 5 <= len(op.of_type("LOCAL_POSITION_NED")) <= 12
        assert not op.of_type("ATTITUDE")
        # Outside GUIDED a position target is silently ignored (and never acknowledged).
        assert ap.mode == "STABILIZE"
        op.send(
            op.mav.set_position_target_local_ned_encode(
                0, 1, 1, 1, 0x9F8, 3.0, 0, -1, 0, 0, 0, 0, 0, 0, 0, 0
            )
        )
        await asyncio.sleep(0.2)
        assert ap.vehicle.target is None
        assert not [
            a for a in op.acks if a[0] == mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED
        ]
        # GUIDED 4 via DO_SET_MODE param1 = 1, param2 = mode; heartbeat custom_mode follows.
        assert await op.set_mode("GUIDED") == ACCEPTED
        await wait_until(lambda: op.of_type("HEARTBEAT")[-1].custom_mode == 4, 2.0, "GUIDED")


async def test_ardupilot_guided_takeoff_and_targets_never_expire(ardupilot_rig: Rig) -> None:
    ap = ardupilot_rig.ap
    async with ardupilot_rig.operator() as op:
        assert await op.set_mode("GUIDED") == ACCEPTED
        assert await op.arm() == ACCEPTED
        op.send(
            op.mav.set_position_target_local_ned_encode(
                0, 1, 1, 1, 0x9F8, 1.0, 0, -1, 0, 0, 0, 0, 0, 0, 0, 0
            )
        )
        await asyncio.sleep(0.5)
        assert ap.truth.down_m > -0.05  # on the ground a target does not lift it: takeoff does
        assert await op.takeoff(0.8) == ACCEPTED
        await wait_until(lambda: ap.truth.down_m < -0.7, 4.0, "GUIDED takeoff")
        op.send(
            op.mav.set_position_target_local_ned_encode(
                0,
                1,
                1,
                1,
                0x9F8,
                0.6,
                0,
                -0.8 + ap.reported_pose()[2] - ap.truth.down_m,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
            )
        )
        await asyncio.sleep(3.5)  # longer than GUID_TIMEOUT: a position target still holds
        assert abs(ap.truth.north_m - 0.6) < 0.1


async def test_stopping_unused_streams_quiets_the_daemons_link_alone(px4_rig: Rig) -> None:
    from ofpilot.link.mavlink_backend import PX4_UNUSED_STREAMS, MavlinkLink

    odometry = mavlink.MAVLINK_MSG_ID_ODOMETRY
    global_position = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
    before = px4_rig.ap.streams("offboard")
    gcs_before = px4_rig.ap.streams("gcs")
    assert odometry in before
    assert global_position in before
    cfg = px4_rig.link_config(backend="pymavlink", stop_unused_streams=True)
    async with px4_rig.operator() as op, MavlinkLink(cfg) as link:
        await wait_until(
            lambda: odometry not in px4_rig.ap.streams("offboard"), 5.0, "ODOMETRY off"
        )
        await wait_until(
            lambda: global_position not in px4_rig.ap.streams("offboard"), 5.0, "GPI off"
        )
        offboard = px4_rig.ap.streams("offboard")
        assert not set(PX4_UNUSED_STREAMS) & set(offboard)
        # What the daemon reads still flows to it; the ground station's link keeps its own.
        assert mavlink.MAVLINK_MSG_ID_ATTITUDE in offboard
        assert mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED in offboard
        state = await asyncio.wait_for(anext(aiter(link.vehicle_states())), 3.0)
        assert state.is_finite()
        assert px4_rig.ap.streams("gcs") == gcs_before
        t0 = asyncio.get_running_loop().time()
        await asyncio.sleep(1.0)
        assert len(op.of_type("GLOBAL_POSITION_INT", t0)) >= 3


async def test_unused_streams_stay_unless_asked(px4_rig: Rig) -> None:
    from ofpilot.link.mavlink_backend import MavlinkLink

    async with MavlinkLink(px4_rig.link_config(backend="pymavlink")) as link:
        await asyncio.wait_for(anext(aiter(link.vehicle_states())), 3.0)
        await asyncio.sleep(0.5)
        assert mavlink.MAVLINK_MSG_ID_ODOMETRY in px4_rig.ap.streams("offboard")


def test_stopping_unused_streams_needs_the_pymavlink_backend() -> None:
    import pytest

    from ofpilot.link import LinkConfig

    with pytest.raises(ValueError, match="stop_unused_streams needs backend = 'pymavlink'"):
        LinkConfig(url="udp://:14540", backend="auto", stop_unused_streams=True)


async def test_setpoints_queued_while_the_fake_was_starved_are_all_taken_at_its_next_wakeup(
    px4_rig: Rig,
) -> None:
    # PX4's receiver thread reads each datagram as it comes. The fake shares a loop that a busy
    # machine starves; all that waited in its socket is read at the next wakeup, never one a
    # loop step (which left setpoints in the kernel, flown late).
    import socket

    ap = px4_rig.ap
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    n, e, d, yaw = ap.reported_pose()
    target = mav.set_position_target_local_ned_encode(
        0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0x9F8, n, e, d, 0, 0, 0, 0, 0, 0, yaw, 0
    ).pack(mav)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as daemon:
        await asyncio.sleep(0.1)
        before = len(ap.setpoints)
        for _ in range(30):  # into the fake's socket: its loop (ours) does not run meanwhile
            daemon.sendto(target, ap.addresses["offboard"])
        await asyncio.sleep(0)
        await asyncio.sleep(0)  # the wakeup that reads the socket
        assert len(ap.setpoints) - before == 30
