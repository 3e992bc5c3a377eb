"""PositionVelocity: the vehicle's velocity from its reported positions."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from ofpilot.messages import VehicleState
from ofpilot.velocity import PositionVelocity


def at(t: float, n: float, e: float, d: float = -1.5, v: float = 9.0) -> VehicleState:
    """A state at ``t`` whose reported velocity (``v`` on every axis) is not its motion."""
    return VehicleState(
        time_s=t, north_m=n, east_m=e, down_m=d, vn_m_s=v, ve_m_s=v, vd_m_s=v,
        roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.0,
    )  # fmt: skip


def test_the_slope_of_the_positions_replaces_the_reported_velocity() -> None:
    pv = PositionVelocity(0.3)
    out = [pv.update(at(0.03 * k, 1.0 + 0.8 * 0.03 * k, -0.25 * 0.03 * k)) for k in range(20)]
    assert out[0].vn_m_s == 9.0  # too few positions yet: the reported velocity passes through
    last = out[-1]
    assert (last.vn_m_s, last.ve_m_s, last.vd_m_s) == pytest.approx((0.8, -0.25, 0.0), abs=1e-9)
    assert (last.north_m, last.east_m) == (out[-1].north_m, out[-1].east_m)


def test_noise_is_averaged_over_the_window() -> None:
    import random

    rng = random.Random(1)
    pv = PositionVelocity(0.3)
    errs = []
    for k in range(300):
        t = k / 30.0
        s = pv.update(at(t, 0.5 * t + rng.gauss(0.0, 0.01), 0.0))
        if k > 20:
            errs.append(s.vn_m_s - 0.5)
    rms = math.sqrt(sum(e * e for e in errs) / len(errs))
    assert rms < 0.12  # 1 cm of position noise: ~0.1 m/s, not the 0.4 m/s of a difference


def test_a_gap_or_a_step_back_in_time_starts_afresh() -> None:
    pv = PositionVelocity(0.3)
    for k in range(12):
        pv.update(at(0.03 * k, 0.03 * k, 0.0))
    assert pv.update(at(2.0, 5.0, 0.0)).vn_m_s == 9.0  # after 1.7 s without a position
    for k in range(12):
        pv.update(at(3.0 + 0.03 * k, 0.0, 0.03 * k))
    assert pv.update(at(1.0, 0.0, 0.0)).vn_m_s == 9.0  # time went back


def test_a_non_finite_state_passes_through_and_is_not_kept() -> None:
    pv = PositionVelocity(0.3)
    for k in range(12):
        pv.update(at(0.03 * k, 0.03 * k, 0.0))
    bad = replace(at(0.36, math.nan, 0.0), vn_m_s=math.nan)
    assert math.isnan(pv.update(bad).vn_m_s)
    assert pv.update(at(0.39, 0.39, 0.0)).vn_m_s == pytest.approx(1.0, abs=1e-9)


def test_window_must_be_positive() -> None:
    with pytest.raises(ValueError, match="window_s"):
        PositionVelocity(0.0)


@pytest.mark.parametrize(
    ("source", "kind", "from_positions"),
    [
        ("auto", "px4", True),
        ("auto", "ardupilot", False),
        ("position", "ardupilot", True),
        ("autopilot", "px4", False),
    ],
)
def test_the_link_publishes_the_velocity_its_setting_and_autopilot_call_for(
    source: str, kind: str, from_positions: bool
) -> None:
    from ofpilot.link.topic import TelemetryTopics

    class Link(TelemetryTopics):
        def __init__(self) -> None:
            super().__init__()
            self._use_position_velocity(source, 0.3)

        @property
        def kind(self) -> str:
            return kind

    link = Link()
    got: list[VehicleState] = []
    link._states.publish = got.append  # type: ignore[method-assign]
    for k in range(15):
        link._publish_state(at(0.03 * k, 0.5 * 0.03 * k, 0.0))
    assert got[-1].vn_m_s == (pytest.approx(0.5, abs=1e-9) if from_positions else 9.0)
