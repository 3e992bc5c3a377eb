"""The lockstep loop: render -> flow step -> guidance step -> setpoint -> vehicle, on a fake clock.

One fixed physics step (``sim.physics_hz``, 40 Hz by default) drives everything; the camera /
flow (``camera.fps_hz``, 8 Hz), the setpoint stream (``sim.stream_hz``, 20 Hz) and guidance
(``guidance.rate_hz``, 1 Hz) fire on integer multiples of it, so a flight is a pure function of
(world, seed, config): the same arguments give the same trajectory bit for bit.

Order within a step at time t: the camera renders the true pose at t (with the vehicle's tilt),
the flow step consumes it with the body rates measured over the frame interval and the body
velocity at t (the focus-of-expansion split, ``flow.foe_split``); at a guidance
tick, guidance consumes every flow sample since the previous tick and the true state at t
(the "fused motion capture" of the paper's setup); at a stream tick the latest decision becomes
a setpoint (re-sent, or re-projected from the pose at t); then the vehicle model advances to
t + dt and the distance from the vehicle centre to the nearest colliding surface is measured.

The flight ends on collision (that distance below the world's ``collision_radius_m``), on
reaching the last waypoint (within its acceptance radius, checked every step), or at the time
limit.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Protocol

import numpy as np
from numba import njit

from ofpilot.flow.attitude import mean_body_rates_between
from ofpilot.flow.frames import prepare_frame
from ofpilot.flow.sample import FlowEstimator
from ofpilot.guidance import FlowSideslip, Guidance, project_setpoint
from ofpilot.guidance.aggregate import HoldReason
from ofpilot.messages import (
    BodyRates,
    BodyVelocity,
    Command,
    FlowSample,
    GuidanceOutput,
    Hold,
    Setpoint,
    VehicleState,
)
from ofpilot.sim.config import SimConfig
from ofpilot.sim.metrics import u_turn_count, yaw_rate_sign_changes_per_min
from ofpilot.sim.render import Renderer, rotation_ned_from_body
from ofpilot.sim.vehicle import (
    PX4_SIH_NOISE,
    PX4_SIH_VEHICLE,
    HoverNoise,
    NoiseSample,
    TruthState,
    step,
)
from ofpilot.sim.world import StartPose, World
from ofpilot.velocity import PositionVelocity


class Status(StrEnum):
    """How a flight ended."""

    GOAL = "goal"
    COLLISION = "collision"
    TIMEOUT = "timeout"


class RecorderLike(Protocol):
    """The part of ``ofpilot.record.Recorder`` the loop writes to."""

    def frame(self, t_s: float, image: np.ndarray) -> bool: ...
    def prepared_frame(
        self,
        t_s: float,
        gray: np.ndarray,
        *,
        body_rates: BodyRates | None = None,
        body_velocity: BodyVelocity | None = None,
    ) -> None: ...
    def flow_sample(
        self, sample: FlowSample, field: tuple[np.ndarray, np.ndarray] | None = None
    ) -> None: ...
    def guidance(
        self,
        output: GuidanceOutput,
        *,
        samples: list[FlowSample] | None = None,
        vehicle: VehicleState | None = None,
    ) -> None: ...
    def telemetry(self, state: VehicleState) -> None: ...
    def setpoint(self, sp: Setpoint) -> None: ...
    def event(self, t_s: float, name: str, **fields: Any) -> None: ...


@dataclass(frozen=True, slots=True)
class GuidanceTick:
    """One guidance tick as the run keeps it (the full terms go to the log)."""

    time_s: float
    held: bool
    reason: str
    yaw_rate_cmd_rad_s: float
    climb_rate_cmd_m_s: float
    eta_sum_1_s: float
    sigma_rl: float
    sigma_eta: float
    sigma_wp: float


@dataclass(frozen=True)
class RunResult:
    """The outcome of one flight.

    ``trajectory`` is (T, 7) float64 at stream rate: time s, north m, east m, down m, yaw rad,
    distance to the nearest obstacle m, speed m/s.
    """

    world: str
    seed: int
    status: Status
    flight_time_s: float
    min_distance_m: float
    collision_radius_m: float
    start: StartPose
    trajectory: np.ndarray
    ticks: tuple[GuidanceTick, ...]
    u_turns: int
    yaw_rate_sign_changes_per_min: float
    path_length_m: float
    wall_time_s: float
    frames: int
    hold_ticks: int = 0
    hold_reasons: dict[str, int] = field(default_factory=dict)

    @property
    def collided(self) -> bool:
        return self.status is Status.COLLISION

    @property
    def goal_reached(self) -> bool:
        return self.status is Status.GOAL

    @property
    def real_time_factor(self) -> float:
        """Simulated seconds per wall-clock second."""
        return self.flight_time_s / self.wall_time_s if self.wall_time_s > 0 else math.inf

    def summary(self) -> str:
        """The one-line result ``ofpilot sim run`` prints."""
        return (
            f"{self.world} seed {self.seed}: {self.status.value} after {self.flight_time_s:.1f} s"
            f", min distance {self.min_distance_m:.2f} m (collision below "
            f"{self.collision_radius_m:.3f} m), path {self.path_length_m:.1f} m, "
            f"{self.u_turns} U-turns, yaw-rate sign changes "
            f"{self.yaw_rate_sign_changes_per_min:.1f}/min, "
            + times_real_time(self.real_time_factor)
        )


def times_real_time(factor: float) -> str:
    """``12x real time``, ``2.5x``, ``0.38x``: two significant figures below 10 (a flight slower
    than real time once printed "0x real time"); no figure when the wall time was too short."""
    if not math.isfinite(factor):
        return "too fast to time"
    if factor >= 10:
        return f"{factor:.0f}x real time"
    return f"{factor:.2g}x real time"


def _observed(state: TruthState, noise: NoiseSample) -> TruthState:
    """The state as the autopilot reports it and the camera sees it: the attitude jitter
    added (the position wander is already in ``state``: the vehicle tracks a wandering
    target)."""
    return state if noise.is_zero() else noise.on_attitude(state)


def _every(base_hz: float, hz: float) -> int:
    return max(1, round(base_hz / hz))


def run_flight(
    world: World,
    *,
    seed: int,
    config: SimConfig,
    start: StartPose | None = None,
    time_limit_s: float | None = None,
    recorder: RecorderLike | None = None,
    on_tick: Callable[[GuidanceTick], None] | None = None,
) -> RunResult:
    """Fly once in ``world``.

    Parameters
    ----------
    world
        The world (obstacles, start distribution, waypoints, collision radius).
    seed
        Seeds the start pose (from the world's distribution) and the sensor noise.
    config
        The simulator configuration.
    start
        A fixed start pose instead of a draw from the world's distribution.
    time_limit_s
        Overrides ``config.sim.time_limit_s`` and the world's limit, s.
    recorder
        When given, every frame, flow sample, guidance tick, telemetry and setpoint is logged.
    on_tick
        Called after every guidance tick (progress display, tests).
    """
    wall0 = time.perf_counter()
    cfg = config
    rng_start = np.random.default_rng([seed, 0])
    rng_noise = np.random.default_rng([seed, 1])
    rng_gyro = np.random.default_rng([seed, 2])  # its own stream: the images stay the same
    pose = start if start is not None else world.sample_start(rng_start)
    limit = time_limit_s or cfg.sim.time_limit_s or world.time_limit_s
    vparams = PX4_SIH_VEHICLE if cfg.sim.autopilot == "px4-sih" else cfg.sim.vehicle.params()
    # PX4 SIH's hold wanders ~0.3 m and its attitude jitters (the recordings): the same seeded
    # process as the fake autopilot's, added to the target the vehicle tracks and to the
    # attitude the camera sees and reports.
    hover = (
        HoverNoise(PX4_SIH_NOISE, seed=seed + 1, wander_from_rest=True)
        if cfg.sim.autopilot == "px4-sih"
        else None
    )
    noise = NoiseSample()
    source = cfg.sim.velocity_source
    if source == "auto":
        source = "position" if cfg.sim.autopilot == "px4-sih" else "autopilot"
    position_velocity = PositionVelocity(0.3) if source == "position" else None

    intrinsics = cfg.intrinsics()
    mount_pitch = math.radians(cfg.camera.mount_pitch_deg)
    renderer = Renderer(world, intrinsics=intrinsics, mount_pitch_rad=mount_pitch)
    estimator = FlowEstimator(cfg.flow, intrinsics, mount_pitch_rad=mount_pitch)
    guidance = Guidance(cfg.guidance, world.waypoints, origin_down_m=0.0)
    goal = world.waypoints[-1]
    last_index = len(world.waypoints) - 1

    base_hz = cfg.sim.physics_hz
    dt = 1.0 / base_hz
    n_flow = _every(base_hz, cfg.camera.fps_hz)
    n_stream = _every(base_hz, cfg.sim.stream_hz)
    n_guid = _every(base_hz, cfg.guidance.rate_hz)
    lookahead = cfg.sim.reproject_lookahead_s or cfg.guidance.period_s
    cruise = cfg.guidance.cruise_speed_m_s
    n_steps = math.ceil(limit * base_hz)

    state = TruthState(0.0, pose.north_m, pose.east_m, pose.down_m, yaw_rad=pose.yaw_rad)
    setpoint: Setpoint = state.hold_setpoint()
    hold_sp: Setpoint | None = setpoint
    command: Command | None = None
    pending: list[FlowSample] = []
    latency = cfg.sim.command_latency_s
    decided: deque[tuple[float, GuidanceOutput]] = deque()
    """Decisions on their way to the autopilot: (when they reach it, s; the decision)."""
    sideslip = FlowSideslip()
    prev_rot: np.ndarray | None = None
    prev_frame_t = 0.0
    ticks: list[GuidanceTick] = []
    hold_reasons: dict[str, int] = {}
    traj: list[tuple[float, ...]] = []
    frames = 0
    distance = world.distance_m(state.north_m, state.east_m, state.down_m)
    min_distance = distance
    status = Status.TIMEOUT
    if recorder is not None:
        recorder.event(
            0.0,
            "sim.start",
            world=world.name,
            seed=seed,
            north_m=pose.north_m,
            east_m=pose.east_m,
            down_m=pose.down_m,
            yaw_rad=pose.yaw_rad,
        )

    k = 0
    next_tick = n_guid  # guidance ticks every n_guid steps, from an onset tick on too
    for k in range(n_steps + 1):
        t = k * dt
        seen = _observed(state, noise)
        vs = noise.reported(seen)
        if position_velocity is not None:
            vs = position_velocity.update(vs)
        if distance < world.collision_radius_m:
            status = Status.COLLISION
            break
        if (
            guidance.active_waypoint_index in (last_index, -1)
            and math.dist(
                (state.north_m, state.east_m, state.down_m),
                (goal.north_m, goal.east_m, goal.down_m),
            )
            <= goal.acceptance_radius_m
        ):
            status = Status.GOAL
            break
        if k == n_steps:
            break

        if k % n_flow == 0:
            image = renderer.render(
                north_m=seen.north_m,
                east_m=seen.east_m,
                down_m=seen.down_m,
                roll_rad=seen.roll_rad,
                pitch_rad=seen.pitch_rad,
                yaw_rad=seen.yaw_rad,
            )
            image = _sensor(image, rng_noise, cfg.sim.noise_sd, cfg.sim.brightness_sd)
            frames += 1
            rot = rotation_ned_from_body(
                roll_rad=seen.roll_rad, pitch_rad=seen.pitch_rad, yaw_rad=seen.yaw_rad
            )
            rates = (
                mean_body_rates_between(prev_rot, rot, t - prev_frame_t)
                if prev_rot is not None
                else None
            )
            if rates is not None and cfg.sim.gyro_noise_sd_rad_s > 0:
                n = rng_gyro.normal(0.0, cfg.sim.gyro_noise_sd_rad_s, 3)
                rates = BodyRates(
                    rates.roll_rate_rad_s + float(n[0]),
                    rates.pitch_rate_rad_s + float(n[1]),
                    rates.yaw_rate_rad_s + float(n[2]),
                )
            prev_rot, prev_frame_t = rot, t
            velocity = vs.body_velocity
            prepared = prepare_frame(image, config=cfg.flow)
            sample = estimator.update(prepared, t_s=t, body_rates=rates, body_velocity=velocity)
            if recorder is not None:
                recorder.frame(t, image)
                recorder.prepared_frame(t, prepared, body_rates=rates, body_velocity=velocity)
                if sample is not None:
                    recorder.flow_sample(sample, estimator.last_field)  # + the arrows overlay
            if sample is not None:
                pending.append(sample)
                sideslip.add(sample)

        onset = k % n_flow == 0 and guidance.onset(t_s=t, samples=pending)
        if k == next_tick or onset:
            if onset:
                pending = guidance.onset_window(pending)
            next_tick = k + n_guid
            out = guidance.step(t_s=t, samples=pending, vehicle=vs)
            if recorder is not None:
                recorder.guidance(out, samples=list(pending), vehicle=vs)
            pending = []
            tick = _tick(out)
            ticks.append(tick)
            if on_tick is not None:
                on_tick(tick)
            if isinstance(out, Hold):
                hold_reasons[out.reason] = hold_reasons.get(out.reason, 0) + 1
                if out.reason == HoldReason.GOAL_REACHED:
                    status = Status.GOAL
                    break
            decided.append((t + latency, out))
        # A decision reaches the autopilot ``latency`` after its tick (the daemon's pipeline);
        # until then the previous one is flown.
        while decided and decided[0][0] <= t + 1e-9:
            _, out = decided.popleft()
            if isinstance(out, Hold):
                command = None
                if hold_sp is None:
                    hold_sp = state.hold_setpoint()
            else:
                command = out
                hold_sp = None
                setpoint = out.setpoint

        if k % n_stream == 0:
            if command is None:
                assert hold_sp is not None
                setpoint = Setpoint(
                    t, hold_sp.north_m, hold_sp.east_m, hold_sp.down_m, hold_sp.yaw_rad, "hold"
                )
            elif cfg.sim.reproject_setpoints:
                # Every slot, the decision's own included, as the daemon's streamer sends it.
                setpoint = project_setpoint(
                    command,
                    vs,
                    t_s=t,
                    lookahead_s=lookahead,
                    cruise_speed_m_s=command.terms.get("speed_cmd_m_s", cruise),
                    sideslip_rad=sideslip.for_command(command, t),
                )
            if recorder is not None:
                recorder.telemetry(vs)
                recorder.setpoint(setpoint)
            traj.append(
                (
                    t,
                    state.north_m,
                    state.east_m,
                    state.down_m,
                    state.yaw_rad,
                    distance,
                    math.hypot(state.vn_m_s, state.ve_m_s),
                )
            )

        if hover is not None:
            noise = hover.step(dt)
            target = noise.held_target(setpoint, state.yaw_rad)
        else:
            target = setpoint
        v_err = noise.velocity_error_ned(state.yaw_rad) if hover is not None else (0.0, 0.0)
        state = step(state, target, dt, vparams, velocity_error=v_err)
        distance = world.distance_m(state.north_m, state.east_m, state.down_m)
        min_distance = min(min_distance, distance)

    flight_time = k * dt
    traj.append(
        (
            flight_time,
            state.north_m,
            state.east_m,
            state.down_m,
            state.yaw_rad,
            distance,
            math.hypot(state.vn_m_s, state.ve_m_s),
        )
    )
    trajectory = np.array(traj, dtype=np.float64)
    if recorder is not None:
        recorder.event(
            flight_time, f"sim.{status.value}", min_distance_m=min_distance, distance_m=distance
        )
    path = float(np.sum(np.linalg.norm(np.diff(trajectory[:, 1:4], axis=0), axis=1)))
    cmds = [tk.yaw_rate_cmd_rad_s for tk in ticks if not tk.held]
    return RunResult(
        world=world.name,
        seed=seed,
        status=status,
        flight_time_s=flight_time,
        min_distance_m=min_distance,
        collision_radius_m=world.collision_radius_m,
        start=pose,
        trajectory=trajectory,
        ticks=tuple(ticks),
        u_turns=u_turn_count(trajectory[:, 0], trajectory[:, 4]),
        yaw_rate_sign_changes_per_min=yaw_rate_sign_changes_per_min(cmds, flight_time),
        path_length_m=path,
        wall_time_s=time.perf_counter() - wall0,
        frames=frames,
        hold_ticks=sum(hold_reasons.values()),
        hold_reasons=hold_reasons,
    )


def _sensor(
    image: np.ndarray, rng: np.random.Generator, noise_sd: float, brightness_sd: float
) -> np.ndarray:
    """Sensor effects: a per-frame brightness gain and per-pixel Gaussian noise (uint8 out).

    The noise is ``rng.normal(0, noise_sd, image.shape)``: the same standard normals, drawn
    pixel by pixel in the compiled pass (numba's generator is NumPy's, ziggurat and state,
    at a third of the time of NumPy's array draw).
    """
    if noise_sd <= 0 and brightness_sd <= 0:
        return image
    gain = 1.0 + (rng.normal(0.0, brightness_sd) if brightness_sd > 0 else 0.0)
    return _gain_noise_u8(image, np.float32(gain), rng, float(noise_sd), noise_sd > 0)


@njit(cache=True)
def _gain_noise_u8(
    image: np.ndarray, gain: np.float32, rng: np.random.Generator, noise_sd: float, add_noise: bool
) -> np.ndarray:  # pragma: no cover - compiled
    """clip(image * gain + noise_sd * draws + 0.5, 0, 255) as uint8, ``draws`` standard normals
    from ``rng`` in C order, in float32 as the NumPy passes ``image.astype(float32) * gain``,
    ``+= (0 + noise_sd * draws).astype(float32)``, ``np.clip(out + 0.5, 0, 255).astype(uint8)``
    make it (the same pixels to the bit: adding the 0 changes no product but a -0, which adds
    the same), in one pass."""
    h, w = image.shape
    out = np.empty((h, w), np.uint8)
    half = np.float32(0.5)
    for i in range(h):
        for j in range(w):
            x = np.float32(image[i, j]) * gain
            if add_noise:
                x = x + np.float32(noise_sd * rng.standard_normal())
            x = x + half
            if x < 0.0:
                x = np.float32(0.0)
            elif x > 255.0:
                x = np.float32(255.0)
            out[i, j] = np.uint8(x)
    return out


def _tick(out: GuidanceOutput) -> GuidanceTick:
    t = out.terms
    if isinstance(out, Command):
        return GuidanceTick(
            out.time_s,
            False,
            "",
            out.yaw_rate_rad_s,
            out.climb_rate_m_s,
            t.get("eta_sum_1_s", math.nan),
            t.get("sigma_rl", math.nan),
            t.get("sigma_eta", math.nan),
            t.get("sigma_wp", math.nan),
        )
    return GuidanceTick(
        out.time_s,
        True,
        out.reason,
        0.0,
        0.0,
        t.get("eta_sum_1_s", math.nan),
        math.nan,
        math.nan,
        math.nan,
    )
