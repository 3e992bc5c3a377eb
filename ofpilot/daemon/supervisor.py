"""The daemon's one task tree.

camera -> prepare -> flow worker (own process) -> samples since the last tick -> guidance (1 Hz)
-> latest-setpoint cell -> setpoint streamer (>= 10 Hz) -> autopilot, with telemetry from the
autopilot into guidance, the flow's derotation (body rates) and its focus-of-expansion split
(body velocity), and every stage written to the recorder. With a ``[pose]`` source, external
poses (motion capture) are relayed to the autopilot's estimator beside all this; when they
stop the daemon holds (``ofpilot.pose.relay``). With a rendered camera that renders from the
simulator's ground truth (``camera.sim_pose = "truth"``) the link is asked for it and the truth
is recorded too (``/vehicle/truth``); guidance and derotation keep the reported pose.

Shutdown: the trigger is an injected awaitable (``main`` wires SIGTERM/SIGINT to it; tests pass
their own). When it fires, or any task fails, the tree is cancelled downwards: guidance stops,
the streamer's last act is an explicit hold-here target, then the log is finished. An expected
stop returns 0; a real failure (camera gone for good, flow worker crash loop, link refused)
returns 1 after the same ordered shutdown.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Awaitable, Callable, Sequence
from contextlib import AbstractAsyncContextManager
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import structlog

from ofpilot.camera.capture import FrameSource, OpenCVCamera
from ofpilot.camera.lens import undistortion_for
from ofpilot.config import OfpilotConfig, camera_device_problem
from ofpilot.daemon.flow_worker import FlowJob, FlowWorker
from ofpilot.daemon.notify import ServiceNotifier
from ofpilot.daemon.status import Status, format_status
from ofpilot.errors import OfpilotError
from ofpilot.flow.arrows import FlowArrows
from ofpilot.flow.attitude import AttitudeHistory
from ofpilot.flow.frames import prepare_frame
from ofpilot.guidance import Guidance
from ofpilot.link import AutopilotLink, LinkError, SetpointStreamer, open_link
from ofpilot.link.types import LinkHealth
from ofpilot.messages import (
    Attitude,
    BodyRates,
    BodyVelocity,
    CameraIntrinsics,
    Command,
    FlowSample,
    GuidanceOutput,
    Hold,
    RelayedPose,
    Setpoint,
    VehicleState,
    Waypoint,
)
from ofpilot.pose.relay import PoseRelay

log = structlog.get_logger("ofpilot.daemon")

Clock = Callable[[], float]

ATTITUDE_WAIT_S = 0.1
"""How long a frame may wait for the attitude stream to reach its exposure time, s."""

STATUS_PERIOD_S = 1.0
"""How often the status line is redrawn, s."""

BAD_FRAMES_EVENT_PERIOD_S = 5.0
"""Frames from the autopilot that failed to parse are recorded as a ``link.bad_frames`` event
(with the count since the last one) at most this often, s."""

HOLD_LOG_REPEAT_S = 10.0
"""A hold for the same reason within this long, s, of the last one logged is counted, not
logged again (a gate that flickers at the tick rate must not flood the log)."""

SHUTDOWN_GRACE_S = 2.0
"""After ``daemon.shutdown_timeout_s`` the daemon's tree is cancelled and given this long, s,
to end; then the daemon exits all the same (its log closed), naming what it waited for."""


class RecorderLike(Protocol):
    """The recorder methods the daemon writes (``ThreadedRecorder`` in production)."""

    def frame(self, t_s: float, image: Any) -> Any: ...
    def prepared_frame(
        self,
        t_s: float,
        image: Any,
        *,
        body_rates: Any = None,
        body_velocity: Any = None,
        attitude: Any = None,
    ) -> Any: ...
    def flow_sample(self, sample: FlowSample) -> None: ...
    def overlay(self, t_s: float, arrows: FlowArrows) -> None: ...
    def guidance(
        self, output: Any, *, samples: Any = None, vehicle: Any = None, veto: bool = False
    ) -> None: ...
    def telemetry(self, state: VehicleState) -> None: ...
    def truth(self, state: VehicleState) -> None: ...
    def setpoint(self, sp: Any) -> None: ...
    def event(self, t_s: float, name: str, **fields: Any) -> None: ...
    def relayed_pose(self, pose: RelayedPose) -> None: ...
    def intrinsics(self, intrinsics: CameraIntrinsics) -> None: ...
    def metadata(self, name: str, data: Any) -> None: ...
    def waypoints(
        self,
        t_s: float,
        waypoints: Sequence[Waypoint],
        *,
        origin_down_m: float = 0.0,
        frame_origin_ned_m: tuple[float, float, float] | None = None,
    ) -> None: ...
    def close(self) -> None: ...


class StatusDisplay(Protocol):
    """Where the status line goes (``TerminalStatus``); ``show`` must never block."""

    def show(self, text: str) -> None: ...


class _ShutdownRequested(Exception):
    """Raised inside the task group when the shutdown trigger fires."""


def _leaves(group: BaseExceptionGroup[Any]) -> list[BaseException]:
    """The exceptions of ``group`` and of the groups nested in it: a stage with a task group
    of its own (the streamer) fails with a group, and the log must name what failed in it,
    not "unhandled errors in a TaskGroup"."""
    out: list[BaseException] = []
    for e in group.exceptions:
        for leaf in _leaves(e) if isinstance(e, BaseExceptionGroup) else [e]:
            if not any(leaf is seen for seen in out):  # one link fault ends several stages
                out.append(leaf)
    return out


def mission_waypoints(config: OfpilotConfig) -> tuple[Waypoint, ...]:
    """The configured mission in the guidance frame (relative to the engage pose, NED)."""
    return tuple(
        Waypoint(w.north_m, w.east_m, -w.up_m, w.acceptance_radius_m)
        for w in config.daemon.waypoints
    )


@dataclass
class DaemonStats:
    """What the daemon did, for the exit log line and tests."""

    frames: int = 0
    samples: int = 0
    ticks: int = 0
    commands: int = 0
    holds: dict[str, int] = field(default_factory=dict)
    engagements: int = 0
    attitude_missing: int = 0
    """Frames for which the attitude at exposure was unknown (derotation impossible)."""
    attitude_waits: int = 0
    """Frames that waited for the attitude stream to reach their exposure time."""


class Daemon:
    """One flight: wires the stages together; ``run`` owns the task tree."""

    def __init__(
        self,
        config: OfpilotConfig,
        *,
        camera: FrameSource,
        link: AutopilotLink,
        recorder: RecorderLike | None,
        clock: Clock,
        status: StatusDisplay | None = None,
        notifier: ServiceNotifier | None = None,
    ) -> None:
        self.config = config
        self.notifier = notifier
        """The service manager's socket (systemd): watchdog pings from this task tree."""
        self.camera = camera
        self.link = link
        self.recorder = recorder
        self.clock = clock
        self.streamer = SetpointStreamer(
            link,
            config.link,
            clock=clock,
            on_sent=self._record_setpoint,
        )
        self.mission = mission_waypoints(config)
        self.guidance = Guidance(config.guidance, self.mission, origin_down_m=0.0)
        self.stats = DaemonStats()
        self.latest: VehicleState | None = None
        self._samples: list[FlowSample] = []
        self._engage_origin: VehicleState | None = None
        self.attitudes = AttitudeHistory()
        self.status_display = status
        self.health: LinkHealth | None = None
        """The link's latest health report."""
        self.last_output: GuidanceOutput | None = None
        """Guidance's last decision (a veto's hold included) since the last engage."""
        self._hold_logged: dict[str, float] = {}  # hold reason -> when last logged
        self._hold_repeats: dict[str, int] = {}  # hold reason -> holds not logged since
        self.pose_relay: PoseRelay | None = None
        if config.pose.enabled:
            self.pose_relay = PoseRelay(
                config.pose,
                link=link,
                clock=clock,
                recorder=recorder,
                on_fault=self._on_pose_fault,
            )
        self._sample_arrived = asyncio.Event()
        self._attitude_arrived = asyncio.Event()
        self.stopping = asyncio.Event()
        """Set when the shutdown trigger fires; the ordered shutdown has begun."""
        self.undistortion = undistortion_for(config.camera, config.flow)
        self.flow = FlowWorker(
            config.flow,
            config.camera.intrinsics(),
            mount_pitch_rad=math.radians(config.camera.mount_pitch_deg),
            clock=clock,
            on_sample=self._on_sample,
            on_job=self._on_flow_job,
            on_restart=self._on_flow_restart,
            on_arrows=self._on_arrows if recorder is not None else None,
            arrows_step_px=(
                config.record.flow_overlay_step_px if config.record.flow_overlay else None
            ),
            max_restarts=config.daemon.flow_worker_max_restarts,
        )

    # -- stages -------------------------------------------------------------------------

    def _on_sample(self, sample: FlowSample) -> None:
        self.stats.samples += 1
        if self.stats.samples == 1:
            # The flow runs: said once, with how long the worker took (cold start, #9).
            log.info("flow_ready", compute_ms=round(sample.compute_time_s * 1e3, 1))
        self._samples.append(sample)
        self.streamer.flow_sample(sample)
        self._sample_arrived.set()
        if len(self._samples) > 1000:  # guidance not consuming (not engaged): keep it bounded
            del self._samples[:500]
        if self.recorder is not None:
            self.recorder.flow_sample(sample)

    def _record_setpoint(self, sp: Setpoint) -> None:
        """Each setpoint sent, the final hold's included (``SetpointStreamer.on_sent``)."""
        if self.recorder is not None:
            self.recorder.setpoint(sp)

    def _on_arrows(self, sample: FlowSample, arrows: FlowArrows) -> None:
        if self.recorder is not None:
            self.recorder.overlay(sample.t_curr_s, arrows)

    def _on_flow_job(self, prepared: Any, t_s: float, job: FlowJob) -> None:
        if self.recorder is not None:
            self.recorder.prepared_frame(
                t_s,
                prepared,
                body_rates=job.body_rates,
                body_velocity=job.body_velocity,
                attitude=job.attitude,
            )

    def _on_pose_fault(self, active: bool, t_s: float, detail: dict[str, Any]) -> None:
        """The external pose went stale (or came back): the engage machine holds, and stays
        holding after poses return until the operator engages again."""
        self.streamer.fault("pose_stale", active=active)

    def _on_flow_restart(self, t_s: float) -> None:
        if self.recorder is not None:
            self.recorder.event(t_s, "flow.reset", reason="flow worker restarted")

    def _fresh_state(self, t_s: float) -> VehicleState | None:
        s = self.latest
        if (
            s is not None
            and s.is_finite()
            and t_s - s.time_s <= self.config.link.telemetry_timeout_s
        ):
            return s
        return None

    def _rates_at(self, t_s: float) -> BodyRates | None:
        """Body rates for a frame captured at ``t_s``: the latest telemetry's, if fresh. With
        derotation on and no fresh rates the rates are NaN, so the flow marks the sample
        invalid (and guidance holds) instead of silently not derotating."""
        s = self._fresh_state(t_s)
        if s is not None:
            return s.body_rates
        if self.config.flow.derotate:
            return BodyRates(math.nan, math.nan, math.nan)
        return None

    def _velocity_at(self, t_s: float) -> BodyVelocity | None:
        """Body velocity (FRD) for a frame captured at ``t_s``, from the latest telemetry if
        fresh; NaN with ``flow.foe_split`` on and none fresh (the sample is then invalid)."""
        s = self._fresh_state(t_s)
        if s is not None:
            return s.body_velocity
        if self.config.flow.foe_split:
            return BodyVelocity(math.nan, math.nan, math.nan)
        return None

    async def _attitude_at(self, t_s: float) -> Attitude | None:
        """The attitude at a frame's exposure time ``t_s``, from the attitude stream; waits up
        to ``ATTITUDE_WAIT_S`` for the stream to reach ``t_s`` (it arrives after the frame when
        telemetry is late). With derotation off: None. Derotation on and the attitude
        unknown: a NaN attitude, so the sample is invalid and guidance holds -- never a
        derotation by a guess."""
        if not self.config.flow.derotate:
            return None
        deadline = self.clock() + ATTITUDE_WAIT_S
        a = self.attitudes.at(t_s)
        while a is None:
            newest = self.attitudes.newest
            if newest is not None and newest.time_s >= t_s:
                break  # the stream is past t_s and still cannot vouch for it (a gap)
            remaining = deadline - self.clock()
            if remaining <= 0.0:
                break
            self.stats.attitude_waits += 1
            self._attitude_arrived.clear()
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(remaining):
                    await self._attitude_arrived.wait()
            a = self.attitudes.at(t_s)
        if a is None:
            n = self.stats.attitude_missing = self.stats.attitude_missing + 1
            if n in (1, 10, 100) or n % 1000 == 0:
                newest = self.attitudes.newest
                log.warning(
                    "attitude_unknown_at_frame",
                    frames=n,
                    lag_s=None if newest is None else round(t_s - newest.time_s, 3),
                )
            return Attitude(t_s, math.nan, math.nan, math.nan)
        return a

    async def _attitude_stream(self) -> None:
        async for a in self.link.attitudes():
            self.attitudes.add(a)
            self._attitude_arrived.set()

    async def _camera(self) -> None:
        async for frame in self.camera.frames():
            self.stats.frames += 1
            prepared = prepare_frame(
                frame.image, config=self.config.flow, undistortion=self.undistortion
            )
            self.flow.submit(
                prepared,
                t_s=frame.t_s,
                body_rates=self._rates_at(frame.t_s),
                body_velocity=self._velocity_at(frame.t_s),
                attitude=await self._attitude_at(frame.t_s),
            )
            if self.recorder is not None:
                self.recorder.frame(frame.t_s, frame.image)

    async def _telemetry(self) -> None:
        async for state in self.link.vehicle_states():
            self.latest = state
            if self.recorder is not None:
                self.recorder.telemetry(state)

    async def _truth(self) -> None:
        """The simulator's ground truth, when the link brings it, into the log: a flight can
        be judged from it afterwards."""
        async for state in self.link.ground_truths():
            if self.recorder is not None:
                self.recorder.truth(state)

    async def _events(self) -> None:
        async for e in self.streamer.subscribe_events():
            if self.recorder is not None:
                self.recorder.event(e.time_s, f"engage.{e.name}", **e.detail)

    def _start_mission(self, now: float, origin: VehicleState | None) -> None:
        """A fresh engage: the mission starts over relative to this pose, and the derivatives
        forget whatever came before. Said in the log, a re-engage above all: the waypoints
        reached before are flown again, from where the vehicle is now. The flow samples from
        before the engage are dropped, so the first tick holds (``no flow samples``) and the
        first command comes a period after it, while the autopilot settles into its offboard
        mode: deciding on them at once measured worse against PX4 SIH (the ramp, 30 flights:
        53 % against 73 %; docs/realloop.md)."""
        self._engage_origin = origin
        self.stats.engagements += 1
        self.guidance = Guidance(self.config.guidance, self.mission, origin_down_m=0.0)
        self._samples.clear()
        self.last_output = None
        self._hold_logged.clear()
        self._hold_repeats.clear()
        relative = self.config.link.setpoint_frame == "engage" and origin is not None
        frame_origin = (
            (origin.north_m, origin.east_m, origin.down_m)
            if relative and origin is not None
            else None
        )
        n = self.stats.engagements
        fields: dict[str, Any] = {"engagement": n, "waypoints": len(self.mission)}
        if frame_origin is not None:
            fields.update(
                origin_north_m=round(frame_origin[0], 2),
                origin_east_m=round(frame_origin[1], 2),
                origin_up_m=round(-frame_origin[2], 2),
            )
        if n == 1:
            log.info("mission_started", frame="engage pose" if relative else "local", **fields)
        else:
            log.warning(
                "mission_restarted",
                message="re-engaged: the mission starts over at waypoint 1"
                + (", its waypoints relative to the pose at this engage" if relative else "")
                + "; waypoints reached before are flown again",
                **fields,
            )
        if self.recorder is not None:
            self.recorder.event(now, "mission.started" if n == 1 else "mission.restarted", **fields)
            self.recorder.waypoints(
                now, self.mission, origin_down_m=0.0, frame_origin_ned_m=frame_origin
            )

    async def _next_sample(self) -> None:
        """Tick on a fresh sample: wait for the next flow sample, at most one frame period
        (+ 50 ms). A tick at a fixed phase to the camera decided on a sample up to a frame
        old (measured: 120 ms at p50 against the fake); this puts the tick just behind the
        flow, as the lockstep simulator ticks. No sample in time: tick on what there is
        (guidance's own age checks hold on stale samples)."""
        self._sample_arrived.clear()
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(1.0 / self.config.camera.fps_hz + 0.05):
                await self._sample_arrived.wait()

    def _vetoed(self, now: float, state: VehicleState | None) -> str | None:
        """Reasons to hold that guidance cannot see: stale pose, outside the fence (measured
        from the pose at engage, in the autopilot's local frame)."""
        if state is None:
            return "no telemetry"
        if now - state.time_s > self.config.link.telemetry_timeout_s:
            return "telemetry stale"
        o = self._engage_origin
        if (
            o is not None
            and state.is_finite()
            and math.hypot(state.north_m - o.north_m, state.east_m - o.east_m)
            > self.config.daemon.fence_radius_m
        ):
            return "outside fence"
        return None

    def _within_altitude_band(self, now: float, out: GuidanceOutput) -> GuidanceOutput:
        """A command whose setpoint leaves the absolute altitude band (``daemon.altitude_*``,
        local frame) is clamped into it, and the clamp logged."""
        lo, hi = self.config.daemon.altitude_min_m, self.config.daemon.altitude_max_m
        if not isinstance(out, Command) or (lo is None and hi is None):
            return out
        # The setpoint is in the guidance frame: local minus the engage pose unless "local".
        o = self._engage_origin
        offset = o.down_m if o is not None and self.config.link.setpoint_frame == "engage" else 0.0
        up = -(out.setpoint.down_m + offset)
        clamped = min(
            max(up, lo if lo is not None else -math.inf), hi if hi is not None else math.inf
        )
        if clamped == up:
            return out
        if self.recorder is not None:
            self.recorder.event(now, "guidance.altitude_limited", asked_up_m=up, up_m=clamped)
        log.info("altitude_limited", asked_up_m=round(up, 2), up_m=clamped)
        sp = replace(out.setpoint, down_m=-clamped - offset)
        return replace(out, setpoint=sp, terms={**out.terms, "altitude_limited_up_m": clamped})

    async def _guidance(self) -> None:
        period = 1.0 / self.config.guidance.rate_hz
        next_t = self.clock() + period
        while True:
            onset = await self._until(next_t)
            next_t = self.clock() + period if onset else max(next_t + period, self.clock())
            machine = self.streamer.machine
            if not machine.engaged:
                self._samples.clear()
                continue
            if not onset:
                await self._next_sample()
            self._tick(self.clock(), onset=onset)

    async def _until(self, t_s: float) -> bool:
        """Wait until ``t_s``; with ``guidance.onset_tick``, return True early on the flow
        sample that calls for an onset tick (``Guidance.onset``)."""
        if not self.config.guidance.onset_tick:
            await asyncio.sleep(max(0.0, t_s - self.clock()))
            return False
        while (left := t_s - self.clock()) > 0.0:
            self._sample_arrived.clear()
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(left):
                    await self._sample_arrived.wait()
            if self.streamer.machine.engaged and self.guidance.onset(
                t_s=self.clock(), samples=self._samples
            ):
                return True
        return False

    def _tick(self, now: float, *, onset: bool = False) -> None:
        """One guidance tick while engaged: a command or a hold into the setpoint cell (an
        onset tick decides on the samples that called for it)."""
        machine = self.streamer.machine
        if machine.origin is not self._engage_origin:
            self._start_mission(now, machine.origin)
        local = self.latest
        pose = self.streamer.guidance_pose(local) if local is not None else None
        if self.streamer.auto_climbing:  # the auto policy's take-off climb (after its arm)
            self._samples.clear()
            return
        samples, self._samples = self._samples, []
        if onset:
            samples = self.guidance.onset_window(samples)
        self.stats.ticks += 1
        veto = self._vetoed(now, local)
        if veto is not None or pose is None:
            # Held before guidance could see the tick: its derivatives restart afterwards.
            reason = veto or "no telemetry"
            self.stats.holds[reason] = self.stats.holds.get(reason, 0) + 1
            self.guidance.reset()
            hold = Hold(now, reason)
            self._note_decision(now, hold, pose)
            self.streamer.write(hold)
            if self.recorder is not None:
                self.recorder.event(now, "guidance.reset", reason=reason)
                # On /guidance/output with guidance's own holds: the log shows every
                # decision, and replay knows not to step guidance on this one.
                self.recorder.guidance(hold, samples=samples, vehicle=pose, veto=True)
            return
        out = self.guidance.step(t_s=now, samples=samples, vehicle=pose)
        out = self._within_altitude_band(now, out)
        if isinstance(out, Hold):
            self.stats.holds[out.reason] = self.stats.holds.get(out.reason, 0) + 1
        else:
            self.stats.commands += 1
        self._note_decision(now, out, pose)
        self.streamer.write(out)
        if self.recorder is not None:
            self.recorder.guidance(out, samples=samples, vehicle=pose)

    def _note_decision(self, now: float, out: GuidanceOutput, pose: VehicleState | None) -> None:
        """Log the changes of decision: a hold begins (with its reason, whatever decided it:
        guidance or the daemon's own fence and telemetry checks), its reason changes, or
        commands resume. A hold for a reason logged less than ``HOLD_LOG_REPEAT_S`` ago is
        only counted, and the count said with the next one logged."""
        prev, self.last_output = self.last_output, out
        if isinstance(out, Hold):
            reason = str(out.reason)
            if isinstance(prev, Hold) and str(prev.reason) == reason:
                return
            last = self._hold_logged.get(reason)
            if last is not None and now - last < HOLD_LOG_REPEAT_S:
                self._hold_repeats[reason] = self._hold_repeats.get(reason, 0) + 1
                return
            self._hold_logged[reason] = now
            fields: dict[str, Any] = {"reason": reason}
            repeats = self._hold_repeats.pop(reason, 0)
            if repeats:
                fields["not_logged_since"] = repeats
            o, s = self._engage_origin, self.latest
            if reason == "outside fence" and o is not None and s is not None:
                fields["distance_m"] = round(
                    math.hypot(s.north_m - o.north_m, s.east_m - o.east_m), 1
                )
                fields["fence_radius_m"] = self.config.daemon.fence_radius_m
            if reason == "goal reached":
                log.info("goal_reached", waypoints=len(self.mission))
            else:
                log.warning("holding", **fields)
        elif isinstance(prev, Hold):
            log.info("guiding", after_hold=str(prev.reason), held_s=round(now - prev.time_s, 1))

    # -- status --------------------------------------------------------------------------

    async def _link_health(self) -> None:
        recorded, recorded_s = 0, -math.inf
        async for h in self.link.link_healths():
            self.health = h
            new = h.bad_frames - recorded
            if new > 0 and h.time_s - recorded_s >= BAD_FRAMES_EVENT_PERIOD_S:
                if self.recorder is not None:  # into the log: ``log info`` counts the events
                    self.recorder.event(h.time_s, "link.bad_frames", count=new, total=h.bad_frames)
                recorded, recorded_s = h.bad_frames, h.time_s

    def status(self, now: float, *, flow_hz: float) -> Status:
        """What the status line shows, from the daemon's state at ``now``."""
        m = self.streamer.machine
        s, h = self.latest, self.health
        out = self.last_output
        distance = math.nan
        wp = self.guidance.active_waypoint
        if m.engaged and wp is not None and s is not None and s.is_finite():
            p = self.streamer.guidance_pose(s)
            distance = math.dist(
                (p.north_m, p.east_m, p.down_m), (wp.north_m, wp.east_m, wp.down_m)
            )
        return Status(
            state=m.state,
            offboard_mode=self.link.offboard_mode,
            mode=m.mode,
            armed=m.armed,
            hold_reason=str(out.reason) if m.engaged and isinstance(out, Hold) else None,
            faults=tuple(sorted(m.faults)),
            flow_hz=flow_hz,
            link_connected=None if h is None else h.connected,
            heartbeat_age_s=math.inf if h is None else h.heartbeat_age_s + (now - h.time_s),
            telemetry_age_s=math.inf if s is None else max(0.0, now - s.time_s),
            altitude_m=-s.down_m if s is not None and math.isfinite(s.down_m) else math.nan,
            waypoint_index=self.guidance.active_waypoint_index,
            waypoint_count=len(self.mission),
            waypoint_distance_m=distance,
            bad_frames=0 if h is None else h.bad_frames,
        )

    async def _status(self, display: StatusDisplay) -> None:
        """The status line, redrawn every ``STATUS_PERIOD_S``; only hands a string over."""
        last_t, last_samples = self.clock(), self.stats.samples
        while True:
            await asyncio.sleep(STATUS_PERIOD_S)
            now = self.clock()
            dt = now - last_t
            hz = (self.stats.samples - last_samples) / dt if dt > 0 else 0.0
            last_t, last_samples = now, self.stats.samples
            display.show(format_status(self.status(now, flow_hz=hz)))

    # -- the tree -----------------------------------------------------------------------

    async def run(self, shutdown: Awaitable[object]) -> int:
        """Run until ``shutdown`` completes (-> 0) or a stage fails for good (-> 1)."""

        async def trigger() -> None:
            await shutdown
            self.stopping.set()
            if self.notifier is not None:
                self.notifier.stopping()
            raise _ShutdownRequested

        log.info("daemon_started", autopilot=self.link.kind, guides_in=self.link.offboard_mode)
        if self.recorder is not None:
            self.recorder.intrinsics(self.config.camera.intrinsics())
            world = getattr(self.camera, "world", None)
            if world is not None:
                # A rendered world: `log plot` draws it, `sitl` judges against it.
                self.recorder.metadata(
                    "ofpilot.world", {"toml": world.source_text, "name": world.name}
                )
        rc = 0
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(trigger(), name="shutdown-trigger")
                tg.create_task(self.streamer.run(), name="streamer")
                tg.create_task(self.flow.run(), name="flow-worker")
                tg.create_task(self._telemetry(), name="telemetry")
                tg.create_task(self._truth(), name="ground-truth")
                tg.create_task(self._attitude_stream(), name="attitude")
                tg.create_task(self._camera(), name="camera")
                tg.create_task(self._guidance(), name="guidance")
                tg.create_task(self._events(), name="events")
                tg.create_task(self._link_health(), name="link-health")
                if self.status_display is not None:
                    tg.create_task(self._status(self.status_display), name="status-line")
                if self.pose_relay is not None:
                    tg.create_task(self.pose_relay.run(), name="pose-relay")
                if self.notifier is not None:
                    # On this loop: a stalled loop stops the pings, and systemd restarts us.
                    tg.create_task(self.notifier.watchdog_pings(), name="watchdog")
        except* _ShutdownRequested:
            log.info("daemon_stopping", reason="shutdown requested")
        except* OfpilotError as failed:
            # CameraError, FlowWorkerError, LinkError...: a known fault that ends the flight.
            for e in _leaves(failed):
                log.error("daemon_failed", error=str(e), kind=type(e).__name__)
                if self.recorder is not None:
                    self.recorder.event(self.clock(), "fault.daemon", error=str(e))
            rc = 1
        except* Exception as crashed:
            # A bug, not a fault we know: the tree still unwound (the streamer sent its hold).
            for bug in _leaves(crashed):
                log.exception("daemon_crashed", error=repr(bug), exc_info=bug)
            rc = 1
        log.info(
            "daemon_stopped",
            rc=rc,
            frames=self.stats.frames,
            samples=self.stats.samples,
            ticks=self.stats.ticks,
            commands=self.stats.commands,
            holds={str(k): v for k, v in self.stats.holds.items()},
            dropped_frames=self.flow.frames_dropped,
            setpoints=dict(self.streamer.sent_counts),
            bad_frames=None if self.health is None else self.health.bad_frames,
            poses_relayed=self.pose_relay.sent if self.pose_relay is not None else None,
        )
        return rc


