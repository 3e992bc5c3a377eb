"""The camera renderer: fast kernel equals the NumPy reference; frames, tilt and mount behave."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ofpilot.messages import CameraIntrinsics
from ofpilot.sim.render import Renderer, rotation_body_from_camera, rotation_ned_from_body
from ofpilot.sim.world import load_world, parse_world_toml

K = CameraIntrinsics.from_hfov(width_px=64, height_px=48, hfov_rad=math.radians(60.0))

# A dark floor, a bright ceiling, a mid-grey wall far to the east: no texture contrast inside
# a surface, so brightness tells which surface a pixel sees.
ROOM = """
name = "room"
[textures.dark]
kind = "checker"
brightness = 0.15
contrast = 0.05
[textures.bright]
kind = "checker"
brightness = 0.9
contrast = 0.05
[textures.mid]
kind = "checker"
brightness = 0.5
contrast = 0.05
[[waypoints]]
north_m = 5.0
east_m = 0.0
up_m = 1.5
[[planes]]
kind = "floor"
up_m = 0.0
texture = "dark"
[[planes]]
kind = "ceiling"
up_m = 3.0
texture = "bright"
[[boxes]]
min_m = [-20.0, 6.0, -1.0]
max_m = [20.0, 7.0, 4.0]
texture = "mid"
"""


def _render(r: Renderer, **pose: float) -> np.ndarray:
    base = dict(north_m=0.0, east_m=0.0, down_m=-1.5, roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.0)
    base.update(pose)
    return r.render(**base)


@pytest.mark.parametrize("world", ["l-shape", "t-junction", "ramp", "complex"])
def test_fast_kernel_matches_the_numpy_reference(world: str) -> None:
    r = Renderer(load_world(world), intrinsics=K, mount_pitch_rad=math.radians(5.0))
    for pose in (
        dict(north_m=0.3, east_m=-0.4, down_m=-1.4, roll_rad=0.05, pitch_rad=-0.1, yaw_rad=0.2),
        dict(north_m=9.5, east_m=0.5, down_m=-1.6, roll_rad=-0.1, pitch_rad=0.05, yaw_rad=1.2),
    ):
        fast = r.render(**pose)
        ref = r.render_reference(**pose)
        assert fast.shape == (48, 64)
        assert fast.dtype == np.uint8
        assert np.mean(np.abs(fast.astype(int) - ref.astype(int)) > 1) < 0.005
        assert fast.std() > 10  # textured, not blank


def test_level_camera_sees_ceiling_above_and_floor_below() -> None:
    r = Renderer(parse_world_toml(ROOM), intrinsics=K)
    img = _render(r).astype(float)
    assert img[:10].mean() > 180
    assert img[-10:].mean() < 60


def test_pitch_up_and_mount_pitch_show_more_ceiling() -> None:
    world = parse_world_toml(ROOM)
    level = _render(Renderer(world, intrinsics=K)).mean()
    nose_up = _render(Renderer(world, intrinsics=K), pitch_rad=math.radians(20)).mean()
    mounted = _render(Renderer(world, intrinsics=K, mount_pitch_rad=math.radians(20))).mean()
    assert nose_up > level + 20
    assert mounted == pytest.approx(nose_up, abs=2)


def test_roll_right_puts_floor_on_the_right() -> None:
    r = Renderer(parse_world_toml(ROOM), intrinsics=K)
    img = _render(r, roll_rad=math.radians(25)).astype(float)
    left, right = img[:, :20].mean(), img[:, -20:].mean()
    assert left > right + 30


def test_yaw_turns_the_camera_clockwise_from_north() -> None:
    walls = (
        ROOM.split("[[planes]]")[0]
        + """
[[boxes]]
min_m = [-20.0, 6.0, -1.0]
max_m = [20.0, 7.0, 4.0]
texture = "bright"
[[boxes]]
min_m = [-20.0, -7.0, -1.0]
max_m = [20.0, -6.0, 4.0]
texture = "dark"
"""
    )
    r = Renderer(parse_world_toml(walls), intrinsics=K)
    east = _render(r, yaw_rad=math.pi / 2)[20:28, 28:36].astype(float).mean()
    west = _render(r, yaw_rad=-math.pi / 2)[20:28, 28:36].astype(float).mean()
    assert east > 150
    assert west < 60


def test_camera_axes_follow_the_conventions() -> None:
    r_bc = rotation_body_from_camera(mount_pitch_rad=0.0)
    # Camera z (forward) is body x, camera x (right) is body y, camera y (down) is body z.
    assert r_bc @ np.array([0, 0, 1.0]) == pytest.approx([1, 0, 0])
    assert r_bc @ np.array([1.0, 0, 0]) == pytest.approx([0, 1, 0])
    assert r_bc @ np.array([0, 1.0, 0]) == pytest.approx([0, 0, 1])
    # Yaw +90 deg points the body's nose east.
    r_nb = rotation_ned_from_body(roll_rad=0.0, pitch_rad=0.0, yaw_rad=math.pi / 2)
    assert r_nb @ np.array([1.0, 0, 0]) == pytest.approx([0, 1, 0], abs=1e-12)
    # Mount pitch up: the optical axis points above the horizon (negative down).
    up = rotation_body_from_camera(mount_pitch_rad=0.2) @ np.array([0, 0, 1.0])
    assert up[2] == pytest.approx(-math.sin(0.2))


def test_non_finite_pose_is_rejected_by_name() -> None:
    r = Renderer(parse_world_toml(ROOM), intrinsics=K)
    with pytest.raises(ValueError, match="yaw_rad"):
        _render(r, yaw_rad=math.nan)
    with pytest.raises(ValueError, match="down_m"):
        _render(r, down_m=math.inf)


def test_mip_level_by_comparison_equals_the_rounded_logarithm() -> None:
    from ofpilot.sim.render import _mip_level
    from ofpilot.sim.textures import MIP_LEVELS

    top = 2.0 ** (MIP_LEVELS - 1)
    rng = np.random.default_rng(3)
    ratios = list(np.exp(rng.uniform(-1.0, 4.0, 3000)))
    for k in range(MIP_LEVELS + 1):
        half_way = 2.0 ** (k + 0.5)
        ratios += [half_way, *np.nextafter(half_way, [0.0, np.inf]), half_way * (1 + 1e-9)]
    ratios += [1.0, top, np.nextafter(1.0, 2.0), np.nextafter(top, 0.0), 0.0, math.nan]
    for ratio in ratios:
        expected = 0
        if ratio >= top:
            expected = MIP_LEVELS - 1
        elif ratio > 1.0:
            expected = min(max(int(np.rint(np.log2(ratio))), 0), MIP_LEVELS - 1)
        assert _mip_level(float(ratio), MIP_LEVELS, top) == expected, ratio


def test_atlas_in_blocks_keeps_every_texel_where_the_kernel_reads_it() -> None:
    from ofpilot.sim.render import atlas_in_blocks

    atlas = np.random.default_rng(4).integers(0, 256, (2, 3, 32, 32), dtype=np.uint8)
    blocks = atlas_in_blocks(atlas)
    for t, lv, iv, iu in np.random.default_rng(5).integers(0, [2, 3, 32, 32], (500, 4)):
        assert blocks[t, lv, iv >> 3, iu >> 3, iv & 7, iu & 7] == atlas[t, lv, iv, iu]
