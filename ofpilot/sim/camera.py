"""A camera that renders a simulated world from the autopilot's pose.

Lets the real-time daemon fly the simulator's worlds against the fake autopilot or PX4 SITL
(``camera.source = "sim:l-shape"``): the autopilot's local frame is taken as the world frame.
Frames are paced at ``camera.fps_hz`` on the injected clock and rendered off the event loop.

Which pose (``camera.sim_pose``):

* ``"estimate"`` -- the pose the autopilot reports: each frame is rendered at the newest
  attitude sample (ATTITUDE, ~100 Hz on PX4) and the newest position carried to that
  attitude's time, and stamped with the attitude's own sample time: its "exposure". A frame is
  skipped while the attitude has not moved on since the last one (telemetry stalled): a real
  camera would go on exposing, but nothing would say how it was turned.
* ``"truth"`` -- the simulator's ground truth (``AutopilotLink.ground_truths``: PX4 SIH's
  HIL_STATE_QUATERNION), position and attitude from the same sample, stamped with its arrival
  time. A real camera sees the real world, not the estimator's idea of it: rendered from the
  estimate, every frame carries the estimate's jitter as flow. A frame is skipped while no new
  truth has come since the last one.

Either way the daemon looks the *reported* attitude up at the frame's stamp for derotation, and
guidance flies the reported pose, exactly as with a real camera's capture time. Skipped frames
are counted; frames skipped for ``stall_timeout_s`` are a stall, logged once as
``camera_stall`` (and ``camera_resumed``), as the OpenCV camera logs one: no fresh flow, and
guidance holds.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass

import structlog

from ofpilot.camera.capture import Frame
from ofpilot.config import OfpilotConfig
from ofpilot.link import AutopilotLink
from ofpilot.messages import Attitude, VehicleState
from ofpilot.sim.render import Renderer
from ofpilot.sim.world import load_world

log = structlog.get_logger("ofpilot.camera")


@dataclass(frozen=True, slots=True)
class RenderPose:
    """Where a frame is rendered from (local NED, ZYX Euler angles) and its stamp, s."""

    t_s: float
    north_m: float
    east_m: float
    down_m: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float


class RenderedCamera:
    """Renders ``world`` at the latest pose ``link`` reports (or its ground truth),
    ``camera.fps_hz`` times a second."""

    def __init__(
        self,
        world: str,
        *,
        config: OfpilotConfig,
        link: AutopilotLink,
        clock: Callable[[], float],
        stall_timeout_s: float = 1.0,
    ) -> None:
        cam = config.camera
        self.source = f"sim:{world}"
        self.world = load_world(world)
        self.renderer = Renderer(
            self.world,
            intrinsics=cam.intrinsics(),
            mount_pitch_rad=math.radians(cam.mount_pitch_deg),
        )
        self.link = link
        self.fps_hz = cam.fps_hz
        self.sim_pose = cam.sim_pose
        self.clock = clock
        self.stall_timeout_s = stall_timeout_s
        self.latest: VehicleState | None = None
        self.latest_attitude: Attitude | None = None
        self.latest_truth: VehicleState | None = None
        self.last_pose: RenderPose | None = None
        """The pose the last frame was rendered from."""
        self.skipped = 0
        """Frames not rendered: no pose yet, or the pose had not moved on."""
        self.stalls = 0

    async def _follow(self) -> None:
        async for s in self.link.vehicle_states():
            if s.is_finite():
                self.latest = s

    async def _follow_attitude(self) -> None:
        async for a in self.link.attitudes():
            if a.is_finite():
                self.latest_attitude = a

    async def _follow_truth(self) -> None:
        async for s in self.link.ground_truths():
            if s.is_finite():
                self.latest_truth = s

    def _pose(self) -> RenderPose | None:
        """The pose to render the next frame from (None: none yet)."""
        if self.sim_pose == "truth":
            t = self.latest_truth
            if t is None:
                return None
            return RenderPose(
                t.time_s, t.north_m, t.east_m, t.down_m, t.roll_rad, t.pitch_rad, t.yaw_rad
            )
        s, a = self.latest, self.latest_attitude
        if s is None or a is None:
            return None
        # The position carried to the attitude's time (they come in separate streams).
        lead = min(max(a.time_s - s.time_s, -0.1), 0.1)
        return RenderPose(
            a.time_s,
            s.north_m + s.vn_m_s * lead,
            s.east_m + s.ve_m_s * lead,
            s.down_m + s.vd_m_s * lead,
            a.roll_rad,
            a.pitch_rad,
            a.yaw_rad,
        )

    async def frames(self) -> AsyncIterator[Frame]:
        followers = [
            asyncio.create_task(self._follow(), name="rendered-camera-pose"),
            asyncio.create_task(self._follow_attitude(), name="rendered-camera-attitude"),
        ]
        if self.sim_pose == "truth":
            followers.append(
                asyncio.create_task(self._follow_truth(), name="rendered-camera-truth")
            )
        try:
            period = 1.0 / self.fps_hz
            due = self.clock()
            index = 0
            last_t = -math.inf
            since = self.clock()  # the last frame rendered (or the start)
            stalled = False
            while True:
                await asyncio.sleep(max(0.0, due - self.clock()))
                due = max(due + period, self.clock())
                pose = self._pose()
                if pose is None or pose.t_s <= last_t:
                    self.skipped += 1
                    if not stalled and self.clock() - since >= self.stall_timeout_s:
                        stalled = True
                        self.stalls += 1
                        log.warning(
                            "camera_stall",
                            source=self.source,
                            pose=self.sim_pose,
                            timeout_s=self.stall_timeout_s,
                            reason="no pose yet" if pose is None else "pose not moving on",
                        )
                    continue
                if stalled:
                    stalled = False
                    log.info("camera_resumed", source=self.source, pose=self.sim_pose)
                last_t = pose.t_s
                since = self.clock()
                image = await asyncio.to_thread(
                    self.renderer.render,
                    north_m=pose.north_m,
                    east_m=pose.east_m,
                    down_m=pose.down_m,
                    roll_rad=pose.roll_rad,
                    pitch_rad=pose.pitch_rad,
                    yaw_rad=pose.yaw_rad,
                )
                self.last_pose = pose
                yield Frame(t_s=pose.t_s, image=image, index=index)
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
