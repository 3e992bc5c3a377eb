"""From commanded rates to a position + yaw setpoint (eqs 30-31), and its re-projection at the
current pose between guidance ticks."""

from __future__ import annotations

import math
from collections import deque

from ofpilot.guidance.law import wrap_angle_rad
from ofpilot.messages import Command, FlowSample, Setpoint, VehicleState


def guidance_setpoint(
    *,
    vehicle: VehicleState,
    yaw_rate_rad_s: float,
    climb_rate_m_s: float,
    t_s: float,
    period_s: float,
    cruise_speed_m_s: float,
    anchor: Setpoint | None = None,
    heading_from_rad: float | None = None,
) -> Setpoint:
    """Eqs 30-31: the setpoint one guidance period ahead of the current pose.

    ψ_d = ψ_c + ψ̇_d·dt (eq 31); P_d = P_c + r_c·dt·[cos ψ_d, sin ψ_d] horizontally with r_c the
    cruise speed (eq 30, north = cos, east = sin for yaw clockwise from north); the height
    rises by climb·dt, so ``down_m`` falls by it. ``dt`` is ``period_s``.

    ``anchor`` (``guidance.setpoint_anchor = "path"``): start P_d from this point (the previous
    setpoint) instead of P_c; the heading still turns from the measured ψ_c unless
    ``heading_from_rad`` (``guidance.heading_leash_rad``: the previous decided heading) is given.
    """
    start_yaw = vehicle.yaw_rad if heading_from_rad is None else heading_from_rad
    heading = start_yaw + yaw_rate_rad_s * period_s
    step_m = cruise_speed_m_s * period_s
    start = anchor if anchor is not None else vehicle
    return Setpoint(
        time_s=t_s,
        north_m=start.north_m + step_m * math.cos(heading),
        east_m=start.east_m + step_m * math.sin(heading),
        down_m=start.down_m - climb_rate_m_s * period_s,
        yaw_rad=wrap_angle_rad(heading),
        kind="guidance",
    )


def path_anchor(
    previous: Setpoint | None, vehicle: VehicleState, *, leash_m: float
) -> Setpoint | None:
    """The previous setpoint as the start of the next one, while the vehicle is within
    ``leash_m`` (3-D) of it; None (start from the pose) otherwise or without one."""
    if previous is None:
        return None
    gap = math.dist(
        (previous.north_m, previous.east_m, previous.down_m),
        (vehicle.north_m, vehicle.east_m, vehicle.down_m),
    )
    return previous if gap <= leash_m else None


def track_anchor(
    previous: Setpoint | None, vehicle: VehicleState, *, pull: float, leash_m: float
) -> Setpoint | None:
    """The pose moved back toward the previous setpoint's track (the line through it along
    its heading) by ``pull`` x the cross-track offset, at the pose's height, while the vehicle
    is within ``leash_m`` (3-D) of that setpoint; None (start from the pose) otherwise."""
    near = path_anchor(previous, vehicle, leash_m=leash_m)
    if near is None:
        return None
    c, s = math.cos(near.yaw_rad), math.sin(near.yaw_rad)
    cross_m = -(vehicle.north_m - near.north_m) * s + (vehicle.east_m - near.east_m) * c
    back_m = pull * cross_m
    return Setpoint(
        near.time_s,
        vehicle.north_m + back_m * s,
        vehicle.east_m - back_m * c,
        vehicle.down_m,
        near.yaw_rad,
        near.kind,
    )


def velocity_lead_m(
    *,
    heading_cos: float,
    heading_sin: float,
    vn_m_s: float,
    ve_m_s: float,
    speed_m_s: float,
    lookahead_s: float,
    cross_gain: float,
    along_gain: float,
    max_m: float = math.inf,
) -> tuple[float, float]:
    """The setpoint lead (north, east), m: ``gain × (v_d − v) × lookahead`` across and along
    the heading (cos, sin), v_d = ``speed_m_s`` along it, v = (vn, ve) measured, m/s; its
    length at most ``max_m``."""
    v_cross = -vn_m_s * heading_sin + ve_m_s * heading_cos
    v_along = vn_m_s * heading_cos + ve_m_s * heading_sin
    across = -cross_gain * v_cross * lookahead_s
    along = along_gain * (speed_m_s - v_along) * lookahead_s
    length = math.hypot(across, along)
    if length > max_m:
        across, along = across * max_m / length, along * max_m / length
    return (
        along * heading_cos - across * heading_sin,
        along * heading_sin + across * heading_cos,
    )


