"""The messages that cross module boundaries.

Every field carries its unit in its name. Frames are NED (x north, y east, z down) and yaw is
clockwise from north, as PX4 and ArduPilot use. Every message carries the time its data was
sampled (``*_s`` on the injected monotonic clock of the process that made it); nothing here
reads a clock.
"""

from __future__ import annotations

import functools
import math
import operator
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from typing import Any, Literal


@functools.cache
def _getter(cls: type, but: str) -> Callable[[Any], tuple[float, ...]]:
    """The values of ``cls``'s fields (but ``but``) in one call, made once per class."""
    return operator.attrgetter(*(f.name for f in fields(cls) if f.name != but))


def _all_finite(message: Any, *, but: str = "") -> bool:
    """Every field of the dataclass ``message`` (but the one named ``but``) finite."""
    return all(map(math.isfinite, _getter(message.__class__, but)(message)))


@dataclass(frozen=True, slots=True)
class CameraIntrinsics:
    """Pinhole intrinsics at one image size.

    ``fx_px``/``fy_px`` are focal lengths in pixels, ``cx_px``/``cy_px`` the principal point
    (pixel coordinates, origin at the centre of the top-left pixel).
    """

    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float

    @classmethod
    def from_hfov(cls, *, width_px: int, height_px: int, hfov_rad: float) -> CameraIntrinsics:
        """Square pixels, principal point at the image centre, from the horizontal field of view."""
        if not (0.0 < hfov_rad < math.pi):
            raise ValueError(f"hfov_rad must be in (0, pi), got {hfov_rad!r}")
        if width_px <= 0 or height_px <= 0:
            raise ValueError(f"image size must be positive, got {width_px}x{height_px}")
        f = (width_px / 2.0) / math.tan(hfov_rad / 2.0)
        return cls(width_px, height_px, f, f, (width_px - 1) / 2.0, (height_px - 1) / 2.0)

    def scaled(self, width_px: int, height_px: int) -> CameraIntrinsics:
        """The same camera after resizing the image to ``width_px`` x ``height_px``."""
        sx = width_px / self.width_px
        sy = height_px / self.height_px
        return CameraIntrinsics(
            width_px,
            height_px,
            self.fx_px * sx,
            self.fy_px * sy,
            (self.cx_px + 0.5) * sx - 0.5,
            (self.cy_px + 0.5) * sy - 0.5,
        )


@dataclass(frozen=True, slots=True)
class BodyRates:
    """Body angular rates (FRD body frame: x forward, y right, z down), rad/s."""

    roll_rate_rad_s: float
    pitch_rate_rad_s: float
    yaw_rate_rad_s: float


