"""Property tests: any physical input gives a finite command inside the limits; NaN/inf holds."""

from __future__ import annotations

import dataclasses
import math

from hypothesis import given, settings
from hypothesis import strategies as st

from ofpilot.guidance import TERMS, Guidance, GuidanceConfig, HoldReason
from ofpilot.messages import Command, FlowSample, Hold, VehicleState, Waypoint, WindowFigures
from tests.guidance.helpers import with_figures


def real(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(min_value=lo, max_value=hi, allow_nan=False, allow_infinity=False)


@st.composite
def configs(draw: st.DrawFn) -> GuidanceConfig:
    floor = draw(real(-5.0, 0.0))
    return GuidanceConfig(
        rate_hz=draw(real(0.2, 10.0)),
        cruise_speed_m_s=draw(real(0.1, 5.0)),
        k_p_rl=draw(real(0.0, 10.0)),
        k_d_rl=draw(real(0.0, 5.0)),
        vertical_balance=draw(st.booleans()),
        k_p_m_s_m=draw(real(0.0, 1000.0)),
        k_p_ud=draw(real(0.0, 10.0)),
        k_d_ud=draw(real(0.0, 5.0)),
        k_p_eta=draw(real(0.0, 5.0)),
        k_d_eta=draw(real(0.0, 2.0)),
        yaw_rate_compensator=draw(st.booleans()),
        k_psi=draw(real(-2.0, 0.0)),
        k_p_wp_psi=draw(real(0.0, 2.0)),
        k_d_wp_psi=draw(real(0.0, 1.0)),
        k_p_wp_h=draw(real(0.0, 2.0)),
        k_d_wp_h=draw(real(0.0, 1.0)),
        eta_eta0_1_s=draw(real(0.0, 5.0)),
        eta_wp0_1_s=draw(real(0.0, 5.0)),
        derivative_time_constant_s=draw(real(0.0, 5.0)),
        texture_gate=draw(st.booleans()),
        max_yaw_rate_rad_s=draw(real(0.05, 3.0)),
        max_climb_rate_m_s=draw(real(0.05, 3.0)),
        max_descent_rate_m_s=draw(real(0.05, 3.0)),
        min_altitude_m=floor,
        max_altitude_m=floor + draw(real(0.5, 10.0)),
    )


# Ranges by unit: balance magnitudes (rad/s), EOF (1/s), texture fractions and quality (0..1).
FIGURE_RANGES = {"_rad_s": (0.0, 20.0), "_1_s": (-5.0, 5.0), "": (0.0, 1.0)}


@st.composite
def window_figures(draw: st.DrawFn) -> WindowFigures:
    def drawn(name: str) -> float:
        unit = next(u for u in FIGURE_RANGES if name.endswith(u))
        return draw(real(*FIGURE_RANGES[unit]))

    return WindowFigures(**{f.name: drawn(f.name) for f in dataclasses.fields(WindowFigures)})


@st.composite
def flow_samples(draw: st.DrawFn, t_s: float) -> FlowSample:
    t_curr = t_s - draw(real(0.0, 1.0))
    return FlowSample(t_curr - 0.125, t_curr, draw(window_figures()))


@st.composite
def vehicles(draw: st.DrawFn, t_s: float) -> VehicleState:
    return VehicleState(
        time_s=t_s - draw(real(0.0, 0.4)),
        north_m=draw(real(-1000.0, 1000.0)),
        east_m=draw(real(-1000.0, 1000.0)),
        down_m=draw(real(-50.0, 5.0)),
        vn_m_s=draw(real(-10.0, 10.0)),
        ve_m_s=draw(real(-10.0, 10.0)),
        vd_m_s=draw(real(-5.0, 5.0)),
        roll_rad=draw(real(-1.0, 1.0)),
        pitch_rad=draw(real(-1.0, 1.0)),
        yaw_rad=draw(real(-10.0, 10.0)),
        roll_rate_rad_s=draw(real(-5.0, 5.0)),
        pitch_rate_rad_s=draw(real(-5.0, 5.0)),
        yaw_rate_rad_s=draw(real(-5.0, 5.0)),
    )


waypoints = st.lists(
    st.builds(
        Waypoint,
        north_m=real(-1000.0, 1000.0),
        east_m=real(-1000.0, 1000.0),
        down_m=real(-50.0, 5.0),
        acceptance_radius_m=real(0.1, 5.0),
    ),
    max_size=3,
)


@st.composite
def ticks(draw: st.DrawFn) -> list[tuple[float, list[FlowSample], VehicleState]]:
    t = draw(real(0.0, 1e5))
    out = []
    for _ in range(draw(st.integers(1, 4))):
        t += draw(real(0.05, 5.0))
        out.append((t, draw(st.lists(flow_samples(t), min_size=1, max_size=10)), draw(vehicles(t))))
    return out


def check_command(c: Command, cfg: GuidanceConfig, vehicle: VehicleState, origin: float) -> None:
    eps = 1e-9
    assert set(c.terms) == set(TERMS)
    numbers = [
        c.yaw_rate_rad_s,
        c.climb_rate_m_s,
        c.setpoint.north_m,
        c.setpoint.east_m,
        c.setpoint.down_m,
        c.setpoint.yaw_rad,
        *c.terms.values(),
    ]
    assert all(math.isfinite(v) for v in numbers)
    assert abs(c.yaw_rate_rad_s) <= cfg.max_yaw_rate_rad_s + eps
    assert -cfg.max_descent_rate_m_s - eps <= c.climb_rate_m_s <= cfg.max_climb_rate_m_s + eps
    assert -math.pi < c.setpoint.yaw_rad <= math.pi
    step = math.hypot(c.setpoint.north_m - vehicle.north_m, c.setpoint.east_m - vehicle.east_m)
    speed = c.terms["speed_cmd_m_s"]  # the cruise speed, lower while it ramps up from rest
    assert 0.0 < speed <= cfg.cruise_speed_m_s * (1.0 + 1e-9)
    # The eq 30 step ahead and the lateral centring step square to it, from a start at most
    # the track pull away from the pose.
    center = c.terms["center_step_m"]
    assert abs(center) <= cfg.max_center_step_m + eps
    pull = c.terms["track_pull_m"]
    assert 0.0 <= pull <= cfg.track_pull * cfg.setpoint_leash_m + eps
    assert abs(step - math.hypot(speed * cfg.period_s, center)) <= pull + 1e-6
    for name in ("sigma_rl", "sigma_eta", "sigma_wp"):
        assert 0.0 <= c.terms[name] <= 1.0
    # The setpoint altitude is inside the band, or the vehicle is outside it and the climb rate
    # brings it back at the limit.
    altitude = origin - vehicle.down_m
    target = origin - c.setpoint.down_m
    in_band = cfg.min_altitude_m - 1e-6 <= target <= cfg.max_altitude_m + 1e-6
    returning_up = altitude < cfg.min_altitude_m and math.isclose(
        c.climb_rate_m_s, cfg.max_climb_rate_m_s
    )
    returning_down = altitude > cfg.max_altitude_m and math.isclose(
        c.climb_rate_m_s, -cfg.max_descent_rate_m_s
    )
    assert in_band or returning_up or returning_down


@settings(max_examples=150, deadline=None)
@given(cfg=configs(), route=waypoints, origin=real(-10.0, 5.0), run=ticks())
def test_physical_inputs_give_bounded_finite_commands(
    cfg: GuidanceConfig,
    route: list[Waypoint],
    origin: float,
    run: list[tuple[float, list[FlowSample], VehicleState]],
) -> None:
    g = Guidance(cfg, route, origin_down_m=origin)
    for t, flow, vehicle in run:
        result = g.step(t_s=t, samples=flow, vehicle=vehicle)
        if isinstance(result, Hold):
            # Fresh, finite, valid input only holds for these two reasons.
            assert result.reason in {HoldReason.GOAL_REACHED, HoldReason.LOW_TEXTURE}
            if result.reason == HoldReason.LOW_TEXTURE:
                assert cfg.texture_gate
                assert result.terms["texture_horizontal_min"] < cfg.min_texture_fraction
            assert all(math.isfinite(v) for v in result.terms.values())
        else:
            check_command(result, cfg, vehicle, origin)


# foe_x_px / foe_y_px / foe_sideslip_rad are NaN by design ("split at the centre", "no FOE of
# the flow's own") and guidance does not read them (the sideslip leads only the re-projection).
SAMPLE_FIELDS = [
    f.name
    for f in dataclasses.fields(FlowSample)
    if f.type in ("float", float) and f.name not in ("foe_x_px", "foe_y_px", "foe_sideslip_rad")
]
FIGURE_FIELDS = [f.name for f in dataclasses.fields(WindowFigures)]
VEHICLE_FIELDS = [f.name for f in dataclasses.fields(VehicleState)]


@st.composite
def poisoned(draw: st.DrawFn) -> tuple[str, float, list[FlowSample], VehicleState, str]:
    t = draw(real(1.0, 1e5))
    flow = draw(st.lists(flow_samples(t), min_size=1, max_size=8))
    vehicle = draw(vehicles(t))
    bad = draw(st.sampled_from([math.nan, math.inf, -math.inf]))
    where = draw(st.sampled_from(["tick", "vehicle", "sample"]))
    name = "t_s"
    if where == "vehicle":
        name = draw(st.sampled_from(VEHICLE_FIELDS))
        vehicle = dataclasses.replace(vehicle, **{name: bad})
    elif where == "sample":
        i = draw(st.integers(0, len(flow) - 1))
        name = draw(st.sampled_from(SAMPLE_FIELDS + FIGURE_FIELDS))
        if name in FIGURE_FIELDS:
            flow[i] = with_figures(flow[i], **{name: bad})
        else:
            flow[i] = dataclasses.replace(flow[i], **{name: bad})  # type: ignore[arg-type]
    else:
        t = bad
    return where, t, flow, vehicle, name


@settings(max_examples=200, deadline=None)
@given(cfg=configs(), route=waypoints, case=poisoned())
def test_nan_or_inf_anywhere_holds_with_a_reason(
    cfg: GuidanceConfig,
    route: list[Waypoint],
    case: tuple[str, float, list[FlowSample], VehicleState, str],
) -> None:
    where, t, flow, vehicle, name = case
    g = Guidance(cfg, route)
    result = g.step(t_s=t, samples=flow, vehicle=vehicle)
    assert isinstance(result, Hold), f"NaN/inf in {where}.{name} gave a command"
    assert result.reason
    assert all(math.isfinite(v) for v in result.terms.values())
    assert math.isfinite(result.time_s)