class FlowSideslip:
    """The vehicle's true sideslip as the flow shows it, for the setpoint lead.

    An autopilot's velocity estimate can miss a drift the camera sees (PX4 SIH: 0.17 m/s SD
    sideways, for seconds): the flow's own focus of expansion points where the vehicle truly
    goes. This keeps the ``FlowSample.foe_sideslip_rad`` of the last ``keep_s`` of samples
    and gives the mean of those whose newer frame lies within a window before the time asked,
    or None when there is none (the lead then uses the reported velocity). Pure: the caller
    passes the times, on the samples' clock.
    """

    def __init__(self, keep_s: float = 2.0) -> None:
        if not (math.isfinite(keep_s) and keep_s > 0.0):
            raise ValueError(f"FlowSideslip: keep_s must be positive, got {keep_s!r}")
        self.keep_s = keep_s
        self._samples: deque[tuple[float, float]] = deque()

    def add(self, sample: FlowSample) -> None:
        """Keep a valid sample's sideslip (NaN: the flow pinned no FOE down, nothing kept)."""
        if sample.valid and math.isfinite(sample.foe_sideslip_rad):
            self._samples.append((sample.t_curr_s, sample.foe_sideslip_rad))
            while self._samples[0][0] < sample.t_curr_s - self.keep_s:
                self._samples.popleft()

    def at(self, t_s: float, *, window_s: float) -> float | None:
        """The mean sideslip of the samples whose newer frame is in [t_s - window_s, t_s],
        rad; None without one."""
        recent = [b for t, b in self._samples if t_s - window_s <= t <= t_s]
        return sum(recent) / len(recent) if recent else None

    def for_command(self, command: Command, t_s: float) -> float | None:
        """``at`` over the command's ``lead_flow_window_s``, or None where its lead does not
        take the flow's sideslip (term ``lead_flow_sideslip`` off)."""
        if command.terms.get("lead_flow_sideslip", 0.0) <= 0.0:
            return None
        return self.at(t_s, window_s=command.terms.get("lead_flow_window_s", 0.5))


def sideslip_velocity_ned(vehicle: VehicleState, sideslip_rad: float) -> tuple[float, float]:
    """The horizontal velocity (north, east), m/s: the reported speed along the vehicle's
    heading, and across it that speed x tan(``sideslip_rad``) -- where the flow says the
    vehicle goes -- instead of the reported sideways velocity."""
    c, s = math.cos(vehicle.yaw_rad), math.sin(vehicle.yaw_rad)
    forward = vehicle.vn_m_s * c + vehicle.ve_m_s * s
    right = forward * math.tan(sideslip_rad)
    return forward * c - right * s, forward * s + right * c


