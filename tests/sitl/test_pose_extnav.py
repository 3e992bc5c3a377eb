"""ArduCopter SITL with GPS off, flying on poses that the relay feeds it (``ARDUPILOT_DIR``;
skipped with the reason otherwise).

A motion-capture stand-in reads SITL's true state (SIM_STATE, on a MAVLink port of its own)
and sends it as UDP JSON to the relay, which relays VISION_POSITION_ESTIMATE and the EKF
origin over the daemon's link. The external-navigation parameter set is the README's: with it
the vehicle arms, takes off and holds, its EKF on the truth; with EK3_SRC1_VELXY / VELZ left
at GPS it refuses to arm ("EK3 sources require GPS").
"""

from __future__ import annotations

import asyncio
import json
import math
import socket
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from ofpilot.link import open_link
from ofpilot.link.config import LinkConfig
from ofpilot.pose.config import PoseConfig, UdpJsonConfig
from ofpilot.pose.relay import PoseRelay
from ofpilot.sitl.autopilots import ArduPilotProcess, available
from ofpilot.sitl.ground import GroundStation
from tests.link.conftest import free_udp_port

pytestmark = pytest.mark.sitl

INSTANCE = 6  # ports of their own (5820 daemon, 5822 ground station, 5823 truth)
EXTNAV = {
    "VISO_TYPE": 1,
    "EK3_SRC1_POSXY": 6,
    "EK3_SRC1_VELXY": 6,
    "EK3_SRC1_POSZ": 6,
    "EK3_SRC1_VELZ": 6,
    "EK3_SRC1_YAW": 6,
    "GPS1_TYPE": 0,
}
HOME_LAT, HOME_LON, HOME_ALT = (float(v) for v in ArduPilotProcess.HOME.split(",")[:3])
EARTH_RADIUS_M = 6_378_137.0


@dataclass
class Truth:
    """The latest true pose, NED from where the vehicle started, m."""

    north_m: float = math.nan
    east_m: float = math.nan
    down_m: float = math.nan
    samples: int = 0


