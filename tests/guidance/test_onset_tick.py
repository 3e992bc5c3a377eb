"""The onset tick (``guidance.onset_tick``): the flow sample that first sees a wall ticks
guidance at once instead of waiting up to one period."""

from __future__ import annotations

from ofpilot.guidance import Guidance
from ofpilot.messages import Command, FlowSample
from tests.guidance.helpers import FAR_NORTH, avoidance_only, sample, samples, state

QUIET = {"eta_left": 0.1, "eta_right": 0.1}
WALL = {"eta_left": 0.6, "eta_right": 0.5}


def ticked(**overrides: object) -> Guidance:
    """A guidance that has ticked once at t = 1 s on a quiet corridor."""
    g = Guidance(avoidance_only(onset_tick=True, **overrides), [FAR_NORTH])
    assert isinstance(g.step(t_s=1.0, samples=samples(1.0, **QUIET), vehicle=state(1.0)), Command)
    return g


def after_tick(*kinds: dict[str, float]) -> list[FlowSample]:
    """Samples at 8 Hz after the tick at 1 s, one per kind, oldest first."""
    return [sample(1.0 + (i + 1) / 8.0, **k) for i, k in enumerate(kinds)]


def test_the_newest_samples_seeing_a_wall_call_for_a_tick() -> None:
    g = ticked()
    pending = after_tick(QUIET, QUIET, WALL, WALL, WALL)
    assert g.onset(t_s=pending[-1].t_curr_s, samples=pending)
    assert g.onset_window(pending) == pending[-3:]


def test_no_onset_when_switched_off_or_before_the_first_tick() -> None:
    pending = after_tick(WALL, WALL, WALL)
    off = Guidance(avoidance_only(onset_tick=False), [FAR_NORTH])
    off.step(t_s=1.0, samples=samples(1.0, **QUIET), vehicle=state(1.0))
    assert not off.onset(t_s=1.375, samples=pending)
    fresh = Guidance(avoidance_only(onset_tick=True), [FAR_NORTH])
    assert not fresh.onset(t_s=1.375, samples=pending)


def test_no_onset_on_one_noisy_sample_too_soon_or_while_already_turning() -> None:
    g = ticked()
    one = after_tick(QUIET, QUIET, QUIET, WALL)
    assert not g.onset(t_s=one[-1].t_curr_s, samples=one)
    spike = {"eta_left": 1.5, "eta_right": 1.5}  # two spikes: a mean past the threshold
    two = after_tick(QUIET, spike, spike, QUIET)
    assert not g.onset(t_s=two[-1].t_curr_s, samples=two)
    soon = after_tick(WALL, WALL)  # 0.25 s after the tick: under onset_min_interval_s
    assert not ticked(onset_samples=2).onset(t_s=soon[-1].t_curr_s, samples=soon)
    turning = Guidance(avoidance_only(onset_tick=True), [FAR_NORTH])
    turning.step(t_s=1.0, samples=samples(1.0, **WALL), vehicle=state(1.0))
    pending = after_tick(WALL, WALL, WALL)
    assert not turning.onset(t_s=pending[-1].t_curr_s, samples=pending)


def test_a_floor_rising_ahead_is_no_onset() -> None:
    # The EOF of one vertical half (a rising floor) is what the frontal climb answers: the
    # turning EOF discounts it, and so does the onset.
    g = ticked()
    floor = {**WALL, "eta_down": 0.9, "eta_up": 0.0}
    pending = after_tick(floor, floor, floor)
    assert not g.onset(t_s=pending[-1].t_curr_s, samples=pending)


def test_the_onset_tick_turns_and_the_next_one_comes_a_period_later() -> None:
    g = ticked()
    pending = after_tick(QUIET, WALL, WALL, WALL)
    t = pending[-1].t_curr_s
    assert g.onset(t_s=t, samples=pending)
    out = g.step(t_s=t, samples=g.onset_window(pending), vehicle=state(t))
    assert isinstance(out, Command)
    assert out.terms["sigma_eta"] > 0.5
    assert out.yaw_rate_rad_s > 0.2  # turning right
    more = [sample(t + (i + 1) / 8.0, **WALL) for i in range(3)]
    assert not g.onset(t_s=more[-1].t_curr_s, samples=more)  # already turning
