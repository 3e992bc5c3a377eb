"""The hybrid guidance law (paper §3, eqs 14-32) as a small state object with one ``step``."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, fields, replace

from ofpilot.guidance.aggregate import AggregateResult, HoldReason, aggregate_samples
from ofpilot.guidance.config import GuidanceConfig
from ofpilot.guidance.derivative import FilteredDerivative
from ofpilot.guidance.law import (
    bearing_rad,
    blend_yaw_rate_rad_s,
    clamp,
    damped_vertical_error_rad_s,
    frontal_avoidance,
    horizontal_balance_rad_s,
    limit_climb_rate_m_s,
    sigmoid_weights,
    turn_direction,
    turning_eta_1_s,
    vertical_asymmetry,
    vertical_balance_m_s,
    waypoint_climb_rate_m_s,
    waypoint_yaw_rate_rad_s,
    wrap_angle_rad,
)
from ofpilot.guidance.setpoint import guidance_setpoint, path_anchor, track_anchor
from ofpilot.messages import (
    Command,
    FlowSample,
    Hold,
    Setpoint,
    VehicleState,
    Waypoint,
    WindowFigures,
)


def _validate_waypoints(waypoints: Sequence[Waypoint]) -> tuple[Waypoint, ...]:
    route = tuple(waypoints)
    for i, wp in enumerate(route):
        if not isinstance(wp, Waypoint):
            raise TypeError(f"waypoints[{i}] must be a Waypoint, got {type(wp).__name__}")
        for name in ("north_m", "east_m", "down_m", "acceptance_radius_m"):
            value = getattr(wp, name)
            if not math.isfinite(value):
                raise ValueError(f"waypoints[{i}].{name} must be finite, got {value!r}")
        if wp.acceptance_radius_m <= 0.0:
            raise ValueError(
                f"waypoints[{i}].acceptance_radius_m must be positive, "
                f"got {wp.acceptance_radius_m!r}"
            )
    return route


def _count_terms(result: AggregateResult) -> dict[str, float]:
    return {
        "n_samples": float(result.n_samples),
        "n_samples_used": float(result.n_used),
        "n_samples_invalid": float(result.n_invalid),
        "n_samples_non_finite": float(result.n_non_finite),
        "n_samples_stale": float(result.n_stale),
        "n_samples_low_quality": float(result.n_low_quality),
    }


def _vertical_bare(flow: WindowFigures, cfg: GuidanceConfig) -> bool:
    """The vertical window is too bare to trust (texture gate): no vertical balance, no
    frontal climb, and its EOF is no signal."""
    return cfg.texture_gate and min(flow.texture_up, flow.texture_down) < cfg.min_texture_fraction


def _vertical_asymmetry(flow: WindowFigures, cfg: GuidanceConfig) -> float:
    """The vertical window's EOF asymmetry; 0 where that window is too bare to trust."""
    if _vertical_bare(flow, cfg):
        return 0.0
    return vertical_asymmetry(eta_up_1_s=flow.eta_up_1_s, eta_down_1_s=flow.eta_down_1_s)


def _turning_eta(flow: WindowFigures, cfg: GuidanceConfig) -> float:
    """The EOF that turns the vehicle (eqs 19, 26 on η_sum less what one vertical half
    explains), 1/s."""
    asym = _vertical_asymmetry(flow, cfg)
    return turning_eta_1_s(eta_sum_1_s=flow.eta_sum_1_s, asymmetry=asym, config=cfg)


