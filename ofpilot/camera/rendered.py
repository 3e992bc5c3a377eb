"""A camera that renders a simulated world from the pose the autopilot reports.

Lets the real-time daemon fly the simulator's worlds against the fake autopilot or PX4 SITL
(``camera.source = "sim:l-shape"``): the autopilot's local frame is taken as the world frame.
Frames are paced at ``camera.fps_hz`` on the injected clock and rendered off the event loop.

Each frame is rendered at the newest attitude sample (ATTITUDE, ~100 Hz on PX4) and the newest
position, and stamped with that attitude's own sample time: its "exposure". The daemon looks the
attitude up at that time for derotation, exactly as it does for a real camera's capture time.
A frame is skipped while the attitude has not moved on since the last one (telemetry stalled):
a real camera would go on exposing, but nothing would say how it was turned.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import AsyncIterator, Callable

import structlog

from ofpilot.camera.capture import Frame
from ofpilot.config import OfpilotConfig
from ofpilot.link import AutopilotLink
from ofpilot.messages import Attitude, VehicleState
from ofpilot.sim.render import Renderer
from ofpilot.sim.world import load_world

log = structlog.get_logger("ofpilot.camera")


class RenderedCamera:
    """Renders ``world`` at the latest pose ``link`` reports, ``camera.fps_hz`` times a second."""

    def __init__(
        self,
        world: str,
        *,
        config: OfpilotConfig,
        link: AutopilotLink,
        clock: Callable[[], float],
    ) -> None:
        cam = config.camera
        self.world = load_world(world)
        self.renderer = Renderer(
            self.world,
            intrinsics=cam.intrinsics(),
            mount_pitch_rad=math.radians(cam.mount_pitch_deg),
        )
        self.link = link
        self.fps_hz = cam.fps_hz
        self.clock = clock
        self.latest: VehicleState | None = None
        self.latest_attitude: Attitude | None = None
        self.skipped = 0
        """Frames not rendered: no pose yet, or the attitude had not moved on."""

    async def _follow(self) -> None:
        async for s in self.link.vehicle_states():
            if s.is_finite():
                self.latest = s

    async def _follow_attitude(self) -> None:
        async for a in self.link.attitudes():
            if a.is_finite():
                self.latest_attitude = a

    async def frames(self) -> AsyncIterator[Frame]:
        followers = [
            asyncio.create_task(self._follow(), name="rendered-camera-pose"),
            asyncio.create_task(self._follow_attitude(), name="rendered-camera-attitude"),
        ]
        try:
            period = 1.0 / self.fps_hz
            due = self.clock()
            index = 0
            last_t = -math.inf
            while True:
                await asyncio.sleep(max(0.0, due - self.clock()))
                due = max(due + period, self.clock())
                s, a = self.latest, self.latest_attitude
                if s is None or a is None or a.time_s <= last_t:
                    self.skipped += 1
                    continue
                last_t = a.time_s
                # The position carried to the attitude's time (they come in separate streams).
                lead = min(max(a.time_s - s.time_s, -0.1), 0.1)
                image = await asyncio.to_thread(
                    self.renderer.render,
                    north_m=s.north_m + s.vn_m_s * lead,
                    east_m=s.east_m + s.ve_m_s * lead,
                    down_m=s.down_m + s.vd_m_s * lead,
                    roll_rad=a.roll_rad,
                    pitch_rad=a.pitch_rad,
                    yaw_rad=a.yaw_rad,
                )
                yield Frame(t_s=a.time_s, image=image, index=index)
                index += 1
        finally:
            for f in followers:
                f.cancel()
            for f in followers:
                try:
                    await f
                except asyncio.CancelledError:
                    # Ours, from the cancel above; re-raise only if we are being cancelled too.
                    task = asyncio.current_task()
                    if task is not None and task.cancelling():
                        raise
