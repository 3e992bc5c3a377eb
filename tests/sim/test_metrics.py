"""U-turn count and yaw-rate jitter, the compensator comparison's figures."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ofpilot.sim.metrics import u_turn_count, yaw_rate_sign_changes_per_min


def test_a_corner_is_not_a_u_turn_and_turning_back_is() -> None:
    t = np.linspace(0, 30, 601)
    corner = np.clip((t - 10) / 5, 0, 1) * (math.pi / 2)
    assert u_turn_count(t, corner) == 0
    back = np.clip((t - 10) / 5, 0, 1) * math.pi
    assert u_turn_count(t, back) == 1
    twice = back + np.clip((t - 20) / 5, 0, 1) * -math.pi  # out and back again
    assert u_turn_count(t, twice) == 2


def test_slow_drift_over_a_long_time_is_not_a_u_turn() -> None:
    t = np.linspace(0, 120, 2401)
    assert u_turn_count(t, t * (math.pi / 120)) == 0  # 180 deg over 2 minutes


def test_u_turn_across_the_wrap() -> None:
    t = np.linspace(0, 10, 201)
    yaw = np.angle(np.exp(1j * (3.0 + t * 0.4)))  # wraps through +-pi, 4 rad in total
    assert u_turn_count(t, yaw) == 1


def test_jitter_counts_sign_changes_outside_the_deadband() -> None:
    assert yaw_rate_sign_changes_per_min([0.3, -0.3, 0.3, -0.3], 60.0) == 3
    assert yaw_rate_sign_changes_per_min([0.3, 0.01, -0.01, 0.3], 30.0) == 0
    assert yaw_rate_sign_changes_per_min([0.3, -0.2], 30.0) == pytest.approx(2.0)


def test_mismatched_shapes_raise() -> None:
    with pytest.raises(ValueError, match="same shape"):
        u_turn_count(np.zeros(3), np.zeros(4))
