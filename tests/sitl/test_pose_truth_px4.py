"""``ofpilot sitl --pose truth`` against PX4 SIH (``PX4_DIR``; skipped with the reason
otherwise): the daemon relays SIH's ground truth back as external vision, PX4 flies with GPS
off, the ground station takes off in Takeoff mode, flies to the start pose and the operator
engages; from the engage on the estimate stays on the truth.

On its simulated GPS, PX4 SIH's estimate is 0.3-0.5 m off the truth horizontally, up to 1 m
in height and ~20 deg in heading (docs/realloop.md): the bounds below are far inside that.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from ofpilot.record.pose_error import log_pose_errors
from ofpilot.record.reader import LogReader
from ofpilot.sitl.autopilots import available
from ofpilot.sitl.flight import FlightSpec, fly

pytestmark = pytest.mark.sitl

INSTANCE = 6  # ports of its own (daemon 14546, ground station 14656)
HORIZONTAL_BOUND_M = 0.4
"""Largest estimate-minus-truth offset north or east from the engage on, m (measured: up to
0.30 over ten flights)."""
VERTICAL_BOUND_M = 0.3
"""Largest offset in height, m (measured: up to 0.18)."""
YAW_BOUND_DEG = 5.0
"""Largest heading offset, deg (measured: up to 3.2)."""


def test_a_flight_on_the_relayed_truth_engages_with_the_estimate_on_the_truth(
    tmp_path: Path,
) -> None:
    why = available("px4")
    if why:
        pytest.skip(f"px4: {why}")
    r = fly(
        FlightSpec(
            world="l-shape",
            seed=0,
            autopilot="px4",
            instance=INSTANCE,
            out_dir=tmp_path,
            pose="truth",
        )
    )
    assert r.error is None, r.error
    assert r.autopilot_pose == "truth"
    assert r.summary.status in ("goal", "collision", "timeout"), r.summary
    assert r.summary.flight_time_s > 1.0, "engaged and flown"
    assert math.isfinite(r.engage_altitude_m)
    assert r.engage_altitude_m > 1.0
    assert r.log_path is not None
    p = log_pose_errors(LogReader(r.log_path), from_engage=True)
    assert p["estimate_samples"] > 20, p
    assert p["truth_samples"] > 20, p
    worst = p["offset_max_m"]
    assert max(worst.north, worst.east) < HORIZONTAL_BOUND_M, worst
    assert worst.down < VERTICAL_BOUND_M, worst
    assert p["yaw_offset_deg"][2] < YAW_BOUND_DEG, p["yaw_offset_deg"]
