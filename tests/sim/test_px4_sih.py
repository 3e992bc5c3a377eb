"""``sim.autopilot = "px4-sih"``: the simulator flies PX4's cascade with SIH's hover wander and
attitude jitter (the fake autopilot's PX4 vehicle), so the lockstep table can predict real
flights against PX4 SIH."""

from __future__ import annotations

import numpy as np

from ofpilot.sim.config import SimConfig
from ofpilot.sim.loop import run_flight
from ofpilot.sim.world import StartPose, load_world

START = StartPose(0.0, 0.0, -1.5, 0.0)


class _Telemetry:
    """Records what the loop reports (the recorder interface, telemetry only)."""

    def __init__(self) -> None:
        self.states: list = []

    def telemetry(self, state) -> None:  # type: ignore[no-untyped-def]
        self.states.append(state)

    def __getattr__(self, name: str):  # type: ignore[no-untyped-def]
        return lambda *a, **k: None


def _fly(autopilot: str, seed: int = 3) -> tuple[object, _Telemetry]:
    cfg = SimConfig().with_overrides({"sim": {"autopilot": autopilot}})
    rec = _Telemetry()
    r = run_flight(
        load_world("l-shape"), seed=seed, config=cfg, start=START, time_limit_s=4.0, recorder=rec
    )  # type: ignore[arg-type]
    return r, rec


def test_px4_sih_reports_the_jittering_attitude_of_a_real_px4() -> None:
    _, clean = _fly("kinematic")
    _, px4 = _fly("px4-sih")

    def hover_roll_rate_sd(rec: _Telemetry) -> float:
        # Before the first guidance tick (1 s): the vehicle hovers at its start.
        return float(np.std([s.roll_rate_rad_s for s in rec.states if s.time_s < 0.95]))

    assert hover_roll_rate_sd(clean) < 0.001
    assert 0.05 < hover_roll_rate_sd(px4) < 0.3  # PX4 SIH hovering: ~0.11 rad/s


def test_px4_sih_flights_are_seeded_and_repeatable() -> None:
    a, _ = _fly("px4-sih", seed=5)
    b, _ = _fly("px4-sih", seed=5)
    c, _ = _fly("px4-sih", seed=6)
    assert np.array_equal(a.trajectory, b.trajectory)  # type: ignore[attr-defined]
    assert not np.array_equal(a.trajectory, c.trajectory)  # type: ignore[attr-defined]
