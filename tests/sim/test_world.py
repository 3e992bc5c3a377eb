"""Worlds: built-ins load, bad files are rejected naming the key and what is wrong with it,
geometry queries are exact, and the well-formedness check finds a broken world."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from ofpilot.sim.world import (
    BoxSpec,
    PaperSpec,
    PlaneSpec,
    RampSpec,
    StartSpec,
    TextureSpec,
    WaypointSpec,
    WorldError,
    WorldSpec,
    builtin_world_names,
    load_world,
    parse_world_toml,
    world_problems,
)

MINIMAL = """
name = "mini"
[textures.t]
kind = "noise"
[[waypoints]]
north_m = 5.0
east_m = 0.0
up_m = 1.5
[[boxes]]
min_m = [2.0, -1.0, 0.0]
max_m = [3.0, 1.0, 2.0]
texture = "t"
"""


def test_the_papers_maps_are_built_in() -> None:
    names = builtin_world_names()
    for n in ("l-shape", "t-junction", "ramp", "complex"):
        assert n in names
        w = load_world(n)
        assert w.name == n
        assert w.solids
        assert w.waypoints


def test_a_world_file_loads_by_path(tmp_path: Path) -> None:
    f = tmp_path / "mini.toml"
    f.write_text(MINIMAL)
    w = load_world(f)
    assert w.name == "mini"
    assert w.source_text == MINIMAL


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (lambda s: s.replace('texture = "t"', 'texture = "nope"'), r"boxes\.0\.texture"),
        (lambda s: s.replace("max_m = [3.0, 1.0, 2.0]", "max_m = [1.0, 1.0, 2.0]"), r"boxes\.0"),
        (lambda s: s.replace('kind = "noise"', 'kind = "marble"'), r"textures\.t\.kind"),
        (lambda s: s + "time_limit_s = -3\n", r"time_limit_s"),
        (lambda s: s.replace("up_m = 1.5", 'up_m = "high"'), r"waypoints\.0\.up_m"),
        (
            lambda s: s.replace('texture = "t"', 'texture = "t"\ncolour = "red"'),
            r"boxes\.0\.colour",
        ),
        (lambda s: s.replace("max_m = [3.0, 1.0, 2.0]", "max_m = [3.0, 1.0]"), r"boxes\.0\.max_m"),
        (lambda s: s.split("[[waypoints]]")[0] + s.split("up_m = 1.5")[1], r"waypoints"),
    ],
)
def test_invalid_world_names_the_field(edit: object, field: str) -> None:
    text = edit(MINIMAL)  # type: ignore[operator]
    with pytest.raises(WorldError, match=field):
        parse_world_toml(text, origin="bad.toml")


def test_not_toml_and_missing_file_are_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(WorldError, match="not valid TOML"):
        parse_world_toml("name = [", origin="x.toml")
    with pytest.raises(WorldError, match="no such world"):
        load_world(tmp_path / "absent.toml")
    with pytest.raises(WorldError, match="no such world"):
        load_world("no-such-built-in")


def test_distance_to_walls_floor_and_inside() -> None:
    w = load_world("l-shape")
    # Corridor centre, 1.5 m above the floor, 1.5 m from both side walls.
    assert w.distance_m(0.0, 0.0, -1.5) == pytest.approx(1.5)
    assert w.distance_m(0.0, 1.0, -1.5) == pytest.approx(0.5)
    assert w.distance_m(0.0, 0.0, -0.3) == pytest.approx(0.3)  # floor
    assert w.distance_m(0.0, 1.6, -1.5) == pytest.approx(-0.1)  # inside the east wall
    # Next to the inner corner (1.5, 10.5): distance is to the edge, diagonally.
    assert w.distance_m(11.0, 1.0, -1.5) == pytest.approx(math.hypot(0.5, 0.5))


def test_ramp_distance_is_perpendicular_to_the_slope() -> None:
    w = load_world("ramp")
    slope = math.atan2(1.4, 6.0)
    # Mid-ramp (north 6): surface at up 0.7; a point 0.5 m above it is 0.5 cos(slope) away.
    assert w.distance_m(6.0, 0.0, -1.2) == pytest.approx(0.5 * math.cos(slope), abs=1e-9)
    assert w.distance_m(12.0, 0.0, -1.5) == pytest.approx(0.1)  # over the plateau (up 1.4)


@pytest.mark.parametrize("name", builtin_world_names())
def test_compiled_distance_equals_the_numpy_reference_to_the_bit(name: str) -> None:
    w = load_world(name)
    lo, hi = w.bounds_ned()
    rng = np.random.default_rng(7)
    points = rng.uniform(lo - 1.0, hi + 1.0, size=(300, 3))
    for n, e, d in points:
        assert w.distance_m(n, e, d) == w.distance_reference_m(n, e, d)
    assert math.isnan(w.distance_m(math.nan, 0.0, -1.0))


def test_start_distribution_is_seeded_and_has_the_protocol_spread() -> None:
    w = load_world("l-shape")
    a = w.sample_start(np.random.default_rng(7))
    b = w.sample_start(np.random.default_rng(7))
    assert a == b
    rng = np.random.default_rng(0)
    draws = np.array(
        [[s.north_m, s.east_m, s.down_m] for s in (w.sample_start(rng) for _ in range(4000))]
    )
    assert draws[:, 0].std() == pytest.approx(1.0, rel=0.08)  # x ~ N(0, 1^2), along the yaw
    assert draws[:, 1].std() == pytest.approx(0.3, rel=0.08)  # y ~ N(0, 0.3^2)
    assert np.all(draws[:, 2] == -1.5)
    ramp = load_world("ramp")
    z = np.array([-ramp.sample_start(rng).down_m for _ in range(4000)])
    assert z.mean() == pytest.approx(1.5, abs=0.03)
    assert z.std() == pytest.approx(0.3, rel=0.08)


def test_the_top_view_outlines_the_solids() -> None:
    w = parse_world_toml(MINIMAL)
    (top,) = w.top_view_polygons()
    assert sorted(top) == sorted([(2.0, -1.0), (3.0, -1.0), (3.0, 1.0), (2.0, 1.0)])
    yawed = parse_world_toml(MINIMAL.replace('texture = "t"', 'texture = "t"\nyaw_deg = 45.0'))
    (poly,) = yawed.top_view_polygons()
    assert len(poly) == 4
    assert max(e for _, e in poly) == pytest.approx(1.5 / math.sqrt(2))


# -- well-formedness checks catch broken worlds ------------------------------------------------

ROOM = """
name = "room"
collision_radius_m = 0.5
[start]
north_m = 0.0
up_m = 1.5
sd_y_m = 0.2
[textures.t]
kind = "noise"
[[waypoints]]
north_m = 8.0
east_m = 0.0
up_m = 1.5
acceptance_radius_m = 0.5
[[planes]]
kind = "floor"
up_m = 0.0
texture = "t"
[[planes]]
kind = "ceiling"
up_m = 3.0
texture = "t"
[[boxes]]
name = "west"
min_m = [-2.0, -2.2, 0.0]
max_m = [10.0, -2.0, 3.0]
texture = "t"
[[boxes]]
name = "east"
min_m = [-2.0, 2.0, 0.0]
max_m = [10.0, 2.2, 3.0]
texture = "t"
[[boxes]]
name = "south"
min_m = [-2.2, -2.2, 0.0]
max_m = [-2.0, 2.2, 3.0]
texture = "t"
[[boxes]]
name = "north"
min_m = [10.0, -2.2, 0.0]
max_m = [10.2, 2.2, 3.0]
texture = "t"
"""

CROSS_WALL = """
[[boxes]]
name = "cross wall"
min_m = [4.0, -2.0, 0.0]
max_m = [4.2, {gap_west}, 3.0]
texture = "t"
[[boxes]]
name = "cross wall"
min_m = [4.0, {gap_east}, 0.0]
max_m = [4.2, 2.0, 3.0]
texture = "t"
"""


def test_a_sound_room_has_no_problems() -> None:
    assert world_problems(parse_world_toml(ROOM)) == []


@pytest.mark.parametrize(
    ("edit", "problem"),
    [
        (
            lambda s: s.replace("north_m = 0.0\nup_m = 1.5", "north_m = 0.0\nup_m = 0.3"),
            r"start mean pose \(north 0.00, east 0.00, up 0.30 m\) is 0.30 m from a surface",
        ),
        (lambda s: s.replace("sd_y_m = 0.2", "sd_y_m = 0.8"), r"start \+2 SD in y"),
        (
            lambda s: s.replace("north_m = 8.0\neast_m = 0.0", "north_m = 8.0\neast_m = 1.9"),
            "waypoint 0.*acceptance radius",
        ),
        (
            lambda s: s + CROSS_WALL.format(gap_west=-0.4, gap_east=0.4),  # 0.8 m gap
            "waypoint 0.*not reachable",
        ),
    ],
)
def test_world_problems_name_what_is_wrong(edit: object, problem: str) -> None:
    problems = world_problems(parse_world_toml(edit(ROOM)))  # type: ignore[operator]
    assert problems
    assert re.search(problem, problems[0]), problems


def test_a_gap_wider_than_the_collision_boundaries_is_reachable() -> None:
    w = parse_world_toml(ROOM + CROSS_WALL.format(gap_west=-0.8, gap_east=0.8))  # 1.6 m
    assert world_problems(w) == []


def test_vectorised_distance_agrees_with_the_point_query() -> None:
    rng = np.random.default_rng(1)
    for name in ("ramp", "clutter", "complex"):
        w = load_world(name)
        lo, hi = w.bounds_ned()
        pts = rng.uniform(lo, hi, size=(300, 3))
        expected = [w.distance_m(*p) for p in pts]
        np.testing.assert_allclose(w.distances_m(pts), expected, rtol=0, atol=1e-12)


# -- the file format's error messages ------------------------------------------------------------

ONE_FLOOR = """
name = "mini"
[textures.t]
kind = "noise"
[[waypoints]]
north_m = 5.0
east_m = 0.0
up_m = 1.5
[[planes]]
kind = "floor"
up_m = 0.0
texture = "t"
"""


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda s: s.replace('name = "mini"\n', ""), r"name: required key missing: The world's"),
        (lambda s: s.replace('name = "mini"', 'name = ""'), r"name: a world name is one line"),
        (lambda s: s.replace('name = "mini"', 'name = "a\\nb"'), r"name: a world name is one"),
        (lambda s: s.replace('name = "mini"', "name = 3"), r"name: Input should be a valid str"),
        (
            lambda s: s.replace('texture = "t"\n', ""),
            r"planes\.0\.texture: required key missing: Name of a \[textures\.NAME\] table",
        ),
        (
            lambda s: s.replace('texture = "t"', 'texture = "stone"'),
            r"planes\.0\.texture: unknown texture 'stone': define it as \[textures\.stone\] "
            r"\(defined: t\)",
        ),
        (
            lambda s: s.replace('kind = "floor"', 'kind = "wall"'),
            r"planes\.0\.kind: Input should be 'floor' or 'ceiling'",
        ),
        (
            lambda s: s.replace("[textures.t]\n", "[textures.t]\nsize_m = 2\n"),
            r"textures\.t\.size_m: unknown key; \[textures\.t\] takes kind, scale_m, seed",
        ),
        (
            lambda s: s + "[start]\nnorth = 1.0\n",
            r"start\.north: unknown key; \[start\] takes north_m, east_m, up_m, yaw_deg",
        ),
        (
            lambda s: s + "[[box]]\n",
            r"box: unknown key; the top level takes name, description, time_limit_s",
        ),
        (
            lambda s: s.replace(
                "[[planes]]\nkind",
                '[[boxes]]\ncenter_m = [1, 0, 1]\ntexture = "t"\n[[planes]]\nkind',
            ),
            r"boxes\.0: give either center_m \+ size_m or min_m \+ max_m",
        ),
        (
            lambda s: s.replace('[[planes]]\nkind = "floor"\nup_m = 0.0\ntexture = "t"\n', ""),
            r"\(file\): a world needs at least one \[\[boxes\]\], \[\[ramps\]\] or \[\[planes\]\]",
        ),
    ],
)
def test_a_bad_world_file_gets_a_message_naming_the_key(edit: object, message: str) -> None:
    text = edit(ONE_FLOOR)  # type: ignore[operator]
    with pytest.raises(WorldError) as err:
        parse_world_toml(text, origin="bad.toml")
    assert re.search(r"bad\.toml: " + message, str(err.value)), str(err.value)


def test_every_key_has_a_description() -> None:
    for model in (WorldSpec, TextureSpec, BoxSpec, RampSpec, PlaneSpec, StartSpec, WaypointSpec):
        for key, info in model.model_fields.items():
            assert info.description, f"{model.__name__}.{key}"
    assert all(info.description for info in PaperSpec.model_fields.values())
