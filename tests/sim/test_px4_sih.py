"""``sim.autopilot = "px4-sih"``: the simulator flies PX4's cascade with SIH's hover wander and
attitude jitter (the fake autopilot's PX4 vehicle), so the lockstep table can predict real
flights against PX4 SIH."""

from __future__ import annotations

import math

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


def _hover(seconds: float, seed: int = 2) -> dict[str, np.ndarray]:
    """PX4's cascade holding a fixed target with SIH's noise, as the loop flies it: the
    controller holds its estimate, the truth moves by the estimate's error."""
    from dataclasses import replace

    from ofpilot.sim.vehicle import (
        PX4_SIH_NOISE,
        PX4_SIH_VEHICLE,
        HoverNoise,
        TruthState,
        step,
    )

    dt = 0.01
    hover = HoverNoise(PX4_SIH_NOISE, seed=seed)
    tr = TruthState(0.0, 0.0, 0.0, -1.5)
    target = tr.hold_setpoint()
    out: dict[str, list[float]] = {k: [] for k in ("true_e", "est_e", "true_ve", "est_ve")}
    for _ in range(int(seconds / dt)):
        w = hover.step(dt)
        pn, pe = w.position_error_ned(tr.yaw_rad)
        sp = replace(target, north_m=target.north_m + pn, east_m=target.east_m + pe)
        tr = step(tr, sp, dt, PX4_SIH_VEHICLE, velocity_error=w.velocity_error_ned(tr.yaw_rad))
        est = w.estimated(tr)
        out["true_e"].append(tr.east_m)
        out["est_e"].append(est.east_m)
        out["true_ve"].append(tr.ve_m_s)
        out["est_ve"].append(est.ve_m_s)
    return {k: np.asarray(v) for k, v in out.items()}


def test_px4_sih_velocity_estimate_errs_as_recorded_and_the_vehicle_moves_by_it() -> None:
    h = _hover(120.0)
    v_err = h["true_ve"] - h["est_ve"]
    p_err = h["true_e"] - h["est_e"]
    # Recorded on PX4 SIH (66 daemon flights on relayed truth): 0.17 m/s and 0.10 m SD to
    # the right (east at yaw 0).
    assert 0.12 < float(np.std(v_err)) < 0.22
    assert 0.06 < float(np.std(p_err)) < 0.14
    # The truth wanders more than the estimate the controller holds: by the error it cannot see.
    assert float(np.std(h["true_e"])) > 1.2 * float(np.std(h["est_e"]))


def test_the_lockstep_hold_wanders_from_rest_not_from_a_step_at_the_engage() -> None:
    # The daemon's first hold is the pose the vehicle reports at rest: the hold's wander
    # (0.25 m SD a side, 4 s correlation) must grow from there, not begin as a step of the
    # held point that the vehicle then flies within a second.
    from ofpilot.sim.vehicle import PX4_SIH_NOISE, HoverNoise

    starts, later = [], []
    for seed in range(200):
        rest = HoverNoise(PX4_SIH_NOISE, seed=seed, wander_from_rest=True)
        first = rest.step(0.01)
        starts.append(math.hypot(first.north_m, first.east_m))
        for _ in range(3000):  # 30 s: as wide as the stationary wander by then
            w = rest.step(0.01)
        later.append(w.east_m)
        same = HoverNoise(PX4_SIH_NOISE, seed=seed)
        other = same.step(0.01)
        assert (other.roll_rad, other.v_err_right_m_s) == (first.roll_rad, first.v_err_right_m_s)
        assert math.hypot(other.north_m, other.east_m) > 0.0
    assert max(starts) < 0.01
    assert 0.18 < float(np.std(later)) < 0.32


def test_a_start_near_a_wall_is_not_stepped_into_it() -> None:
    # L seed 13 starts 0.58 m from the west wall (boundary 0.499 m): the wander's first value
    # used to move it 0.1 m west in 0.55 s, a collision 0.7 s in, before any guidance.
    cfg = SimConfig().with_overrides({"sim": {"autopilot": "px4-sih"}})
    r = run_flight(load_world("l-shape"), seed=13, config=cfg, time_limit_s=2.0)
    assert r.status.value != "collision"
    assert r.min_distance_m > 0.53
