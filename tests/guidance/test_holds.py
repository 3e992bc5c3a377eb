"""When guidance declines to decide: every reason, and what a hold does to the state."""

from __future__ import annotations

import dataclasses
import math

import pytest

from ofpilot.guidance import TERMS, Guidance, GuidanceConfig, HoldReason, aggregate_samples
from ofpilot.messages import Command, Hold
from tests.guidance.helpers import FAR_NORTH, avoidance_only, sample, samples, state, with_figures


def hold_reason(result: Command | Hold) -> str:
    assert isinstance(result, Hold), f"expected a Hold, got {result!r}"
    assert set(result.terms) <= set(TERMS)
    assert all(math.isfinite(v) for v in result.terms.values())
    return result.reason


def tick(g: Guidance, t: float = 1.0, **kw: object) -> Command | Hold:
    return g.step(t_s=t, samples=kw.pop("flow", samples(t)), vehicle=kw.pop("vehicle", state(t)))  # type: ignore[arg-type]


def test_no_samples_holds() -> None:
    assert hold_reason(tick(Guidance(GuidanceConfig(), []), flow=[])) == HoldReason.NO_FLOW


def test_all_invalid_holds() -> None:
    flow = [sample(1.0, valid=False), sample(0.9, valid=False)]
    assert hold_reason(tick(Guidance(GuidanceConfig(), []), flow=flow)) == "flow samples invalid"


def test_stale_samples_hold() -> None:
    cfg = GuidanceConfig(max_sample_age_s=0.5)
    flow = samples(0.4)  # newest 0.6 s old at t = 1
    assert hold_reason(tick(Guidance(cfg, []), flow=flow)) == HoldReason.FLOW_STALE


def test_low_quality_holds() -> None:
    cfg = GuidanceConfig(min_quality=0.5)
    flow = samples(1.0, quality=0.4)
    assert hold_reason(tick(Guidance(cfg, []), flow=flow)) == HoldReason.FLOW_LOW_QUALITY


def test_texture_gate_holds_and_its_switch_lets_it_through() -> None:
    flow = samples(1.0, texture=0.05)
    cfg = GuidanceConfig(min_texture_fraction=0.1)
    assert hold_reason(tick(Guidance(cfg, []), flow=flow)) == HoldReason.LOW_TEXTURE
    off = cfg.model_copy(update={"texture_gate": False})
    assert isinstance(tick(Guidance(off, []), flow=flow), Command)


def test_one_bare_half_is_enough_to_hold() -> None:
    bare_left = with_figures(sample(1.0), texture_left=0.0)
    assert (
        hold_reason(tick(Guidance(GuidanceConfig(), []), flow=[bare_left])) == "texture below gate"
    )


def test_bad_samples_are_left_out_and_good_ones_used() -> None:
    good = sample(1.0, m_left=0.6, m_right=0.2)
    flow = [sample(0.2), sample(0.9, valid=False), good]  # stale, invalid, good
    c = tick(Guidance(avoidance_only(max_sample_age_s=0.5), []), flow=flow)
    assert isinstance(c, Command)
    assert c.terms["n_samples"] == 3.0
    assert c.terms["n_samples_used"] == 1.0
    assert c.terms["n_samples_stale"] == 1.0
    assert c.terms["n_samples_invalid"] == 1.0
    assert c.terms["e_rl_rad_s"] == pytest.approx(0.4)


def test_the_mean_of_the_used_samples_is_what_steers() -> None:
    flow = [sample(0.75, m_left=0.2), sample(0.875, m_left=0.4), sample(1.0, m_left=0.9)]
    result = aggregate_samples(flow, t_s=1.0, config=GuidanceConfig())
    assert result.aggregate is not None
    assert result.aggregate.figures.m_left_rad_s == pytest.approx(0.5)
    assert result.aggregate.newest_age_s == pytest.approx(0.0)


def test_when_all_are_left_out_the_newest_decides_the_reason() -> None:
    cfg = GuidanceConfig(max_sample_age_s=0.5, min_quality=0.5)
    flow = [sample(0.1), sample(1.0, quality=0.1)]
    assert hold_reason(tick(Guidance(cfg, []), flow=flow)) == HoldReason.FLOW_LOW_QUALITY


@pytest.mark.parametrize(
    "field", ["m_left_rad_s", "eta_sum_1_s", "texture_up", "quality", "t_curr_s"]
)
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_a_non_finite_valid_sample_holds_the_tick(field: str, bad: float) -> None:
    good = sample(1.0)
    if field == "t_curr_s":
        bad_sample = dataclasses.replace(good, t_curr_s=bad)
    else:
        bad_sample = with_figures(good, **{field: bad})
    flow = [*samples(0.9, n=4), bad_sample]
    assert hold_reason(tick(Guidance(GuidanceConfig(), []), flow=flow)) == "flow samples non-finite"


def test_an_invalid_sample_may_carry_nan() -> None:
    flow = [
        *samples(1.0, n=3),
        with_figures(sample(1.0, valid=False), m_left_rad_s=math.nan),
    ]
    assert isinstance(tick(Guidance(GuidanceConfig(), []), flow=flow), Command)


@pytest.mark.parametrize(
    "field", ["north_m", "down_m", "yaw_rad", "vd_m_s", "yaw_rate_rad_s", "time_s"]
)
def test_non_finite_vehicle_state_holds(field: str) -> None:
    vehicle = dataclasses.replace(state(1.0), **{field: math.nan})
    assert hold_reason(tick(Guidance(GuidanceConfig(), []), vehicle=vehicle)) == "non-finite input"


@pytest.mark.parametrize("t", [math.nan, math.inf])
def test_non_finite_tick_time_holds(t: float) -> None:
    g = Guidance(GuidanceConfig(), [])
    h = g.step(t_s=t, samples=samples(1.0), vehicle=state(1.0))
    assert hold_reason(h) == HoldReason.NON_FINITE_INPUT
    assert h.time_s == 0.0


def test_stale_vehicle_state_holds() -> None:
    cfg = GuidanceConfig(max_vehicle_state_age_s=0.5)
    g = Guidance(cfg, [])
    assert hold_reason(tick(g, 2.0, flow=samples(2.0), vehicle=state(1.0))) == "vehicle state stale"


def test_time_must_advance() -> None:
    g = Guidance(GuidanceConfig(), [])
    assert isinstance(tick(g, 2.0), Command)
    assert hold_reason(tick(g, 2.0)) == HoldReason.TIME_NOT_ADVANCING


def test_absurd_gains_give_a_hold_not_a_non_finite_command() -> None:
    cfg = avoidance_only(k_p_rl=1e308, k_p_eta=1e308, texture_gate=False)
    flow = samples(1.0, m_left=10.0, m_right=0.0, eta_left=5.0, eta_right=0.0)
    result = tick(Guidance(cfg, []), flow=flow)
    assert hold_reason(result) == HoldReason.NON_FINITE_OUTPUT


def test_hold_terms_name_the_waypoint_and_counts() -> None:
    h = tick(Guidance(GuidanceConfig(), [FAR_NORTH]), flow=samples(1.0, texture=0.0))
    assert isinstance(h, Hold)
    assert h.terms["waypoint_index"] == 0.0
    assert h.terms["n_samples"] == 8.0
    assert h.terms["texture_horizontal_min"] == 0.0