class Guidance:
    """The paper's hybrid law: balance, frontal avoidance and waypoint guidance, blended.

    One :meth:`step` per guidance tick takes the flow samples since the previous tick and the
    latest vehicle state and returns a ``Command`` (rates and the eq 30-31 setpoint) or a
    ``Hold(reason)`` (reasons: :class:`~ofpilot.guidance.aggregate.HoldReason`). The object
    keeps only what the law needs between ticks: the derivative histories, the last frontal
    turn direction, the previous tick's time and the active waypoint. Pure: time comes in as
    ``t_s``; nothing here reads a clock or does I/O.

    Parameters
    ----------
    config
        Gains, gates and limits.
    waypoints
        The route in the same local NED frame as the vehicle state (m), visited in order. An
        empty route flies on obstacle avoidance alone (no waypoint terms) and never reaches a
        goal.
    origin_down_m
        ``down_m`` of the origin the altitude band is measured from (the pose at engage), m.

    Raises
    ------
    TypeError, ValueError
        A waypoint that is not a ``Waypoint``, holds NaN/inf or has a non-positive acceptance
        radius; a non-finite origin.
    """

    def __init__(
        self,
        config: GuidanceConfig,
        waypoints: Sequence[Waypoint],
        *,
        origin_down_m: float = 0.0,
    ) -> None:
        if not isinstance(config, GuidanceConfig):
            raise TypeError(f"config must be a GuidanceConfig, got {type(config).__name__}")
        self._config = config
        self._route = _validate_waypoints(waypoints)
        self._origin_down_m = self._checked_origin(origin_down_m)
        self._index = 0
        tau = config.derivative_time_constant_s
        self._d_rl = FilteredDerivative(tau)
        self._d_ud = FilteredDerivative(tau)
        self._d_eta = FilteredDerivative(tau)
        self._d_psi = FilteredDerivative(tau, wrap_angle=True)
        self._d_h = FilteredDerivative(tau)
        self._last_tick_s: float | None = None
        self._direction: int | None = None
        self._frontal_engaged = False
        self._last_setpoint: Setpoint | None = None
        self._ramp_start_s = -math.inf

    @staticmethod
    def _checked_origin(origin_down_m: float) -> float:
        if not math.isfinite(origin_down_m):
            raise ValueError(f"origin_down_m must be finite, got {origin_down_m!r}")
        return float(origin_down_m)

    # --- state --------------------------------------------------------------------------------

    @property
    def config(self) -> GuidanceConfig:
        return self._config

    @property
    def waypoints(self) -> tuple[Waypoint, ...]:
        return self._route

    @property
    def origin_down_m(self) -> float:
        """``down_m`` of the altitude band's origin, m."""
        return self._origin_down_m

    @property
    def active_waypoint(self) -> Waypoint | None:
        """The waypoint being flown to; ``None`` with an empty route or once the goal is reached."""
        return self._route[self._index] if self._index < len(self._route) else None

    @property
    def active_waypoint_index(self) -> int:
        """Index of the active waypoint; -1 when there is none."""
        return self._index if self._index < len(self._route) else -1

    @property
    def goal_reached(self) -> bool:
        """True once the last waypoint of a non-empty route was reached."""
        return bool(self._route) and self._index >= len(self._route)

    def reset(self, *, origin_down_m: float | None = None) -> None:
        """Forget the derivative history and the frontal turn direction.

        The first tick after a reset (as after a ``Hold``) has no derivative term. The route
        position is kept. ``origin_down_m``, when given, moves the altitude band's origin (a
        fresh engage).
        """
        if origin_down_m is not None:
            self._origin_down_m = self._checked_origin(origin_down_m)
        self._forget_history()

    def _forget_history(self) -> None:
        for d in (self._d_rl, self._d_ud, self._d_eta, self._d_psi, self._d_h):
            d.reset()
        self._last_tick_s = None
        self._direction = None
        self._frontal_engaged = False
        self._last_setpoint = None

    def _hold(self, t_s: float, reason: HoldReason, terms: dict[str, float]) -> Hold:
        self._forget_history()
        finite_terms = {k: v for k, v in terms.items() if math.isfinite(v)}
        return Hold(time_s=t_s if math.isfinite(t_s) else 0.0, reason=reason, terms=finite_terms)

    def _advance_route(self, vehicle: VehicleState) -> None:
        switched = False
        while self._index < len(self._route):
            wp = self._route[self._index]
            distance = math.dist(
                (vehicle.north_m, vehicle.east_m, vehicle.down_m),
                (wp.north_m, wp.east_m, wp.down_m),
            )
            if distance > wp.acceptance_radius_m:
                break
            self._index += 1
            switched = True
        if switched:
            # The errors jump to the new waypoint's: no derivative kick from the switch.
            self._d_psi.reset()
            self._d_h.reset()

    def onset(self, *, t_s: float, samples: Sequence[FlowSample]) -> bool:
        """Whether the samples since the previous tick call for a tick now (``onset_tick``):
        each of the newest ``onset_samples`` is usable and turns (its turning EOF reaches
        η_eta,0), the previous tick did not turn, and it was at least
        ``onset_min_interval_s`` ago. Decide the onset tick on those same samples
        (:meth:`onset_window`)."""
        cfg = self._config
        last = self._last_tick_s
        if not cfg.onset_tick or last is None or self._frontal_engaged:
            return False
        if t_s - last < cfg.onset_min_interval_s or len(samples) < cfg.onset_samples:
            return False
        window = self.onset_window(samples)
        if aggregate_samples(window, t_s=t_s, config=cfg).n_used < cfg.onset_samples:
            return False
        return all(_turning_eta(s.figures, cfg) >= cfg.eta_eta0_1_s for s in window)

    def onset_window(self, samples: Sequence[FlowSample]) -> list[FlowSample]:
        """The newest ``onset_samples`` of ``samples``: what an onset tick decides on."""
        return list(samples[-self._config.onset_samples :])

    # --- the tick ------------------------------------------------------------------------------

    def step(
        self, *, t_s: float, samples: Sequence[FlowSample], vehicle: VehicleState
    ) -> Command | Hold:
        """One guidance tick.

        Parameters
        ----------
        t_s
            Tick time, s, on the clock that stamps the samples and the vehicle state.
        samples
            Every flow sample since the previous tick, oldest first (aggregation:
            :mod:`ofpilot.guidance.aggregate`).
        vehicle
            The latest vehicle state (local NED).

        Returns
        -------
        Command or Hold
            ``Command`` with the limited yaw and climb rates and the eq 30-31 setpoint one
            period ahead; or ``Hold`` with a :class:`HoldReason`. Both carry ``terms``
            (:data:`ofpilot.guidance.terms.TERMS`). A hold forgets the derivative history.
        """
        cfg = self._config
        terms: dict[str, float] = {"waypoint_index": float(self.active_waypoint_index)}
        if not (math.isfinite(t_s) and vehicle.is_finite()):
            return self._hold(t_s, HoldReason.NON_FINITE_INPUT, terms)
        if t_s - vehicle.time_s > cfg.max_vehicle_state_age_s:
            return self._hold(t_s, HoldReason.VEHICLE_STATE_STALE, terms)
        if self._last_tick_s is not None and t_s <= self._last_tick_s:
            return self._hold(t_s, HoldReason.TIME_NOT_ADVANCING, terms)

        self._advance_route(vehicle)
        terms["waypoint_index"] = float(self.active_waypoint_index)
        if self.goal_reached:
            return self._hold(t_s, HoldReason.GOAL_REACHED, terms)

        result = aggregate_samples(samples, t_s=t_s, config=cfg)
        terms.update(_count_terms(result))
        if result.aggregate is None:
            return self._hold(t_s, result.reason or HoldReason.NO_FLOW, terms)
        flow = result.aggregate.figures
        terms.update(
            asdict(flow),
            flow_age_s=result.aggregate.newest_age_s,
            texture_horizontal_min=min(flow.texture_left, flow.texture_right),
            texture_vertical_min=min(flow.texture_up, flow.texture_down),
        )
        if cfg.texture_gate and terms["texture_horizontal_min"] < cfg.min_texture_fraction:
            return self._hold(t_s, HoldReason.LOW_TEXTURE, terms)
        eta_scale = 1.0
        if cfg.eta_per_speed:
            forward = vehicle.body_velocity.forward_m_s
            eta_scale = cfg.cruise_speed_m_s / max(forward, 0.5 * cfg.cruise_speed_m_s)
            # Every EOF figure (unit 1/s) is an inverse time-to-contact: per speed, all scale.
            eof = {f.name: getattr(flow, f.name) for f in fields(flow) if f.name.endswith("_1_s")}
            flow = replace(flow, **{name: v * eta_scale for name, v in eof.items()})
        terms["eta_speed_scale"] = eta_scale

        # Derivatives difference against the previous tick over the measured dt; a fresh start
        # (first tick, after a hold or reset, or after a gap) has none.
        dt: float | None = None
        if self._last_tick_s is not None and t_s - self._last_tick_s <= cfg.max_tick_gap_s:
            dt = t_s - self._last_tick_s
        terms["dt_s"] = dt if dt is not None else 0.0
        if dt is None:
            self._ramp_start_s = t_s  # a fresh start: the speed ramps up again
        terms["derivative_active"] = 1.0 if dt is not None else 0.0

        # Horizontal balance, eq 14.
        e_rl = flow.m_left_rad_s - flow.m_right_rad_s
        e_rl_dot = self._d_rl.update(value=e_rl, dt_s=dt)
        yaw_balance = horizontal_balance_rad_s(
            e_rl_rad_s=e_rl, e_rl_dot_rad_s2=e_rl_dot, config=cfg
        )

        # Vertical balance, eqs 15-16; paused (and its derivative restarted) when switched off
        # or when the vertical window is too bare to trust.
        e_ud = flow.m_down_rad_s - flow.m_up_rad_s
        e_m_ud = damped_vertical_error_rad_s(
            e_ud_rad_s=e_ud, climb_rate_m_s=vehicle.climb_rate_m_s, config=cfg
        )
        # A vertical window too bare to trust gives neither balance nor frontal climb.
        vertical_bare = _vertical_bare(flow, cfg)
        vertical_active = cfg.vertical_balance and not vertical_bare
        if vertical_active:
            e_m_ud_dot = self._d_ud.update(value=e_m_ud, dt_s=dt)
            climb_balance = vertical_balance_m_s(
                e_m_ud_rad_s=e_m_ud, e_m_ud_dot_rad_s2=e_m_ud_dot, config=cfg
            )
        else:
            self._d_ud.reset()
            e_m_ud_dot = 0.0
            climb_balance = 0.0

        # Waypoint guidance, eqs 21-24.
        wp = self.active_waypoint
        if wp is not None:
            bearing = bearing_rad(
                from_north_m=vehicle.north_m,
                from_east_m=vehicle.east_m,
                to_north_m=wp.north_m,
                to_east_m=wp.east_m,
            )
            distance = math.dist(
                (vehicle.north_m, vehicle.east_m, vehicle.down_m),
                (wp.north_m, wp.east_m, wp.down_m),
            )
            e_psi = wrap_angle_rad(bearing - vehicle.yaw_rad)  # eq 23, the short way round
            e_h = vehicle.down_m - wp.down_m  # eq 24: h_wp - h_c with h = -down
            e_psi_dot = self._d_psi.update(value=e_psi, dt_s=dt)
            e_h_dot = self._d_h.update(value=e_h, dt_s=dt)
            yaw_waypoint = waypoint_yaw_rate_rad_s(
                e_psi_rad=e_psi, e_psi_dot_rad_s=e_psi_dot, config=cfg
            )
            climb_waypoint = waypoint_climb_rate_m_s(e_h_m=e_h, e_h_dot_m_s=e_h_dot, config=cfg)
        else:
            bearing = distance = e_psi = e_h = e_psi_dot = e_h_dot = 0.0
            yaw_waypoint = climb_waypoint = 0.0

        # Frontal avoidance, eqs 19-20 with the eq 32 compensator, on the EOF that turns
        # (a bare vertical window's EOF is no signal: no asymmetry).
        asym = _vertical_asymmetry(flow, cfg)
        eta_turn = turning_eta_1_s(eta_sum_1_s=flow.eta_sum_1_s, asymmetry=asym, config=cfg)
        e_eta = flow.eta_left_1_s - flow.eta_right_1_s
        engaged = eta_turn >= cfg.eta_eta0_1_s
        latched = cfg.frontal_latch and engaged and self._frontal_engaged
        if not (latched and self._direction is not None):
            # A tie (the EOF cannot tell the sides apart): the waypoint's side decides.
            tie = abs(e_eta) < cfg.frontal_tie_fraction * abs(flow.eta_sum_1_s)
            if tie and wp is not None:
                self._direction = 1 if e_psi >= 0.0 else -1  # the waypoint's side
            else:
                self._direction = turn_direction(
                    e_eta_1_s=e_eta, previous=self._direction, config=cfg
                )
        self._frontal_engaged = engaged
        eta_sum_dot = self._d_eta.update(value=eta_turn, dt_s=dt)
        frontal = frontal_avoidance(
            direction=self._direction,
            eta_sum_1_s=eta_turn,
            eta_sum_dot_1_s2=eta_sum_dot,
            measured_yaw_rate_rad_s=vehicle.yaw_rate_rad_s,
            config=cfg,
        )

        # Blend (eqs 25-29) and limit.
        weights = sigmoid_weights(eta_sum_1_s=eta_turn, config=cfg)
        e_eta_ud = flow.eta_down_1_s - flow.eta_up_1_s
        climb_frontal = 0.0
        if cfg.frontal_climb != "off" and not vertical_bare:  # a bare window's EOF is no signal
            # The climb reads the whole EOF ahead: a floor ahead is what it climbs over.
            climb_sigma = sigmoid_weights(eta_sum_1_s=flow.eta_sum_1_s, config=cfg).sigma_eta
            always = cfg.frontal_climb == "always"
            w = 1.0 if always else max(climb_sigma, cfg.frontal_climb_min_weight)
            climb_frontal = cfg.k_p_eta_ud * w * e_eta_ud
        yaw_blend = blend_yaw_rate_rad_s(
            weights=weights,
            balance_rad_s=yaw_balance,
            frontal_rad_s=frontal.yaw_rate_rad_s,
            waypoint_rad_s=yaw_waypoint,
        )
        yaw_cmd = clamp(yaw_blend, -cfg.max_yaw_rate_rad_s, cfg.max_yaw_rate_rad_s)
        # Eq 29: no weights on the climb rate (the frontal climb, beyond the paper, is weighted
        # by σ_eta where so configured).
        climb_sum = climb_balance + climb_waypoint + climb_frontal
        altitude = self._origin_down_m - vehicle.down_m
        period = cfg.period_s
        climb_cmd = limit_climb_rate_m_s(
            climb_rate_m_s=climb_sum, altitude_m=altitude, period_s=period, config=cfg
        )
        anchor = None
        if cfg.setpoint_anchor == "path":
            anchor = path_anchor(self._last_setpoint, vehicle, leash_m=cfg.setpoint_leash_m)
        elif cfg.setpoint_anchor == "track":
            anchor = track_anchor(
                self._last_setpoint, vehicle, pull=cfg.track_pull, leash_m=cfg.setpoint_leash_m
            )
        heading_from = None
        last = self._last_setpoint
        if (
            cfg.heading_leash_rad > 0.0
            and last is not None
            and abs(wrap_angle_rad(last.yaw_rad - vehicle.yaw_rad)) <= cfg.heading_leash_rad
        ):
            heading_from = last.yaw_rad
        speed = cfg.cruise_speed_m_s * (1.0 - cfg.frontal_slowdown * weights.sigma_eta)
        if cfg.start_ramp_s > 0.0:
            # From rest (engage, after a hold) the speed rises over start_ramp_s: a full step
            # at once tilts the vehicle hard enough to blur the flow it steers by.
            speed *= min(1.0, (t_s - self._ramp_start_s + period) / cfg.start_ramp_s)
        setpoint = guidance_setpoint(
            vehicle=vehicle,
            yaw_rate_rad_s=yaw_cmd,
            climb_rate_m_s=climb_cmd,
            t_s=t_s,
            period_s=period,
            cruise_speed_m_s=speed,
            anchor=anchor,
            heading_from_rad=heading_from,
        )
        center_m = 0.0
        m_sum = flow.m_left_rad_s + flow.m_right_rad_s
        if cfg.k_center_m > 0.0 and m_sum > 0.0:
            ratio = (flow.m_left_rad_s - flow.m_right_rad_s) / m_sum
            center_m = clamp(
                cfg.k_center_m * weights.sigma_rl * ratio,
                -cfg.max_center_step_m,
                cfg.max_center_step_m,
            )
            # Across the decided heading, positive to its right (away from the left wall).
            setpoint = replace(
                setpoint,
                north_m=setpoint.north_m - center_m * math.sin(setpoint.yaw_rad),
                east_m=setpoint.east_m + center_m * math.cos(setpoint.yaw_rad),
            )
        if anchor is not None:
            # The band (eq 29's limits) holds for the setpoint, whatever it was anchored on.
            lo = self._origin_down_m - cfg.max_altitude_m
            hi = self._origin_down_m - cfg.min_altitude_m
            setpoint = replace(setpoint, down_m=clamp(setpoint.down_m, lo, hi))

        terms.update(
            e_rl_rad_s=e_rl,
            e_rl_dot_rad_s2=e_rl_dot,
            yaw_rate_balance_rad_s=yaw_balance,
            e_ud_rad_s=e_ud,
            e_m_ud_rad_s=e_m_ud,
            e_m_ud_dot_rad_s2=e_m_ud_dot,
            climb_rate_balance_m_s=climb_balance,
            vertical_balance_active=1.0 if vertical_active else 0.0,
            e_eta_1_s=e_eta,
            eta_vertical_asymmetry=asym,
            eta_turn_1_s=eta_turn,
            e_eta_ud_1_s=e_eta_ud,
            climb_rate_frontal_m_s=climb_frontal,
            eta_sum_dot_1_s2=eta_sum_dot,
            turn_direction=float(self._direction),
            yaw_rate_compensation_rad_s=frontal.compensation_rad_s,
            yaw_rate_frontal_rad_s=frontal.yaw_rate_rad_s,
            waypoint_bearing_rad=bearing,
            waypoint_distance_m=distance,
            e_psi_rad=e_psi,
            e_psi_dot_rad_s=e_psi_dot,
            yaw_rate_waypoint_rad_s=yaw_waypoint,
            e_h_m=e_h,
            e_h_dot_m_s=e_h_dot,
            climb_rate_waypoint_m_s=climb_waypoint,
            sigma_rl=weights.sigma_rl,
            sigma_eta=weights.sigma_eta,
            sigma_wp=weights.sigma_wp,
            yaw_rate_blend_rad_s=yaw_blend,
            yaw_rate_cmd_rad_s=yaw_cmd,
            climb_rate_sum_m_s=climb_sum,
            climb_rate_cmd_m_s=climb_cmd,
            yaw_rate_measured_rad_s=vehicle.yaw_rate_rad_s,
            climb_rate_measured_m_s=vehicle.climb_rate_m_s,
            altitude_m=altitude,
            altitude_setpoint_m=self._origin_down_m - setpoint.down_m,
            heading_setpoint_rad=setpoint.yaw_rad,
            period_s=period,
            speed_cmd_m_s=speed,
            lead_cross_gain=cfg.lead_cross_gain,
            lead_along_gain=cfg.lead_along_gain,
            track_hold=1.0 if cfg.track_hold else 0.0,
            vertical_track_hold=1.0 if cfg.vertical_track_hold else 0.0,
            lead_flow_sideslip=1.0 if cfg.lead_flow_sideslip else 0.0,
            lead_flow_window_s=cfg.lead_flow_window_s,
            lead_max_m=cfg.lead_max_m,
            anchored_on_path=1.0 if anchor is not None and cfg.setpoint_anchor == "path" else 0.0,
            track_pull_m=(
                math.hypot(anchor.north_m - vehicle.north_m, anchor.east_m - vehicle.east_m)
                if anchor is not None and cfg.setpoint_anchor == "track"
                else 0.0
            ),
            center_step_m=center_m,
        )
        outputs = (
            yaw_cmd,
            climb_cmd,
            setpoint.north_m,
            setpoint.east_m,
            setpoint.down_m,
            setpoint.yaw_rad,
        )
        if not all(math.isfinite(v) for v in (*outputs, *terms.values())):
            return self._hold(t_s, HoldReason.NON_FINITE_OUTPUT, terms)
        self._last_tick_s = t_s
        self._last_setpoint = setpoint
        return Command(
            time_s=t_s,
            yaw_rate_rad_s=yaw_cmd,
            climb_rate_m_s=climb_cmd,
            setpoint=setpoint,
            terms=terms,
        )