class MotionCaptureStandIn:
    """SIM_STATE (SITL's true state) -> UDP JSON poses (frame "ned") to ``pose_port``, from a
    thread that is the only reader of its MAVLink connection."""

    def __init__(self, url: str, pose_port: int) -> None:
        self.gcs = GroundStation(url, kind="ardupilot")
        self.pose_port = pose_port
        self.truth = Truth()
        self._origin: tuple[float, float, float] | None = None
        self._stop = threading.Event()
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._thread = threading.Thread(target=self._run, name="mocap-stand-in", daemon=True)

    def start(self) -> None:
        self.gcs.wait("SITL heartbeat", lambda: self.gcs.heartbeat_s > 0, 30.0)
        self.gcs.request_interval(108, 50.0)  # SIM_STATE
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.gcs.conn.recv_match(type="SIM_STATE", blocking=True, timeout=0.2)
            if msg is None:
                continue
            lat, lon, alt = msg.lat_int * 1e-7, msg.lon_int * 1e-7, float(msg.alt)
            if self._origin is None:
                self._origin = (lat, lon, alt)
            lat0, lon0, alt0 = self._origin
            t = self.truth
            t.north_m = math.radians(lat - lat0) * EARTH_RADIUS_M
            t.east_m = math.radians(lon - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
            t.down_m = alt0 - alt
            t.samples += 1
            pose = {
                "t": time.monotonic(),
                "x": t.north_m,
                "y": t.east_m,
                "z": t.down_m,
                "qw": msg.q1,
                "qx": msg.q2,
                "qy": msg.q3,
                "qz": msg.q4,
            }
            self._sock.sendto(json.dumps(pose).encode(), ("127.0.0.1", self.pose_port))

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self._sock.close()
        self.gcs.close()


@pytest.fixture
def sitl(tmp_path: Path, request: pytest.FixtureRequest) -> Iterator[ArduPilotProcess]:
    why = available("ardupilot")
    if why:
        pytest.skip(f"ardupilot: {why}")
    ap = ArduPilotProcess("ardupilot", INSTANCE, tmp_path)
    ap.boot_speedup = 1  # poses are stamped in real time: the autopilot must run in it
    ap.params = dict(EXTNAV, **getattr(request, "param", {}))
    try:
        yield ap
    finally:
        ap.stop()


def _arm(gcs: GroundStation, timeout_s: float) -> int:
    end = time.monotonic() + timeout_s
    result = -1
    while time.monotonic() < end:
        result = gcs.command(400, 1.0)  # MAV_CMD_COMPONENT_ARM_DISARM
        if result == 0:
            return result
        gcs.poll(1.0)
    return result


async def test_arms_and_holds_on_relayed_pose_alone(sitl: ArduPilotProcess) -> None:
    ports = sitl.start(north_m=0.0, east_m=0.0, yaw_rad=0.0, seed=0)
    pose_port = free_udp_port()
    n = INSTANCE
    mocap = MotionCaptureStandIn(f"tcp:127.0.0.1:{5763 + 10 * n}", pose_port)
    gcs = GroundStation(ports.gcs_url, kind="ardupilot")
    cfg = PoseConfig(
        source="udp-json",
        frame="ned",
        udp=UdpJsonConfig(port=pose_port),
        rate_hz=30.0,
        origin_latitude_deg=HOME_LAT,
        origin_longitude_deg=HOME_LON,
        origin_altitude_m=HOME_ALT,
    )
    link_cfg = LinkConfig(url=ports.daemon_url, autopilot="ardupilot", connect_timeout_s=30.0)
    try:
        await asyncio.to_thread(mocap.start)
        for msg_id, hz in ((32, 10.0), (30, 10.0)):  # LOCAL_POSITION_NED, ATTITUDE
            await asyncio.to_thread(gcs.request_interval, msg_id, hz)
        async with open_link(link_cfg, clock=time.monotonic) as link:
            relay = PoseRelay(cfg, link=link, clock=time.monotonic)
            task = asyncio.create_task(relay.run())
            t0 = time.monotonic()
            while not link.global_position_known:
                assert time.monotonic() - t0 < 30.0, "the EKF origin never took"
                await asyncio.sleep(0.2)
            assert relay.origin_sends >= 1
            assert await asyncio.to_thread(gcs.set_mode, "GUIDED") == 0
            assert await asyncio.to_thread(_arm, gcs, 60.0) == 0, gcs.statustexts[-5:]
            assert await asyncio.to_thread(gcs.takeoff, 1.5) == 0
            await asyncio.to_thread(gcs.wait, "1.4 m up", lambda: mocap.truth.down_m < -1.4, 20.0)
            await asyncio.to_thread(gcs.poll, 2.0)  # settle
            start = (mocap.truth.north_m, mocap.truth.east_m)
            sent0, t_hold, faults0 = relay.sent, time.monotonic(), relay.faults
            worst_drift = worst_error = 0.0
            for _ in range(16):  # 8 s holding
                await asyncio.to_thread(gcs.poll, 0.5)
                t, p = mocap.truth, gcs.pose
                worst_drift = max(worst_drift, math.dist(start, (t.north_m, t.east_m)))
                worst_error = max(
                    worst_error,
                    math.dist((t.north_m, t.east_m, t.down_m), (p.north_m, p.east_m, p.down_m)),
                )
                assert -1.7 < t.down_m < -1.3
            rate = (relay.sent - sent0) / (time.monotonic() - t_hold)
            assert not task.done()
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)
    finally:
        mocap.stop()
        gcs.close()
    assert worst_drift < 0.3, worst_drift  # it holds where it took off
    assert worst_error < 0.15, worst_error  # its EKF is on the relayed (true) pose
    assert 20.0 <= rate <= 31.0, rate
    assert relay.faults == faults0  # no gap in the poses while it flew


@pytest.mark.parametrize("sitl", [{"EK3_SRC1_VELXY": 3, "EK3_SRC1_VELZ": 3}], indirect=True)
async def test_velocity_sources_left_at_gps_refuse_to_arm(sitl: ArduPilotProcess) -> None:
    ports = sitl.start(north_m=0.0, east_m=0.0, yaw_rad=0.0, seed=0)
    pose_port = free_udp_port()
    mocap = MotionCaptureStandIn(f"tcp:127.0.0.1:{5763 + 10 * INSTANCE}", pose_port)
    gcs = GroundStation(ports.gcs_url, kind="ardupilot")
    cfg = PoseConfig(
        source="udp-json",
        frame="ned",
        udp=UdpJsonConfig(port=pose_port),
        origin_latitude_deg=HOME_LAT,
        origin_longitude_deg=HOME_LON,
    )
    link_cfg = LinkConfig(url=ports.daemon_url, autopilot="ardupilot", connect_timeout_s=30.0)
    try:
        await asyncio.to_thread(mocap.start)
        async with open_link(link_cfg, clock=time.monotonic) as link:
            relay = PoseRelay(cfg, link=link, clock=time.monotonic)
            task = asyncio.create_task(relay.run())
            t0 = time.monotonic()
            while not link.global_position_known:
                assert time.monotonic() - t0 < 30.0, "the EKF origin never took"
                await asyncio.sleep(0.2)
            # In GUIDED arming needs a position, so the source checks apply (STABILIZE arms
            # without them).
            assert await asyncio.to_thread(gcs.set_mode, "GUIDED") == 0
            result = await asyncio.to_thread(_arm, gcs, 30.0)
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)
    finally:
        mocap.stop()
        gcs.close()
    assert result != 0
    assert any("EK3 sources require GPS" in s for s in gcs.statustexts), gcs.statustexts[-5:]
