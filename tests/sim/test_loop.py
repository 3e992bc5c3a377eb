"""Closed-loop flights through the real flow and guidance: short, seeded, deterministic."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ofpilot.sim.config import SimConfig, load_sim_config
from ofpilot.sim.loop import RunResult, Status, _sensor, run_flight, times_real_time
from ofpilot.sim.world import StartPose, load_world, parse_world_toml

CFG = load_sim_config()

# A 4 m wide corridor closed by a wall 9 m ahead; the goal lies straight on, behind the wall,
# so the waypoint term pulls the vehicle into the wall and only the frontal strategy can turn.
WALL_AHEAD = """
name = "wall-ahead"
time_limit_s = 20.0
collision_radius_m = 0.499
[textures.brick]
kind = "brick"
seed = 5
[textures.floor]
kind = "noise"
scale_m = 0.15
seed = 6
[[waypoints]]
north_m = 14.0
east_m = 0.0
up_m = 1.5
[[planes]]
kind = "floor"
up_m = 0.0
texture = "floor"
[[planes]]
kind = "ceiling"
up_m = 3.0
texture = "floor"
[[boxes]]
name = "wall ahead"
min_m = [9.0, -6.0, 0.0]
max_m = [9.2, 6.0, 3.0]
texture = "brick"
[[boxes]]
min_m = [-3.0, -6.2, 0.0]
max_m = [9.2, -6.0, 3.0]
texture = "brick"
[[boxes]]
min_m = [-3.0, 6.0, 0.0]
max_m = [9.2, 6.2, 3.0]
texture = "brick"
"""


def _goal_distance(world_name: str, north_m: float, east_m: float) -> float:
    g = load_world(world_name).waypoints[-1]
    return math.hypot(g.north_m - north_m, g.east_m - east_m)


@pytest.mark.parametrize("world", ["l-shape", "t-junction", "ramp", "complex"])
def test_short_flights_make_progress_and_rarely_collide(world: str) -> None:
    w = load_world(world)
    # Three seeded flights of the default vehicle (PX4 SIH's model, its noise included). The
    # complex map flies ~71 % of its seeds in lockstep (docs/tuning.md): one early collision
    # in three is the law's, not the loop's; two would not be.
    collisions = 0
    for seed in (1, 2, 3):
        r = run_flight(w, seed=seed, config=CFG, time_limit_s=9.0)
        if r.status is Status.COLLISION:
            collisions += 1
        else:
            assert r.min_distance_m > w.collision_radius_m
        tr = r.trajectory
        before = _goal_distance(world, tr[0, 1], tr[0, 2])
        after = _goal_distance(world, tr[-1, 1], tr[-1, 2])
        assert before - after > 3.0, seed  # 3 m closer to the goal in 9 s at 1 m/s
        assert r.hold_ticks == 0
    assert collisions <= 1


def test_same_world_seed_and_config_give_the_same_trajectory() -> None:
    w = load_world("t-junction")
    a = run_flight(w, seed=11, config=CFG, time_limit_s=5.0)
    b = run_flight(w, seed=11, config=CFG, time_limit_s=5.0)
    assert np.array_equal(a.trajectory, b.trajectory)
    assert a.ticks == b.ticks
    c = run_flight(w, seed=12, config=CFG, time_limit_s=5.0)
    assert not np.array_equal(a.trajectory[0], c.trajectory[0])  # another start pose


def test_wall_ahead_hands_over_to_the_frontal_strategy_before_the_collision_boundary() -> None:
    w = parse_world_toml(WALL_AHEAD)
    start = StartPose(north_m=0.0, east_m=0.0, down_m=-1.5, yaw_rad=0.0)
    r = run_flight(w, seed=0, config=CFG, start=start)
    tr = r.trajectory
    frontal = [tk for tk in r.ticks if not tk.held and tk.sigma_eta > 0.5]
    assert frontal, f"sigma_eta never exceeded 0.5: {[tk.sigma_eta for tk in r.ticks]}"
    t_take_over = frontal[0].time_s
    until = tr[tr[:, 0] <= t_take_over]
    assert until[:, 5].min() > w.collision_radius_m
    # The wall's face is at north 9 m: the frontal strategy took over with room to turn.
    assert 9.0 - until[-1, 1] > 2 * w.collision_radius_m
    # ...and it turns the vehicle: within two ticks the heading is off the wall's normal.
    after = tr[(tr[:, 0] > t_take_over) & (tr[:, 0] <= t_take_over + 2.0)]
    assert np.abs(after[:, 4]).max() > 0.3


def test_the_wall_ahead_ticks_guidance_on_the_samples_that_see_it() -> None:
    # guidance.onset_tick: a frontal turn can start off the 1 Hz grid, on the flow samples
    # that see the wall, and the period restarts there; switched off, every tick is on it.
    # The L's far wall, with the shipped defaults (in WALL_AHEAD's symmetric box the wall's
    # EOF crosses on a grid tick since the 0.05 deadband).
    w = load_world("l-shape")
    grid = CFG.with_overrides({"guidance": {"onset_tick": False}})
    off = run_flight(w, seed=0, config=grid)
    assert all(abs(tk.time_s - round(tk.time_s)) < 1e-9 for tk in off.ticks)
    ticks = run_flight(w, seed=0, config=CFG).ticks
    onsets = [i for i, tk in enumerate(ticks) if abs(tk.time_s - round(tk.time_s)) > 1e-6]
    assert onsets, [tk.time_s for tk in ticks]
    first = onsets[0]
    assert ticks[first].sigma_eta > 0.5, ticks[first]
    assert ticks[first - 1].sigma_eta < 0.5, ticks[first - 1]
    assert ticks[first + 1].time_s - ticks[first].time_s == pytest.approx(1.0)


def test_collision_is_detected_and_ends_the_flight() -> None:
    w = parse_world_toml(WALL_AHEAD)
    blind = CFG.with_overrides(
        {
            "guidance": {
                "k_p_rl": 0.0,
                "k_d_rl": 0.0,
                "k_p_eta": 0.0,
                "k_d_eta": 0.0,
                "yaw_rate_compensator": False,
            }
        }
    )
    start = StartPose(north_m=5.0, east_m=0.0, down_m=-1.5, yaw_rad=0.0)
    r = run_flight(w, seed=0, config=blind, start=start)
    assert r.status is Status.COLLISION
    assert r.min_distance_m < w.collision_radius_m
    assert r.trajectory[-1, 1] > 8.0  # it got to the wall at north 9
    assert r.flight_time_s < w.time_limit_s


def test_reprojection_keeps_the_cruise_speed_and_eq30_alone_does_not() -> None:
    # Over four seeds: one seed's 3 s of hover wander moves its mean speed by 0.05-0.1 m/s.
    w = load_world("l-shape")
    start = StartPose(north_m=-2.0, east_m=0.0, down_m=-1.5, yaw_rad=0.0)
    off_cfg = CFG.with_overrides({"sim": {"reproject_setpoints": False}})

    def speed(cfg: SimConfig) -> float:
        runs = [run_flight(w, seed=s, config=cfg, start=start, time_limit_s=6.0) for s in range(4)]
        return float(np.mean([r.trajectory[r.trajectory[:, 0] > 3.0, 6].mean() for r in runs]))

    speed_on, speed_off = speed(CFG), speed(off_cfg)
    assert speed_on == pytest.approx(CFG.guidance.cruise_speed_m_s, rel=0.15)
    assert speed_off < 0.85 * speed_on


def test_rates_must_divide_the_physics_rate() -> None:
    with pytest.raises(ValueError, match=r"camera\.fps_hz"):
        SimConfig.model_validate({"camera": {"fps_hz": 7.0}})


def test_white_walls_trip_the_texture_gate_and_the_vehicle_holds() -> None:
    # Plain white walls, floor and ceiling (paper §6): no gradient energy, so zero flow would
    # read as "no obstacle". With the gate the vehicle holds; without it, it flies on blind.
    white = WALL_AHEAD.replace('kind = "brick"', 'kind = "noise"\ncontrast = 0.01').replace(
        "scale_m = 0.15", "scale_m = 0.15\ncontrast = 0.01"
    )
    w = parse_world_toml(white)
    start = StartPose(north_m=0.0, east_m=0.0, down_m=-1.5, yaw_rad=0.0)
    gated = run_flight(w, seed=0, config=CFG, start=start, time_limit_s=6.0)
    assert gated.hold_reasons.get("texture below gate", 0) >= 4
    assert gated.path_length_m < 1.0
    blind_cfg = CFG.with_overrides({"guidance": {"texture_gate": False}})
    blind = run_flight(w, seed=0, config=blind_cfg, start=start, time_limit_s=6.0)
    assert blind.hold_ticks == 0
    assert blind.path_length_m > 3.0


@pytest.mark.parametrize(
    ("flight_s", "wall_s", "text"),
    [
        (30.0, 1.5, "20x real time"),
        (30.0, 12.0, "2.5x real time"),
        (30.0, 80.0, "0.38x real time"),  # a loaded machine: slower than real time, not "0x"
        (30.0, 0.0, "too fast to time"),
    ],
)
def test_the_summary_line_says_how_fast_the_flight_ran(
    flight_s: float, wall_s: float, text: str
) -> None:
    result = RunResult(
        world="l-shape",
        seed=0,
        status=Status.GOAL,
        flight_time_s=flight_s,
        min_distance_m=0.8,
        collision_radius_m=0.5,
        start=StartPose(0.0, 0.0, -1.5, 0.0),
        trajectory=np.zeros((0, 7)),
        ticks=(),
        u_turns=0,
        yaw_rate_sign_changes_per_min=0.0,
        path_length_m=24.0,
        wall_time_s=wall_s,
        frames=0,
    )
    assert result.summary().endswith(", " + text)
    assert times_real_time(result.real_time_factor) == text


@pytest.mark.parametrize(("noise_sd", "brightness_sd"), [(2.0, 0.05), (2.0, 0.0), (0.0, 0.3)])
def test_sensor_effects_equal_the_numpy_passes_to_the_bit(
    noise_sd: float, brightness_sd: float
) -> None:
    image = np.random.default_rng(0).integers(0, 256, (120, 160), dtype=np.uint8)
    for seed in range(3):
        drawn = np.random.default_rng(seed)
        got = _sensor(image, drawn, noise_sd, brightness_sd)
        rng = np.random.default_rng(seed)
        gain = 1.0 + (rng.normal(0.0, brightness_sd) if brightness_sd > 0 else 0.0)
        out = image.astype(np.float32) * np.float32(gain)
        if noise_sd > 0:
            out += rng.normal(0.0, noise_sd, size=image.shape).astype(np.float32)
        expected = np.clip(out + 0.5, 0, 255).astype(np.uint8)
        assert np.array_equal(got, expected)
        assert drawn.bit_generator.state == rng.bit_generator.state  # the next frame's too