async def _bounded(daemon: Daemon, shutdown: Awaitable[object], *, timeout_s: float) -> int:
    """``daemon.run``, with the ordered shutdown that follows the trigger bounded in time. Past
    the bound the tree is cancelled, and given ``SHUTDOWN_GRACE_S`` more: a stage that will not
    end never keeps the log from being closed."""
    task = asyncio.create_task(daemon.run(shutdown), name="daemon")
    stopping = asyncio.create_task(daemon.stopping.wait(), name="daemon-stopping")
    try:
        await asyncio.wait({task, stopping}, return_when=asyncio.FIRST_COMPLETED)
        if not task.done():
            await asyncio.wait({task}, timeout=timeout_s)
        if not task.done():
            log.error("shutdown_timeout", timeout_s=timeout_s, waiting=_waiting_tasks())
            task.cancel()
            await asyncio.wait({task}, timeout=SHUTDOWN_GRACE_S)
            if not task.done():
                log.error("shutdown_stuck", grace_s=SHUTDOWN_GRACE_S, waiting=_waiting_tasks())
            return 1
        return task.result()
    finally:
        for t in (task, stopping):
            if not t.done():
                t.cancel()  # we are being cancelled ourselves: take the tree down with us
        await asyncio.wait({task, stopping}, timeout=SHUTDOWN_GRACE_S)


