"""The fake's vehicle on its own: the estimate's error, a takeoff, the land detector, stepped by
hand through time (no sockets, no MAVLink)."""

from __future__ import annotations

import math

import pytest

from ofpilot.fakeap.autopilot import COPTER_DEFAULT_PARAMS, PX4_DEFAULT_PARAMS
from ofpilot.fakeap.vehicle import PX4_LAND_DETECT_S, EstimateError, Vehicle
from ofpilot.sim.vehicle import TruthState, VehicleParams

DT = 0.01


def vehicle(personality: str = "px4", **estimate: object) -> Vehicle:
    params = PX4_DEFAULT_PARAMS if personality == "px4" else COPTER_DEFAULT_PARAMS
    return Vehicle(
        VehicleParams(),
        personality=personality,  # type: ignore[arg-type]
        autopilot_params=dict(params),
        start=TruthState(0.0, 1.0, 2.0, 0.0),
        estimate=EstimateError(seed=4, **estimate),  # type: ignore[arg-type]
    )


def steps(
    v: Vehicle, t0: float, t1: float, *, mode: str, armed: bool = True, until_done: bool = False
) -> list[bool]:
    """Step ``v`` from ``t0`` to ``t1`` (or until it says a takeoff is done)."""
    done: list[bool] = []
    for k in range(round((t1 - t0) / DT)):
        done.append(v.step(DT, t0 + k * DT, armed=armed, mode=mode))
        if until_done and done[-1]:
            break
    return done


def test_the_estimate_is_the_truth_plus_the_offset_and_the_z_wander_and_noise_per_report() -> None:
    v = vehicle(offset_m=(0.5, -0.2, 0.1), z_wander_m=0.3, z_wander_period_s=40.0, noise_m=0.05)
    n, e, _, _ = v.reported_pose(0.0)
    assert (n, e) == pytest.approx((1.5, 1.8))
    downs = [v.reported_pose(t)[2] for t in range(0, 40)]
    assert max(downs) - min(downs) == pytest.approx(0.6, abs=0.02)  # +-0.3 m over a period
    assert min(downs) >= 0.1 - 0.3 - 1e-9
    draws = [v.reported_position(1.0) for _ in range(200)]
    assert len(set(draws)) == 200  # each report draws its own noise
    assert sum(p[0] for p in draws) / 200 == pytest.approx(v.reported_pose(1.0)[0], abs=0.01)


def test_a_takeoff_climbs_to_its_height_says_so_once_and_holds_there() -> None:
    v = vehicle(z_wander_m=0.0)
    v.armed_here()
    v.takeoff_down_m = v.ground_down_m - 1.5
    done = steps(v, 0.0, 6.0, mode="AUTO.TAKEOFF", until_done=True)
    assert done.count(True) == done[-1] == 1
    assert v.takeoff_down_m is None
    v.mode_entered("AUTO.LOITER")  # as the commander ends AUTO.TAKEOFF: Hold where it is
    steps(v, 6.0, 10.0, mode="AUTO.LOITER")
    assert v.truth.down_m == pytest.approx(-1.5, abs=0.1)
    assert (v.truth.north_m, v.truth.east_m) == pytest.approx((1.0, 2.0), abs=1e-6)
    assert v.land_detected_s is None


@pytest.mark.parametrize(
    ("personality", "after_s"), [("px4", PX4_LAND_DETECT_S), ("ardupilot", 0.0)]
)
def test_the_land_detector_says_on_ground_after_touchdown(personality: str, after_s: float) -> None:
    v = vehicle(personality, z_wander_m=0.0)
    v.armed_here()
    v.takeoff_down_m = -1.0
    steps(v, 0.0, 4.0, mode="AUTO.TAKEOFF" if personality == "px4" else "GUIDED", until_done=True)
    assert v.land_detected_s is None
    steps(v, 4.0, 15.0, mode="AUTO.LAND" if personality == "px4" else "LAND")
    assert v.on_ground()
    assert v.landed_since_s is not None
    assert v.land_detected_s == pytest.approx(v.landed_since_s + after_s, abs=DT)


def test_disarmed_it_stands_still_and_level() -> None:
    v = vehicle()
    steps(v, 0.0, 1.0, mode="OFFBOARD", armed=False)
    tr = v.truth
    assert (tr.north_m, tr.east_m, tr.down_m, tr.vn_m_s, tr.roll_rad) == (1.0, 2.0, 0.0, 0.0, 0.0)
    assert math.isclose(tr.time_s, 0.99)