def quaternion_wxyz_from_euler(
    *, roll_rad: float, pitch_rad: float, yaw_rad: float
) -> tuple[float, float, float, float]:
    """Body (FRD) orientation in NED from ZYX Euler angles, as (w, x, y, z) -- MAVLink's
    order (ATTITUDE_QUATERNION, ODOMETRY, HIL_STATE_QUATERNION)."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def euler_from_quaternion_wxyz(
    w: float, x: float, y: float, z: float
) -> tuple[float, float, float]:
    """(roll, pitch, yaw) ZYX Euler angles, rad, of the unit quaternion (w, x, y, z): the
    inverse of ``quaternion_wxyz_from_euler``."""
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


@dataclass(frozen=True, slots=True)
class Attitude:
    """The vehicle's attitude at one instant: ZYX Euler angles of the FRD body in local NED,
    rad, with the FRD body rates reported alongside, rad/s.

    ``time_s`` is when the attitude was true (the autopilot's own sample time, mapped onto the
    daemon's clock), not when the message arrived: derotation needs the rotation between two
    frames' exposure times, and a loaded event loop can deliver a sample tens of ms late.
    """

    time_s: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    roll_rate_rad_s: float = 0.0
    pitch_rate_rad_s: float = 0.0
    yaw_rate_rad_s: float = 0.0

    @property
    def body_rates(self) -> BodyRates:
        return BodyRates(self.roll_rate_rad_s, self.pitch_rate_rad_s, self.yaw_rate_rad_s)

    def is_finite(self) -> bool:
        return _all_finite(self)


@dataclass(frozen=True, slots=True)
class BodyVelocity:
    """Velocity in the FRD body frame (x forward, y right, z down), m/s."""

    forward_m_s: float
    right_m_s: float
    down_m_s: float

    def is_finite(self) -> bool:
        return _all_finite(self)


@dataclass(frozen=True, slots=True)
class WindowFigures:
    """The figures of the two calculation windows (docs/design.md §2, ``ofpilot.flow.windows``)
    for one frame pair, or their mean over several. Every field is a float; a log stores them
    flat, beside the fields of the message that carries them.
    """

    m_left_rad_s: float
    """Balance magnitude M_left of the horizontal window's left half: the mean over its pixels
    of |pixel flow| x frame rate / focal length, rad/s."""
    m_right_rad_s: float
    """M_right, of the horizontal window's right half, rad/s."""
    m_up_rad_s: float
    """M_up, of the vertical window's upper half, rad/s."""
    m_down_rad_s: float
    """M_down, of the vertical window's lower half, rad/s."""
    eta_left_1_s: float
    """EOF (inverse time-to-contact) of the horizontal window's left half: the mean over its
    pixels of (F·r)/|r|^2 (eq 18), F in px/s, r in px from the principal point (or the focus of
    expansion), pixels closer than the exclusion radius left out, 1/s."""
    eta_right_1_s: float
    """EOF of the horizontal window's right half, 1/s."""
    eta_sum_1_s: float
    """EOF η_sum over the whole horizontal window (eq 20), 1/s."""
    texture_left: float
    """Fraction (0..1) of the left half's pixels whose gradient energy passes the texture
    threshold."""
    texture_right: float
    """Textured fraction of the right half, 0..1."""
    texture_up: float
    """Textured fraction of the upper half, 0..1."""
    texture_down: float
    """Textured fraction of the lower half, 0..1."""
    quality: float
    """How far the figures can be trusted, 0..1: the smallest of the four texture fractions
    for one pair, the mean of the samples' qualities for a mean."""
    eta_up_1_s: float = 0.0
    """EOF of the vertical window's upper half, 1/s (logs written before it existed read 0)."""
    eta_down_1_s: float = 0.0
    """EOF of the vertical window's lower half, 1/s (logs written before it existed read 0)."""

    @classmethod
    def zero(cls) -> WindowFigures:
        """Every figure 0: what a sample that carries only a reason reports."""
        return cls(*(0.0 for _ in fields(cls)))


@dataclass(frozen=True, slots=True)
class FlowSample:
    """What the flow step reports for one frame pair (docs/design.md §2 units).

    ``figures`` are the window figures; ``valid`` False means they must not be trusted and
    ``reason`` says why. ``foe_x_px``, ``foe_y_px``: the focus of expansion the windows were
    split at and r measured from (``flow.foe_split``), pixels at the flow's processing size;
    NaN when they split at the image centre.
    """

    t_prev_s: float
    t_curr_s: float
    figures: WindowFigures
    valid: bool = True
    reason: str | None = None
    derotated: bool = False
    method: str = "horn_schunck"
    compute_time_s: float = 0.0
    foe_x_px: float = math.nan
    foe_y_px: float = math.nan
    foe_sideslip_rad: float = math.nan
    """Where the vehicle truly moves, as the flow's own focus of expansion shows it: the
    angle of the FOE column off the principal point, atan((x - cx) / fx), rad, positive right
    (``flow.foe_source = "flow"``). NaN when the flow pinned no FOE down or the windows split
    at the centre."""

    @property
    def dt_s(self) -> float:
        return self.t_curr_s - self.t_prev_s


@dataclass(frozen=True, slots=True)
class VehicleState:
    """Vehicle state as telemetry reports it (local NED, relative to the autopilot's origin)."""

    time_s: float
    north_m: float
    east_m: float
    down_m: float
    vn_m_s: float
    ve_m_s: float
    vd_m_s: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    roll_rate_rad_s: float = 0.0
    pitch_rate_rad_s: float = 0.0
    yaw_rate_rad_s: float = 0.0

    @property
    def climb_rate_m_s(self) -> float:
        return -self.vd_m_s

    @property
    def altitude_m(self) -> float:
        return -self.down_m

    @property
    def body_rates(self) -> BodyRates:
        return BodyRates(self.roll_rate_rad_s, self.pitch_rate_rad_s, self.yaw_rate_rad_s)

    @property
    def body_velocity(self) -> BodyVelocity:
        """The NED velocity in the FRD body frame: R^T v with R the ZYX Euler rotation
        (yaw, pitch, roll) from body to NED."""
        cy, sy = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        cp, sp = math.cos(self.pitch_rad), math.sin(self.pitch_rad)
        cr, sr = math.cos(self.roll_rad), math.sin(self.roll_rad)
        vn, ve, vd = self.vn_m_s, self.ve_m_s, self.vd_m_s
        # undo the yaw (heading-aligned frame), then the pitch, then the roll
        h_fwd = cy * vn + sy * ve
        h_right = -sy * vn + cy * ve
        fwd = cp * h_fwd - sp * vd
        down_p = sp * h_fwd + cp * vd
        return BodyVelocity(fwd, cr * h_right + sr * down_p, -sr * h_right + cr * down_p)

    def is_finite(self) -> bool:
        return _all_finite(self)


SetpointKind = Literal["guidance", "hold"]


@dataclass(frozen=True, slots=True)
class Setpoint:
    """A position + yaw setpoint in local NED. ``kind`` says whether it carries a guidance
    decision or only holds the vehicle where it is (hold-here)."""

    time_s: float
    north_m: float
    east_m: float
    down_m: float
    yaw_rad: float
    kind: SetpointKind = "guidance"


@dataclass(frozen=True, slots=True)
class Waypoint:
    """A goal in local NED with its acceptance radius."""

    north_m: float
    east_m: float
    down_m: float
    acceptance_radius_m: float = 0.5


@dataclass(frozen=True, slots=True)
class Command:
    """A guidance decision: the commanded rates and the setpoint they imply (eqs 28-31).

    ``terms`` holds every intermediate quantity of the tick (errors, derivatives, weights,
    per-strategy rates) by name, for the log.
    """

    time_s: float
    yaw_rate_rad_s: float
    climb_rate_m_s: float
    setpoint: Setpoint
    terms: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class Hold:
    """Guidance declines to decide: the vehicle should hold where it is."""

    time_s: float
    reason: str
    terms: dict[str, float] = field(default_factory=dict)


GuidanceOutput = Command | Hold


PoseMessage = Literal["ODOMETRY", "VISION_POSITION_ESTIMATE"]
"""The MAVLink message an external pose is relayed as."""


@dataclass(frozen=True, slots=True)
class ExternalPose:
    """A pose from an external positioning system (motion capture), in the frame the autopilot
    is fed: earth-fixed, z down, right-handed (NED axes; x is the positioning system's own
    horizontal axis, the "north" of an autopilot that takes its heading from this pose), body
    FRD. The quaternion (Hamilton, scalar first) rotates body vectors into that frame.

    ``time_s`` is when the pose was captured and ``received_s`` when the daemon had it, both
    on the daemon's clock (``time_s <= received_s``); ``source_time_s`` is the sender's own
    stamp on its own clock, s (NaN: it sent none).
    """

    time_s: float
    received_s: float
    north_m: float
    east_m: float
    down_m: float
    q_w: float
    q_x: float
    q_y: float
    q_z: float
    source_time_s: float = math.nan

    def euler_rad(self) -> tuple[float, float, float]:
        """(roll, pitch, yaw) ZYX Euler angles of the quaternion, rad, yaw in (-pi, pi]."""
        return euler_from_quaternion_wxyz(self.q_w, self.q_x, self.q_y, self.q_z)

    def is_finite(self) -> bool:
        """Every field but ``source_time_s`` (NaN where the sender stamps none) finite."""
        return _all_finite(self, but="source_time_s")


@dataclass(frozen=True, slots=True)
class RelayedPose:
    """An external pose as it went to the autopilot (the log's record of it).

    ``time_s`` / ``received_s`` as in ``ExternalPose``; ``sent_s`` when it was handed to the
    link (daemon clock). ``stamp_us`` is the time field the message carried (ODOMETRY
    ``time_usec``, VISION_POSITION_ESTIMATE ``usec``): the capture time on the autopilot's
    clock, microseconds since its boot.
    """

    time_s: float
    received_s: float
    sent_s: float
    message: PoseMessage
    stamp_us: int
    north_m: float
    east_m: float
    down_m: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    q_w: float
    q_x: float
    q_y: float
    q_z: float