def _waiting_tasks() -> list[str]:
    """The loop's unfinished tasks, each with the line it waits at: what a shutdown waits for."""
    me = asyncio.current_task()
    out = []
    for t in asyncio.all_tasks():
        if t is me or t.done():
            continue
        frames = t.get_stack()
        where = f"{frames[-1].f_code.co_name}:{frames[-1].f_lineno}" if frames else "?"
        out.append(f"{t.get_name()}@{where}")
    return sorted(out)


def wants_ground_truth(config: OfpilotConfig) -> bool:
    """Whether the camera renders from the simulator's ground truth or it is the relayed pose
    (``pose.source = "autopilot-truth"``): the link must ask for it."""
    cam = config.camera
    if config.pose.source == "autopilot-truth":
        return True
    return cam.source.startswith("sim:") and cam.sim_pose == "truth"


def default_camera(config: OfpilotConfig, link: AutopilotLink, clock: Clock) -> FrameSource:
    """The configured camera: ``sim:WORLD`` renders the world from the reported pose or the
    simulator's ground truth (``camera.sim_pose``)."""
    cam = config.camera
    if cam.source.startswith("sim:"):
        from ofpilot.sim.camera import RenderedCamera

        return RenderedCamera(
            cam.source.removeprefix("sim:"), config=config, link=link, clock=clock
        )
    return OpenCVCamera(
        cam.source,
        width_px=cam.width_px,
        height_px=cam.height_px,
        fps_hz=cam.fps_hz,
        clock=clock,
    )