def project_setpoint(
    command: Command,
    vehicle: VehicleState,
    *,
    t_s: float,
    lookahead_s: float,
    cruise_speed_m_s: float,
    sideslip_rad: float | None = None,
) -> Setpoint:
    """Re-anchor a guidance command's setpoint at the current pose, for the streamer.

    Between guidance ticks the streamer may re-send the last command's setpoint unchanged, or
    re-project it from the pose telemetry reports now (docs/design.md §2). Re-projection keeps the
    tick's decision and invents none:

    * heading: the decided heading ψ_d (``command.setpoint.yaw_rad``), unchanged;
    * horizontal: ``cruise_speed_m_s · lookahead_s`` metres ahead of the current position
      along ψ_d, so the vehicle keeps a steady speed instead of stopping at the tick's point;
    * vertical: the current height plus ``command.climb_rate_m_s · lookahead_s``, but never
      past the tick's decided height (``command.setpoint.down_m``, already inside the altitude
      band) in the direction of the climb; with a zero climb rate the decided height itself;
      with the command's term ``vertical_track_hold`` (``guidance.vertical_track_hold``) always
      the decided height, so the setpoint does not follow the estimate's height noise;
    * track (``guidance.track_hold``, carried in the command's term ``track_hold``; 0 = off):
      the point stays on the tick's track -- the line through the tick's setpoint along ψ_d --
      at the vehicle's place along it plus the step, so a sideways drift is a position error
      the autopilot's own position loop takes out; re-anchored at the pose (off), a drift the
      autopilot's velocity estimate does not show (PX4 SIH: 0.2-0.3 m/s for seconds) is never
      corrected;
    * lead (``guidance.lead_cross_gain`` / ``lead_along_gain``, carried in the command's terms
      ``lead_cross_gain`` / ``lead_along_gain``; 0 = none): the horizontal point moves by
      gain × (v_d − v) × lookahead, split across and along ψ_d, with v the measured velocity
      and v_d = cruise along ψ_d. An autopilot whose velocity lags its position setpoint (PX4:
      the velocity integrator holds the drag in the old direction after a turn) is asked for
      more where it lags; the lead vanishes when it flies what was decided. Its length is at
      most ``lead_max_m`` (term; none without it).

    Parameters
    ----------
    command
        The latest guidance command (its setpoint and climb rate are used).
    vehicle
        The current vehicle state (local NED, m; yaw rad).
    t_s
        Stamp of the new setpoint, s.
    lookahead_s
        How far ahead to place the setpoint, s (> 0); the guidance period is the natural value.
    cruise_speed_m_s
        Forward speed r_c, m/s (>= 0).
    sideslip_rad
        The flow's sideslip for this command (``FlowSideslip.for_command``, None where its
        term ``lead_flow_sideslip`` is off): the lead's v is then ``sideslip_velocity_ned``
        (None or NaN: the reported velocity).

    Returns
    -------
    Setpoint
        ``kind="guidance"``, stamped ``t_s``.

    Raises
    ------
    ValueError
        If any number is NaN/inf, ``lookahead_s <= 0`` or ``cruise_speed_m_s < 0`` (the
        streamer falls back to hold-here).
    """
    if not vehicle.is_finite():
        raise ValueError("project_setpoint: vehicle state holds NaN or inf")
    sp = command.setpoint
    for name, value in (
        ("t_s", t_s),
        ("lookahead_s", lookahead_s),
        ("cruise_speed_m_s", cruise_speed_m_s),
        ("command.climb_rate_m_s", command.climb_rate_m_s),
        ("command.setpoint.down_m", sp.down_m),
        ("command.setpoint.yaw_rad", sp.yaw_rad),
    ):
        if not math.isfinite(value):
            raise ValueError(f"project_setpoint: {name} must be finite, got {value!r}")
    if lookahead_s <= 0.0:
        raise ValueError(f"project_setpoint: lookahead_s must be positive, got {lookahead_s!r}")
    if cruise_speed_m_s < 0.0:
        raise ValueError(
            f"project_setpoint: cruise_speed_m_s must be >= 0, got {cruise_speed_m_s!r}"
        )
    step_m = cruise_speed_m_s * lookahead_s
    c, s = math.cos(sp.yaw_rad), math.sin(sp.yaw_rad)
    vn, ve = vehicle.vn_m_s, vehicle.ve_m_s
    if sideslip_rad is not None and math.isfinite(sideslip_rad):
        vn, ve = sideslip_velocity_ned(vehicle, sideslip_rad)
    lead_n, lead_e = velocity_lead_m(
        heading_cos=c,
        heading_sin=s,
        vn_m_s=vn,
        ve_m_s=ve,
        speed_m_s=cruise_speed_m_s,
        lookahead_s=lookahead_s,
        cross_gain=command.terms.get("lead_cross_gain", 0.0),
        along_gain=command.terms.get("lead_along_gain", 0.0),
        max_m=command.terms.get("lead_max_m", math.inf),
    )
    climb = command.climb_rate_m_s
    projected_down = vehicle.down_m - climb * lookahead_s
    if command.terms.get("vertical_track_hold", 0.0) > 0.0:
        down = sp.down_m  # the decided height, whatever the estimate's height does now
    elif climb > 0.0:
        down = max(projected_down, sp.down_m)  # up = smaller down: not above the decided height
    elif climb < 0.0:
        down = min(projected_down, sp.down_m)  # not below the decided height
    else:
        down = sp.down_m
    north_m, east_m = vehicle.north_m, vehicle.east_m
    if command.terms.get("track_hold", 0.0) > 0.0:
        # Onto the track: keep the along-track place, drop the cross-track offset.
        along_m = (north_m - sp.north_m) * c + (east_m - sp.east_m) * s
        north_m, east_m = sp.north_m + along_m * c, sp.east_m + along_m * s
    return Setpoint(
        time_s=t_s,
        north_m=north_m + step_m * c + lead_n,
        east_m=east_m + step_m * s + lead_e,
        down_m=down,
        yaw_rad=sp.yaw_rad,
        kind="guidance",
    )


def reproject_command(
    command: Command,
    vehicle: VehicleState | None,
    *,
    written_at: VehicleState | None,
    t_s: float,
    lookahead_s: float | None,
    cruise_speed_m_s: float | None,
    sideslip_rad: float | None,
) -> Setpoint:
    """``command`` (its setpoint in the vehicle's frame, stamped ``t_s``) re-anchored at the
    current pose ``vehicle`` by ``project_setpoint`` (docs/design.md §2 "re-projecting the
    setpoint"): the decided heading, a point ``cruise × lookahead`` ahead of the current
    position, the height capped at the decided one. Nothing is accumulated from tick to tick,
    so the heading and height cannot drift.

    ``lookahead_s`` None (or 0): the guidance period the command was decided for
    (``terms["period_s"]``); ``cruise_speed_m_s`` None: the speed the tick decided
    (``terms["speed_cmd_m_s"]``), as the simulator re-projects; for a command without it, its
    own lead -- the horizontal distance from ``written_at`` (the pose when the command was
    written) to its point -- over that period (which counts the tick's centring step as
    speed). Without the numbers it needs, or on any non-finite input, the command's setpoint
    unchanged.
    """
    local = command.setpoint
    period = command.terms.get("period_s", math.nan)
    lookahead = lookahead_s or period
    cruise = cruise_speed_m_s
    if cruise is None and math.isfinite(command.terms.get("speed_cmd_m_s", math.nan)):
        cruise = command.terms["speed_cmd_m_s"]
    if cruise is None:
        if written_at is None or not (math.isfinite(period) and period > 0.0):
            return local
        cruise = math.hypot(local.north_m - written_at.north_m, local.east_m - written_at.east_m)
        cruise /= period
    if vehicle is None or not (math.isfinite(lookahead) and lookahead > 0.0):
        return local
    try:
        return project_setpoint(
            command,
            vehicle,
            t_s=t_s,
            lookahead_s=lookahead,
            cruise_speed_m_s=cruise,
            sideslip_rad=sideslip_rad,
        )
    except ValueError:
        return local
