"""The built-in world library: every world parses, is well formed, shows texture from its start,
and is what its description says; the README's world-file section is complete and its example
flies."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from ofpilot.commands.sim import PAPER_WORLDS
from ofpilot.flow.frames import prepare_frame
from ofpilot.flow.sample import FlowEstimator
from ofpilot.messages import BodyRates
from ofpilot.sim.config import load_sim_config
from ofpilot.sim.render import Renderer
from ofpilot.sim.world import (
    BoxSpec,
    PlaneSpec,
    RampSpec,
    StartSpec,
    TextureSpec,
    WaypointSpec,
    World,
    WorldSpec,
    builtin_world_names,
    load_world,
    world_problems,
)

CFG = load_sim_config()
WORLDS = builtin_world_names()
LIBRARY = [w for w in WORLDS if w not in PAPER_WORLDS]
README = Path(__file__).resolve().parents[2] / "README.md"


def _texture_fractions(
    world: World, *, north_m: float, east_m: float, up_m: float, yaw_rad: float
) -> tuple[float, float]:
    """Textured fractions of the horizontal window's left and right halves, as the flow step
    measures them on two frames 1/8 s apart flying straight on at 1 m/s."""
    mount = math.radians(CFG.camera.mount_pitch_deg)
    renderer = Renderer(world, intrinsics=CFG.intrinsics(), mount_pitch_rad=mount)
    estimator = FlowEstimator(CFG.flow, CFG.intrinsics(), mount_pitch_rad=mount)
    dt = 1.0 / CFG.camera.fps_hz
    sample = None
    for k in range(2):
        image = renderer.render(
            north_m=north_m + k * dt * math.cos(yaw_rad),
            east_m=east_m + k * dt * math.sin(yaw_rad),
            down_m=-up_m,
            roll_rad=0.0,
            pitch_rad=0.0,
            yaw_rad=yaw_rad,
        )
        prepared = prepare_frame(image, config=CFG.flow)
        sample = estimator.update(prepared, t_s=k * dt, body_rates=BodyRates(0.0, 0.0, 0.0))
    assert sample is not None
    return sample.figures.texture_left, sample.figures.texture_right


def _from_start(world: World) -> tuple[float, float]:
    s = world.mean_start()
    return _texture_fractions(
        world, north_m=s.north_m, east_m=s.east_m, up_m=-s.down_m, yaw_rad=s.yaw_rad
    )


def test_the_library_holds_the_papers_maps_and_at_least_twelve_more() -> None:
    assert set(PAPER_WORLDS) <= set(WORLDS)
    assert len(LIBRARY) >= 12


@pytest.mark.parametrize("name", WORLDS)
def test_builtin_world_parses_and_is_named_after_its_file(name: str) -> None:
    w = load_world(name)
    assert w.name == name
    assert w.spec.description
    assert w.time_limit_s > 0
    if name in LIBRARY:
        assert w.collision_radius_m == 0.499  # 1.5 x half the vehicle's 0.665 m width


@pytest.mark.parametrize("name", WORLDS)
def test_builtin_world_is_well_formed(name: str) -> None:
    w = load_world(name)
    s = w.mean_start()
    assert w.distance_m(s.north_m, s.east_m, s.down_m) > w.collision_radius_m
    # Spread of the start, waypoints in free space, goal connected to the start.
    assert world_problems(w) == []


@pytest.mark.parametrize("name", WORLDS)
def test_builtin_world_shows_texture_from_its_start(name: str) -> None:
    left, right = _from_start(load_world(name))
    # Both halves of the horizontal window above the guidance's texture gate.
    assert min(left, right) >= CFG.guidance.min_texture_fraction


def _blocked(world: World, a: tuple[float, float, float], b: tuple[float, float, float]) -> bool:
    """Whether the straight segment a -> b (NED) passes through a collision boundary."""
    pts = np.linspace(a, b, 400)
    return bool((world.distances_m(pts) < world.collision_radius_m).any())


def _start_and_goal(world: World) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    s, g = world.mean_start(), world.waypoints[-1]
    return (s.north_m, s.east_m, s.down_m), (g.north_m, g.east_m, g.down_m)


@pytest.mark.parametrize(
    ("name", "blocked_at_cruise", "free_at_up_m"),
    [("beam-low", (9.2, 0.0), 2.1), ("beam-high", (9.2, 0.0), 0.9)],
)
def test_a_beam_blocks_the_cruise_height_and_leaves_a_way_over_or_under(
    name: str, blocked_at_cruise: tuple[float, float], free_at_up_m: float
) -> None:
    w = load_world(name)
    n, e = blocked_at_cruise
    assert w.distance_m(n, e, -1.5) < w.collision_radius_m
    assert w.distance_m(n, e, -free_at_up_m) > w.collision_radius_m


@pytest.mark.parametrize("name", ["off-centre-opening", "dead-end", "pillar-field", "clutter"])
def test_the_straight_line_to_the_goal_is_blocked(name: str) -> None:
    w = load_world(name)
    assert _blocked(w, *_start_and_goal(w))


def test_a_pillar_stands_dead_ahead_in_the_pillar_field() -> None:
    w = load_world("pillar-field")
    assert w.distance_m(5.0, 0.0, -1.5) < 0  # inside the first row's middle pillar
    assert min(min(s.half_m[:2]) for s in w.solids if s.name.startswith("pillar")) == 0.2


def test_the_goal_of_the_dead_end_lies_behind_the_start_route() -> None:
    w = load_world("dead-end")
    start, goal = _start_and_goal(w)
    assert goal[0] > start[0] + 10  # further north than the dead end 10 m ahead
    # The only way round is back past the start: the free space south of it is needed.
    assert world_problems(w) == []
    closed = w.spec.model_copy(
        update={
            "boxes": [
                *w.spec.boxes,
                BoxSpec(min_m=[-5.0, -1.5, 0.0], max_m=[-4.8, 1.5, 3.0], texture="brick"),
            ]
        }
    )
    assert any("not reachable" in p for p in world_problems(World(closed)))


def test_the_textureless_turn_faces_a_blank_wall_and_the_l_shape_does_not() -> None:
    pose = dict(north_m=11.5, east_m=0.0, up_m=1.5, yaw_rad=0.0)  # 2 m before the corner wall
    blank = _texture_fractions(load_world("textureless-turn"), **pose)
    brick = _texture_fractions(load_world("l-shape"), **pose)
    assert max(blank) < CFG.guidance.min_texture_fraction
    assert min(brick) > 0.5


def test_the_low_texture_corridor_is_above_the_gate_but_far_below_the_l_shape() -> None:
    low = _from_start(load_world("low-texture"))
    full = _from_start(load_world("l-shape"))
    assert min(low) >= CFG.guidance.min_texture_fraction
    assert max(low) < 0.5 * min(full)


def test_left_and_right_corners_mirror_the_l_shape() -> None:
    l_shape, left, right = (load_world(n) for n in ("l-shape", "left-corner", "right-corner"))
    rng = np.random.default_rng(3)
    pts = np.column_stack(
        [rng.uniform(-4, 14, 300), rng.uniform(-2, 16, 300), rng.uniform(-2.9, -0.1, 300)]
    )
    mirrored = pts * [1, -1, 1]  # east -> west
    turned = np.column_stack([-pts[:, 1], pts[:, 0], pts[:, 2]])  # a quarter turn clockwise
    np.testing.assert_allclose(left.distances_m(mirrored), l_shape.distances_m(pts), atol=1e-9)
    np.testing.assert_allclose(right.distances_m(turned), l_shape.distances_m(pts), atol=1e-9)
    assert right.mean_start().yaw_rad == pytest.approx(math.pi / 2)


def test_the_2m_corridor_leaves_one_metre_of_free_space_across() -> None:
    w = load_world("corridor-2m")
    across = np.array([[0.0, e, -1.5] for e in np.linspace(-1.0, 1.0, 201)])
    free = across[w.distances_m(across) > w.collision_radius_m]
    assert free[:, 1].max() - free[:, 1].min() == pytest.approx(1.0, abs=0.02)


# -- the README lets a user write a world -------------------------------------------------------


def _readme_section(title: str) -> str:
    """The text under ``### title`` up to the next heading (lines in code blocks are not
    headings: TOML comments start with '#')."""
    lines = README.read_text(encoding="utf-8").splitlines()
    out: list[str] | None = None
    fenced = False
    for line in lines:
        if line.startswith("```"):
            fenced = not fenced
        heading = not fenced and re.match(r"#{1,3} ", line) is not None
        if out is not None and heading:
            break
        if out is not None:
            out.append(line)
        elif line == f"### {title}":
            out = []
    assert out is not None, f"README has no section '### {title}'"
    return "\n".join(out) + "\n"


def test_the_readme_names_every_key_of_a_world_file() -> None:
    section = _readme_section("Writing a world")
    for model in (WorldSpec, TextureSpec, BoxSpec, RampSpec, PlaneSpec, StartSpec, WaypointSpec):
        for key in model.model_fields:
            assert f"`{key}`" in section, f"README 'Writing a world' does not name `{key}`"
    for word in ("north", "east", "up", "metres", "degrees"):
        assert word in section


def test_the_readme_example_world_loads_and_is_well_formed(tmp_path: Path) -> None:
    section = _readme_section("Writing a world")
    m = re.search(r"```toml\n(.*?)```", section, flags=re.S)
    assert m, "README 'Writing a world' has no ```toml example"
    f = tmp_path / "example.toml"
    f.write_text(m.group(1))
    w = load_world(f)
    assert world_problems(w) == []
    assert min(_from_start(w)) >= CFG.guidance.min_texture_fraction
