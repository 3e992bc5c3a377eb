"""The fake autopilot answers the recorded companion stream the way a real PX4 v1.16 SIH did.

The stream a scripted companion sent to PX4 (``../shared/real-px4/px4-sih-offboard-sent.csv``:
setpoints at 20 Hz, mode and arm commands, 3 s of silence, an operator-like switch to Hold,
back to OFFBOARD, land) is replayed into the fake at its recorded times, as MAVLink bytes,
in lockstep (75 s of flight in about a second); its answer is compared with what PX4 sent back
(``px4-sih-offboard-trace.tlog``). Real-socket checks of the same behaviour are in
tests/link/test_fakeap.py. Tolerances, and why:

* protocol (acks, mode / intended mode / status sequences, landed states): exact;
* failsafe onset and PX4's own return to OFFBOARD, as the first CURRENT_MODE shows them: within
  0.3 s / 0.25 s (CURRENT_MODE was asked for at 5 Hz and comes at most 2 Hz, so either
  autopilot shows a change up to ~0.2 s late, depending on the stream's phase);
* step and yaw responses, tilt: within 30 % (PX4's hold wanders ~0.3 m and so does the
  fake's, which moves where a step starts and ends); overshoot past the settled position
  within 0.1 m; yaw overshoot within 5 deg; the tilt's sign exactly;
* hover attitude jitter: rate SD within a factor 1.5, the share of pitch- and roll-rate power
  above 4 Hz within 0.15; the hold error (wander) is a slow random process of which 30 s of
  hover see a handful of independent excursions, so the fake's is pooled over three seeded
  flights: its mean within a factor 1.5 of PX4's, its largest per flight a factor 1.6;
* stream rates within 15 %.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from .recordings import (
    LAND,
    LOITER,
    OFFBOARD,
    Flight,
    Sent,
    changes,
    first_time,
    hold_error,
    hover_windows,
    jitter,
    lean_into,
    load_sent,
    load_trace,
    recordings_dir,
    replay,
    step_response,
    yaw_response,
)

DO_SET_MODE, ARM, LAND_CMD, SET_INTERVAL = 176, 400, 21, 511
NORTH, EAST, UP = np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), np.array([0, 0, -1.0])


@pytest.fixture(scope="module")
def sent() -> Sent:
    return load_sent(recordings_dir())


@pytest.fixture(scope="module")
def real(sent: Sent) -> Flight:
    return load_trace(recordings_dir(), sent)


@pytest.fixture(scope="module")
def fake(sent: Sent) -> Flight:
    return replay(sent)  # the PX4 personality as configured by default (seed 0)


@pytest.fixture(scope="module")
def more_fakes(sent: Sent) -> list[Flight]:
    return [replay(sent, seed=seed) for seed in (1, 2)]


def within(fake: float, real: float, rel: float) -> bool:
    return abs(fake - real) <= rel * abs(real)


def command_time(sent: Sent, command: int, *params: float) -> float:
    return next(t for t, c, p in sent.commands if c == command and p[: len(params)] == params)


# -- protocol ---------------------------------------------------------------------------------


def test_command_acks_match_px4s(real: Flight, fake: Flight) -> None:
    acks = [(c, r) for _, c, r in real.acks]
    assert acks == [
        (SET_INTERVAL, 0),
        *[(DO_SET_MODE, 0)] * 2,  # PX4 acknowledged each DO_SET_MODE twice
        (ARM, 0),
        *[(DO_SET_MODE, 0)] * 4,
        (LAND_CMD, 0),
    ]
    assert [(c, r) for _, c, r in fake.acks] == acks


def test_mode_intended_mode_and_status_sequences_match(
    sent: Sent, real: Flight, fake: Flight
) -> None:
    """Failsafe and operator switch look the same in HEARTBEAT.custom_mode and differ in
    system_status (5 CRITICAL in the failsafe) and CURRENT_MODE.intended_custom_mode."""
    armed = command_time(sent, ARM)
    end = command_time(sent, LAND_CMD) + 5.0  # PX4's trace ends before it disarmed

    def hb(f: Flight) -> list[tuple[object, ...]]:
        return changes(h for h in f.heartbeats if armed + 0.2 < h[0] < end)

    expected_hb = [
        (OFFBOARD, 4, 145),
        (LOITER, 5, 157),  # offboard loss: Hold, CRITICAL
        (OFFBOARD, 4, 145),  # PX4 went back by itself
        (LOITER, 4, 157),  # the operator-like switch: Hold, ACTIVE
        (OFFBOARD, 4, 145),
        (LAND, 4, 157),
    ]
    assert hb(real) == expected_hb
    assert hb(fake) == expected_hb

    def cm(f: Flight) -> list[tuple[object, ...]]:
        return changes(c for c in f.current_modes if armed - 0.5 < c[0] < end)

    expected_cm = [
        (0, OFFBOARD, OFFBOARD),
        (0, LOITER, OFFBOARD),  # failsafe: the intention stays OFFBOARD
        (0, OFFBOARD, OFFBOARD),
        (0, LOITER, LOITER),  # a commanded switch changes it
        (0, OFFBOARD, OFFBOARD),
        (7, LAND, LAND),  # MAV_STANDARD_MODE_LAND
    ]
    assert cm(real) == expected_cm
    assert cm(fake) == expected_cm


def test_landed_states_match(real: Flight, fake: Flight) -> None:
    assert changes(real.landed) == [(1,), (2,), (4,), (1,)]  # ground, air, landing, ground
    assert changes(fake.landed) == changes(real.landed)


def test_failsafe_onset_and_px4s_own_return_to_offboard(
    sent: Sent, real: Flight, fake: Flight
) -> None:
    last, resumed = sent.silence()
    assert resumed - last == pytest.approx(3.06, abs=0.05)

    def onset(f: Flight) -> float:
        return first_time(f.current_modes, last, lambda c: c[2] == LOITER) - last

    def back(f: Flight) -> float:
        return first_time(f.current_modes, resumed, lambda c: c[2] == OFFBOARD) - resumed

    assert 1.0 < onset(real) < 1.5  # recorded 1.32 s (PX4 itself: 1.03-1.13 s)
    assert abs(onset(fake) - onset(real)) <= 0.3
    assert 0.0 < back(real) < 0.45  # recorded 0.21 s
    assert 0.0 < back(fake) < 0.45
    assert abs(back(fake) - back(real)) <= 0.25
    # The fake's own switches: COM_OF_LOSS_T + 0.07 s, and on the first setpoint back.
    t_fs = next(t for t, m in fake.mode_history if t > last and m == "AUTO.LOITER")
    assert t_fs - last == pytest.approx(1.07, abs=0.02)
    t_back = next(t for t, m in fake.mode_history if t > last and m == "OFFBOARD")
    assert t_back == pytest.approx(resumed, abs=0.011)


def test_operator_switch_shows_at_once_in_current_mode(
    sent: Sent, real: Flight, fake: Flight
) -> None:
    t_cmd = command_time(sent, DO_SET_MODE, 1, 4, 3)
    for f in (real, fake):
        t_cm = first_time(f.current_modes, t_cmd, lambda c: c[2] == LOITER)
        assert 0.0 < t_cm - t_cmd < 0.45
        assert next(c for c in f.current_modes if c[0] == t_cm)[3] == LOITER
        hb = next(h for h in f.heartbeats if h[0] > t_cmd)
        assert (hb[1], hb[2]) == (LOITER, 4)


# -- the vehicle ------------------------------------------------------------------------------


@pytest.mark.parametrize(("phase", "axis"), [("step north", NORTH), ("step east", EAST),
                                             ("climb", UP)])  # fmt: skip
def test_step_responses_match_px4s(
    sent: Sent, real: Flight, fake: Flight, phase: str, axis: np.ndarray
) -> None:
    t0 = next(t for t, _ in sent.steps() if abs(t - sent.phase(phase)) < 0.1)
    r, f = step_response(real, t0, axis), step_response(fake, t0, axis)
    assert within(f.t50_s, r.t50_s, 0.3), (f, r)
    assert within(f.t90_s, r.t90_s, 0.3), (f, r)
    assert within(f.peak_speed_m_s, r.peak_speed_m_s, 0.3), (f, r)
    assert within(f.peak_accel_m_s2, r.peak_accel_m_s2, 0.3), (f, r)
    assert abs(f.overshoot_m - r.overshoot_m) <= 0.1, (f, r)


@pytest.mark.parametrize(("phase", "axis"), [("step north", NORTH), ("step east", EAST)])
def test_tilt_leans_into_the_step_with_px4s_signs(
    sent: Sent, real: Flight, fake: Flight, phase: str, axis: np.ndarray
) -> None:
    """North at yaw 0 and east at yaw 90 deg are both "forward": PX4 pitched nose down
    (ATTITUDE.pitch < 0) by ~27 and ~19 deg; the fake does the same."""
    t0 = sent.phase(phase)
    lean_r, lean_f = lean_into(real, t0, axis), lean_into(fake, t0, axis)
    assert lean_r > math.radians(10)
    assert lean_f > 0.0
    assert within(lean_f, lean_r, 0.3)
    for f in (real, fake):
        m = (f.att_t >= t0) & (f.att_t < t0 + 0.6)
        pitch = f.att[m, 1]
        assert pitch[np.argmax(np.abs(pitch))] < -math.radians(10)


def test_yaw_step_matches_px4s(sent: Sent, real: Flight, fake: Flight) -> None:
    t0 = sent.phase("yaw")
    target = float(sent.target_at(t0 + 0.01)[3])
    r, f = yaw_response(real, t0, target), yaw_response(fake, t0, target)
    assert r.size_rad == pytest.approx(math.radians(89), abs=math.radians(2))
    assert within(f.t90_s, r.t90_s, 0.3), (f, r)
    assert within(f.peak_rate_rad_s, r.peak_rate_rad_s, 0.3), (f, r)
    assert within(f.t_peak_rate_s, r.t_peak_rate_s, 0.3), (f, r)
    assert abs(f.overshoot_rad - r.overshoot_rad) <= math.radians(5), (f, r)
    assert within(f.settle_s, r.settle_s, 0.3), (f, r)


def test_hover_jitter_matches_px4s(sent: Sent, real: Flight, fake: Flight) -> None:
    windows = hover_windows(sent)

    def median(f: Flight, name: str) -> float:
        return float(np.median([getattr(jitter(f, lo, hi), name) for lo, hi in windows]))

    for name in ("roll_rate_sd", "pitch_rate_sd", "yaw_rate_sd"):
        r, f = median(real, name), median(fake, name)
        assert r / 1.5 <= f <= r * 1.5, (name, f, r)
    assert median(real, "roll_rate_sd") == pytest.approx(0.11, abs=0.02)
    assert median(real, "pitch_rate_sd") == pytest.approx(0.05, abs=0.01)
    for name in ("roll_hf", "pitch_hf"):
        r, f = median(real, name), median(fake, name)
        assert abs(f - r) <= 0.15, (name, f, r)


def test_hold_wander_matches_px4s(
    sent: Sent, real: Flight, fake: Flight, more_fakes: list[Flight]
) -> None:
    windows = hover_windows(sent)
    err_r = hold_error(real, sent, windows)
    assert err_r.mean() == pytest.approx(0.3, abs=0.05)  # and 0.6 m at most
    errs = [hold_error(f, sent, windows) for f in (fake, *more_fakes)]
    mean_f = float(np.concatenate(errs).mean())
    assert err_r.mean() / 1.5 <= mean_f <= err_r.mean() * 1.5, (mean_f, err_r.mean())
    for e in errs:
        assert err_r.max() / 1.6 <= e.max() <= err_r.max() * 1.6, (e.max(), err_r.max())


@pytest.mark.parametrize(
    "name",
    [
        "ATTITUDE",  # ~97 Hz recorded
        "LOCAL_POSITION_NED",  # ~29 Hz
        "ODOMETRY",
        "HEARTBEAT",  # 1 Hz
        "SYS_STATUS",  # ~4.9 Hz
        "EXTENDED_SYS_STATE",
        "CURRENT_MODE",  # asked for 5 Hz: ~2 Hz (PX4 sends it on a fresh vehicle_status)
    ],
)
def test_stream_rates_match_px4s(real: Flight, fake: Flight, name: str) -> None:
    lo, hi = 10.0, 44.0
    assert within(fake.rate_hz(name, lo, hi), real.rate_hz(name, lo, hi), 0.15)