async def run_daemon(
    config: OfpilotConfig,
    *,
    shutdown: Awaitable[object],
    clock: Clock = time.monotonic,
    camera: FrameSource | None = None,
    link_factory: Callable[[], AbstractAsyncContextManager[AutopilotLink]] | None = None,
    recorder: RecorderLike | None = None,
    status: StatusDisplay | None = None,
    notifier: ServiceNotifier | None = None,
) -> int:
    """Connect, fly until ``shutdown``, hold, close the log. Returns the exit code. With a
    ``notifier`` (systemd), READY once the link is up, watchdog pings while the daemon runs,
    STOPPING when it stops."""
    factory = link_factory or (
        lambda: open_link(config.link, clock=clock, ground_truth=wants_ground_truth(config))
    )
    if camera is None and (problem := camera_device_problem(config.camera.source)) is not None:
        # Before anything connects: a daemon without its camera never commands the vehicle.
        log.error("camera_failed", error=problem)
        if recorder is not None:
            with contextlib.suppress(Exception):
                recorder.event(clock(), "fault.daemon", error=problem)
                recorder.close()
        return 1
    try:
        async with factory() as link:
            cam = camera if camera is not None else default_camera(config, link, clock)
            daemon = Daemon(
                config,
                camera=cam,
                link=link,
                recorder=recorder,
                clock=clock,
                status=status,
                notifier=notifier,
            )
            if notifier is not None:
                notifier.ready(f"link up ({link.kind}); holding until engaged")
            return await _bounded(daemon, shutdown, timeout_s=config.daemon.shutdown_timeout_s)
    except LinkError as e:
        log.error("link_failed", error=str(e), result=e.result, origin=e.origin)
        return 1
    finally:
        if notifier is not None:
            notifier.stopping()
        if recorder is not None:
            with contextlib.suppress(Exception):
                recorder.close()
