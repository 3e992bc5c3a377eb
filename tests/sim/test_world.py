"""Worlds: built-ins load, bad files are rejected naming the field, geometry queries are exact."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from ofpilot.sim.world import WorldError, builtin_world_names, load_world, parse_world_toml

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


def test_top_and_side_views_outline_the_solids() -> None:
    w = parse_world_toml(MINIMAL)
    (top,) = w.top_view_polygons()
    assert sorted(top) == sorted([(2.0, -1.0), (3.0, -1.0), (3.0, 1.0), (2.0, 1.0)])
    (side,) = w.side_view_polygons()
    assert sorted(side) == sorted([(2.0, 0.0), (3.0, 0.0), (3.0, 2.0), (2.0, 2.0)])
    yawed = parse_world_toml(MINIMAL.replace('texture = "t"', 'texture = "t"\nyaw_deg = 45.0'))
    (poly,) = yawed.top_view_polygons()
    assert len(poly) == 4
    assert max(e for _, e in poly) == pytest.approx(1.5 / math.sqrt(2))
