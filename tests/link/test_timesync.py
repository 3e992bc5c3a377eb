"""The autopilot's sample times on the local clock: late arrivals do not make samples late."""

from __future__ import annotations

import numpy as np
import pytest

from ofpilot.link.timesync import RemoteClock


def test_samples_delivered_in_a_burst_keep_their_own_times() -> None:
    rng = np.random.default_rng(3)
    clock = RemoteClock()
    offset = 1000.0  # local = remote + 1000 s
    worst = 0.0
    for i in range(2000):  # 20 s at 100 Hz
        remote = 5.0 + i * 0.01
        delay = 0.002 + rng.exponential(0.003)
        if 700 <= i < 710:  # a 100 ms event-loop stall: ten samples arrive at once
            delay = (710 - i) * 0.01 + 0.002
        mapped = clock.to_local(remote, received_s=remote + offset + delay)
        if i > 50:
            worst = max(worst, abs(mapped - (remote + offset)))
        assert mapped <= remote + offset + delay  # never later than the arrival
    assert worst < 0.005, worst  # the least-delayed arrivals fix the offset (2 ms of it inherent)


@pytest.mark.parametrize("rate", [0.99, 1.0, 1.02])
def test_a_remote_clock_at_another_rate_is_followed(rate: float) -> None:
    # PX4 SITL's clock ran ~1 % slow: 0.55 s behind after a minute.
    clock = RemoteClock(window_s=1.0)
    errors = []
    for i in range(6000):  # 60 s
        local = 100.0 + i * 0.01
        remote = 2.0 + i * 0.01 * rate
        mapped = clock.to_local(remote, received_s=local + 0.002)
        errors.append(abs(mapped - local))
    # Behind by at most the window times the rate difference, plus the least delay.
    assert max(errors[200:]) < 1.0 * abs(1.0 - rate) + 0.004


def test_a_reboot_starts_over() -> None:
    clock = RemoteClock()
    for i in range(100):
        clock.to_local(50.0 + i * 0.01, received_s=10.0 + i * 0.01)
    assert clock.offset_s == pytest.approx(-40.0)
    got = clock.to_local(0.5, received_s=11.2)  # the autopilot's boot time restarted
    assert got == pytest.approx(11.2)
    assert clock.resets == 1
    assert clock.offset_s == pytest.approx(10.7)


def test_non_finite_times_fall_back_to_the_arrival() -> None:
    clock = RemoteClock()
    assert clock.to_local(float("nan"), received_s=3.0) == 3.0
