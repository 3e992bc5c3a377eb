"""A camera that renders a simulated world from the pose the autopilot reports.

Lets the real-time daemon fly the simulator's worlds against the fake autopilot or PX4 SITL
(``camera.source = "sim:l-shape"``): the autopilot's local frame is taken as the world frame.
Frames are paced at ``camera.fps_hz`` on the injected clock and rendered off the event loop.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import AsyncIterator, Callable

import structlog

from ofpilot.camera.capture import Frame
from ofpilot.config import OfpilotConfig
from ofpilot.link import AutopilotLink
from ofpilot.messages import VehicleState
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

    async def _follow(self) -> None:
        async for s in self.link.vehicle_states():
            if s.is_finite():
                self.latest = s

    async def frames(self) -> AsyncIterator[Frame]:
        follower = asyncio.create_task(self._follow(), name="rendered-camera-pose")
        try:
            period = 1.0 / self.fps_hz
            due = self.clock()
            index = 0
            while True:
                await asyncio.sleep(max(0.0, due - self.clock()))
                due = max(due + period, self.clock())
                s = self.latest
                if s is None:
                    continue
                t_s = self.clock()
                image = await asyncio.to_thread(
                    self.renderer.render,
                    north_m=s.north_m,
                    east_m=s.east_m,
                    down_m=s.down_m,
                    roll_rad=s.roll_rad,
                    pitch_rad=s.pitch_rad,
                    yaw_rad=s.yaw_rad,
                )
                yield Frame(t_s=t_s, image=image, index=index)
                index += 1
        finally:
            follower.cancel()
            try:
                await follower
            except asyncio.CancelledError:
                # Ours, from the cancel above; re-raise only if we are being cancelled too.
                task = asyncio.current_task()
                if task is not None and task.cancelling():
                    raise
