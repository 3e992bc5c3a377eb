"""PX4 SIH with GPS off, flying on ODOMETRY that the relay feeds it (``PX4_DIR``; skipped with
the reason otherwise).

A motion-capture stand-in reads SIH's true state (HIL_STATE_QUATERNION on SIH's display
port, raised to 50 Hz) and sends it as UDP JSON to the relay, which relays ODOMETRY over the
daemon's link (pymavlink). With the README's EV parameters EKF2 fuses it: the vehicle arms in
Takeoff mode (POSCTL would need RC), climbs to MIS_TAKEOFF_ALT and hovers, its estimate on
the truth.
"""

from __future__ import annotations

import asyncio
import json
import math
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from pymavlink import mavutil

from ofpilot.link import open_link
from ofpilot.link.config import LinkConfig
from ofpilot.pose.config import PoseConfig, UdpJsonConfig
from ofpilot.pose.relay import PoseRelay
from ofpilot.sitl.autopilots import Px4Process, available
from ofpilot.sitl.ground import GroundStation
from tests.link.conftest import free_udp_port

pytestmark = pytest.mark.sitl

INSTANCE = 5  # ports of their own: daemon 14545, SIH display 19415 -> 19455
EV = {"EKF2_EV_CTRL": 11, "EKF2_HGT_REF": 3, "EKF2_GPS_CTRL": 0, "EKF2_MAG_TYPE": 5}
EARTH_RADIUS_M = 6_378_137.0


class SihTruth:
    """HIL_STATE_QUATERNION -> UDP JSON (frame "ned", from where the vehicle started)."""

    def __init__(self, instance: int, pose_port: int) -> None:
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{19410 + instance}")
        self.pose_port = pose_port
        self.north_m = self.east_m = self.down_m = math.nan
        self._origin: tuple[float, float, float] | None = None
        self._stop = threading.Event()
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._thread = threading.Thread(target=self._run, name="sih-truth", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            m = self.conn.recv_match(type="HIL_STATE_QUATERNION", blocking=True, timeout=0.2)
            if m is None:
                continue
            lat, lon, alt = m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3
            if self._origin is None:
                self._origin = (lat, lon, alt)
            lat0, lon0, alt0 = self._origin
            self.north_m = math.radians(lat - lat0) * EARTH_RADIUS_M
            self.east_m = math.radians(lon - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
            self.down_m = alt0 - alt
            w, x, y, z = (float(v) for v in m.attitude_quaternion)
            pose = {
                "t": time.monotonic(),
                "x": self.north_m,
                "y": self.east_m,
                "z": self.down_m,
                "qw": w,
                "qx": x,
                "qy": y,
                "qz": z,
            }
            self._sock.sendto(json.dumps(pose).encode(), ("127.0.0.1", self.pose_port))

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self._sock.close()
        self.conn.close()


@pytest.fixture
def sih(tmp_path: Path) -> Iterator[Px4Process]:
    why = available("px4")
    if why:
        pytest.skip(f"px4: {why}")
    ap = Px4Process("px4", INSTANCE, tmp_path)
    ap.params = dict(EV)
    try:
        yield ap
    finally:
        ap.stop()


def _take_off(gcs: GroundStation) -> int:
    """Takeoff mode first (it may arm without RC or a global position), then arm."""
    assert gcs.takeoff(2.5) == 0
    end = time.monotonic() + 60.0
    result = -1
    while time.monotonic() < end:
        result = gcs.command(400, 1.0)  # MAV_CMD_COMPONENT_ARM_DISARM
        if result == 0:
            return result
        gcs.poll(1.0)
    return result


async def test_takes_off_and_hovers_on_relayed_odometry_alone(sih: Px4Process) -> None:
    ports = sih.start(north_m=0.0, east_m=0.0, yaw_rad=0.0, seed=0)
    # SIH's display link streams the true state at 25 Hz by default.
    raised = sih.shell(
        "mavlink", "stream", "-r", "50", "-s", "HIL_STATE_QUATERNION", "-u", str(19450 + INSTANCE)
    )
    assert raised.returncode == 0, raised.stdout
    pose_port = free_udp_port()
    truth = SihTruth(INSTANCE, pose_port)
    gcs = GroundStation(
        ports.gcs_url,
        kind="px4",
        target_system=ports.system_id,
        accept_port=ports.gcs_accept_port,
    )
    cfg = PoseConfig(source="udp-json", frame="ned", udp=UdpJsonConfig(port=pose_port))
    link_cfg = LinkConfig(
        url=ports.daemon_url, autopilot="px4", backend="pymavlink", connect_timeout_s=30.0
    )
    try:
        truth.start()
        await asyncio.to_thread(gcs.wait, "PX4 heartbeat", lambda: gcs.heartbeat_s > 0, 30.0)
        async with open_link(link_cfg, clock=time.monotonic) as link:
            relay = PoseRelay(cfg, link=link, clock=time.monotonic)
            task = asyncio.create_task(relay.run())
            await asyncio.sleep(5.0)  # EKF2 aligns its heading and position on the poses
            assert await asyncio.to_thread(_take_off, gcs) == 0, gcs.statustexts[-5:]
            await asyncio.to_thread(gcs.wait, "2.2 m up", lambda: truth.down_m < -2.2, 30.0)
            await asyncio.to_thread(gcs.poll, 3.0)  # settle
            start = (truth.north_m, truth.east_m)
            faults0, sent0, t_hover = relay.faults, relay.sent, time.monotonic()
            worst_drift = worst_error = 0.0
            for _ in range(12):  # 6 s hovering
                await asyncio.to_thread(gcs.poll, 0.5)
                p = gcs.pose
                worst_drift = max(worst_drift, math.dist(start, (truth.north_m, truth.east_m)))
                worst_error = max(
                    worst_error,
                    math.dist(
                        (truth.north_m, truth.east_m, truth.down_m),
                        (p.north_m, p.east_m, p.down_m),
                    ),
                )
            rate = (relay.sent - sent0) / (time.monotonic() - t_hover)
            assert not task.done()
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)
    finally:
        truth.stop()
        gcs.close()
    # SIH's own hold wanders ~0.3 m on GPS; on relayed pose a little more.
    assert worst_drift < 1.0, worst_drift
    assert worst_error < 0.5, worst_error  # EKF2 is on the relayed (true) pose
    assert 30.0 <= rate <= 52.0, rate
    assert relay.faults == faults0
