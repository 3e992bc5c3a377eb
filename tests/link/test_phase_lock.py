"""The setpoint stream's phase lock: its slots drift until one falls just after each guidance
decision, never changing a period by more than the lock's step."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from ofpilot.link.streamer import (
    PHASE_LOCK_MARGIN_S,
    PHASE_LOCK_STEP_S,
    _quantile,
    phase_correction_s,
)

PERIOD = 0.05


@given(
    values=st.lists(st.floats(-1.0, 1.0), min_size=1, max_size=12),
    q=st.floats(0.0, 1.0),
)
def test_the_quantile_is_numpys_linear_estimate(values: list[float], q: float) -> None:
    assert _quantile(values, q) == pytest.approx(float(np.quantile(values, q)), abs=1e-12)


def test_a_slot_moves_toward_just_after_the_decision_by_at_most_a_step() -> None:
    # The decision at 1.020 s; the next slot at 1.000 s: 23 ms early -> delayed by one step.
    assert phase_correction_s(next_slot_s=1.000, decided_s=[1.020], period_s=PERIOD) == (
        pytest.approx(PHASE_LOCK_STEP_S)
    )
    # The slot 1 ms after where it belongs -> moved 1 ms earlier (less than a step).
    got = phase_correction_s(next_slot_s=1.024, decided_s=[1.020], period_s=PERIOD)
    assert got == pytest.approx(-0.001)
    # Whole periods do not count: the decision three slots back has the same phase.
    assert phase_correction_s(next_slot_s=1.150 + 0.024, decided_s=[1.020], period_s=PERIOD) == (
        pytest.approx(-0.001)
    )
    # No decision yet: the slots stay where they are.
    assert phase_correction_s(next_slot_s=1.0, decided_s=[], period_s=PERIOD) == 0.0
    # Of decisions that jitter, a late one sets the phase (3 of 4 land before the slot).
    got = phase_correction_s(
        next_slot_s=1.020 + PHASE_LOCK_MARGIN_S,
        decided_s=[1.017, 1.020, 1.021, 1.022],
        period_s=PERIOD,
    )
    assert 0.0 < got < 0.002
    # Already in phase: nothing to move.
    assert phase_correction_s(
        next_slot_s=1.020 + PHASE_LOCK_MARGIN_S, decided_s=[1.020], period_s=PERIOD
    ) == pytest.approx(0.0, abs=1e-12)


def _stream(seconds: float, *, lock: bool, tick_phase_s: float, jitter_s: float) -> tuple:
    """The streamer's schedule (slots every period, each moved by the correction) beside
    guidance decisions at 1 Hz at ``tick_phase_s`` with uniform ``jitter_s``: the send times
    and each decision's wait for the next slot."""
    rng = np.random.default_rng(0)
    decisions = [k + tick_phase_s + rng.uniform(-jitter_s, jitter_s) for k in range(int(seconds))]
    sends, waits = [], []
    recent: list[float] = []
    next_t = 0.0
    pending = list(decisions)
    while next_t < seconds:
        sends.append(next_t)
        while pending and pending[0] <= next_t:
            waits.append(next_t - pending[0])
            recent.append(pending.pop(0))
        next_t += PERIOD
        if lock:
            next_t += phase_correction_s(next_slot_s=next_t, decided_s=recent[-8:], period_s=PERIOD)
    return np.array(sends), np.array(waits)


@pytest.mark.parametrize("tick_phase_s", [0.016, 0.041, 0.002])
def test_decisions_go_out_within_a_few_ms_once_locked(tick_phase_s: float) -> None:
    sends, waits = _stream(20.0, lock=True, tick_phase_s=tick_phase_s, jitter_s=0.003)
    periods = np.diff(sends)
    # The stream's period never moves by more than a step (the jitter target).
    assert np.all(np.abs(periods - PERIOD) <= PHASE_LOCK_STEP_S + 1e-12)
    # After the first two seconds every decision waits at most margin + jitter + a step.
    assert np.all(waits[2:] <= PHASE_LOCK_MARGIN_S + 0.006 + PHASE_LOCK_STEP_S)
    # Unlocked, the wait is whatever the fixed phase gives (here up to most of a period).
    _, fixed = _stream(20.0, lock=False, tick_phase_s=tick_phase_s, jitter_s=0.003)
    assert fixed.mean() > waits[2:].mean()
