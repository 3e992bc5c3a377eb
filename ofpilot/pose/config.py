"""Pose input configuration: where an external pose (motion capture) comes from and how it is
relayed to the autopilot (README "Motion-capture pose")."""

from __future__ import annotations

import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

PoseFrame = Literal["enu", "ned"]
MotionCaptureType = Literal["vicon", "optitrack", "qualisys", "vrpn", "mock"]


class UdpJsonConfig(BaseModel):
    """``source = "udp-json"``: one JSON object per UDP datagram.

    The default schema (every name configurable, dotted names reach into nested objects)::

        {"t": 12.345, "x": 1.0, "y": 2.0, "z": 0.5, "qw": 1.0, "qx": 0.0, "qy": 0.0, "qz": 0.0}

    ``t`` is the capture time in seconds on the sender's clock (any clock that runs at real
    rate: its offset to the daemon's is learned from the least-delayed datagrams); positions in
    metres and the orientation as a unit quaternion (scalar ``qw``), both in ``[pose] frame``.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    host: str = Field("127.0.0.1", description="Address to bind (0.0.0.0: every interface).")
    port: int = Field(14660, ge=1, le=65535, description="UDP port to bind.")
    time_field: str = Field(
        "t",
        description="Capture time, s on the sender's clock; '' : none, the pose is stamped "
        "when it arrives.",
    )
    x_field: str = Field("x", description="Position x, m.")
    y_field: str = Field("y", description="Position y, m.")
    z_field: str = Field("z", description="Position z, m.")
    qw_field: str = Field("qw", description="Orientation quaternion, scalar part.")
    qx_field: str = Field("qx", description="Orientation quaternion, x.")
    qy_field: str = Field("qy", description="Orientation quaternion, y.")
    qz_field: str = Field("qz", description="Orientation quaternion, z.")

    @field_validator(
        "x_field", "y_field", "z_field", "qw_field", "qx_field", "qy_field", "qz_field"
    )
    @classmethod
    def _named(cls, v: str) -> str:
        if not v.strip():
            raise ValueError("a field name must not be empty")
        return v


class MotionCaptureConfig(BaseModel):
    """``source = "motioncapture"``: the ``motioncapture`` library (libmotioncapture), which
    speaks to Vicon, OptiTrack, Qualisys, VRPN, NOKOV, ... servers."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    type: MotionCaptureType = Field(
        ...,
        description="System type as motioncapture.connect takes it (those motioncapture 1.1 "
        "is built with): vicon, optitrack, qualisys, vrpn; mock: fixed bodies from "
        "options.rigid_bodies, 'name(x,y,z,qw,qx,qy,qz)', for trying the set-up.",
    )
    hostname: str = Field("localhost", description="The motion-capture server.")
    rigid_body: str = Field(..., description="Name of the vehicle's rigid body on the server.")
    options: dict[str, str] = Field(
        default_factory=dict,
        description="Further settings passed to motioncapture.connect as they are (e.g. "
        "interface_ip, port_command for optitrack; rigid_bodies for mock).",
    )
    reconnect_s: float = Field(
        2.0, gt=0, description="Wait between attempts to (re)connect to the server, s."
    )

    @field_validator("rigid_body")
    @classmethod
    def _body(cls, v: str) -> str:
        if not v.strip():
            raise ValueError("name the vehicle's rigid body as the motion-capture server knows it")
        return v


class PoseConfig(BaseModel):
    """An external pose relayed to the autopilot's estimator."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    source: Literal["none", "udp-json", "motioncapture", "autopilot-truth"] = Field(
        "none",
        description="'none': the autopilot estimates its pose itself (GPS, flow...); "
        "'udp-json': JSON datagrams ([pose.udp]); 'motioncapture': the motioncapture library "
        "([pose.motioncapture], pip install 'ofpilot[mocap]'); 'autopilot-truth' (simulation "
        "only): a simulator's ground truth (PX4 SIH's HIL_STATE_QUATERNION) as motion capture, "
        "frame 'ned', with the simulator's origin in origin_* (backend pymavlink).",
    )
    frame: PoseFrame = Field(
        "enu",
        description="Frame of the incoming poses. 'enu': z up, x and y horizontal "
        "(right-handed), body x forward, y left, z up (FLU), as most motion-capture systems "
        "and ROS use; 'ned': z down, body FRD (x forward, y right, z down). Relayed as x, y, z "
        "= y, x, -z of 'enu'.",
    )
    message: Literal["auto", "odometry", "vision_position_estimate"] = Field(
        "auto",
        description="MAVLink message to relay as: 'auto' is ODOMETRY for PX4 and "
        "VISION_POSITION_ESTIMATE for ArduPilot.",
    )
    rate_hz: float = Field(
        50.0,
        ge=30.0,
        le=100.0,
        description="Most poses relayed per second, Hz (30-100); each pose is relayed once.",
    )
    stale_s: float = Field(
        0.5,
        gt=0.0,
        description="No new pose for this long, s, is a fault: the daemon holds until the "
        "operator engages again after poses are back.",
    )
    origin_latitude_deg: float | None = Field(
        None,
        ge=-90.0,
        le=90.0,
        description="EKF origin sent to ArduPilot (SET_GPS_GLOBAL_ORIGIN), degrees; "
        "required with ArduPilot (any point works indoors; your site gives the right "
        "magnetic declination).",
    )
    origin_longitude_deg: float | None = Field(
        None, ge=-180.0, le=180.0, description="EKF origin longitude, degrees."
    )
    origin_altitude_m: float = Field(
        0.0, description="EKF origin altitude, m above mean sea level."
    )
    origin_resend_s: float = Field(
        1.0,
        gt=0.0,
        description="Re-send the origin this often, s, until GLOBAL_POSITION_INT shows a "
        "position (an origin sent before EKF3 has started is lost).",
    )
    udp: UdpJsonConfig = Field(default_factory=UdpJsonConfig)
    motioncapture: MotionCaptureConfig | None = Field(
        None, description="Required with source = 'motioncapture'."
    )

    @field_validator("origin_latitude_deg", "origin_longitude_deg", "origin_altitude_m")
    @classmethod
    def _finite(cls, v: float | None) -> float | None:
        if v is not None and not math.isfinite(v):
            raise ValueError("must be a finite number")
        return v

    @model_validator(mode="after")
    def _consistent(self) -> PoseConfig:
        if self.source == "motioncapture" and self.motioncapture is None:
            raise ValueError(
                "source 'motioncapture' needs a [pose.motioncapture] table (type, hostname, "
                "rigid_body)"
            )
        lat, lon = self.origin_latitude_deg, self.origin_longitude_deg
        if self.source == "autopilot-truth" and (self.frame != "ned" or lat is None):
            raise ValueError(
                "source 'autopilot-truth' takes frame 'ned' and the simulator's origin "
                "(origin_latitude_deg, origin_longitude_deg, origin_altitude_m): the truth maps "
                "onto the local frame of the origin the autopilot is sent"
            )
        if (lat is None) != (lon is None):
            raise ValueError("set both origin_latitude_deg and origin_longitude_deg, or neither")
        if lat == 0.0 and lon == 0.0:
            raise ValueError(
                "an origin of exactly 0, 0 cannot be told from 'no position' in "
                "GLOBAL_POSITION_INT; choose another point"
            )
        return self

    @property
    def enabled(self) -> bool:
        return self.source != "none"

    @property
    def origin(self) -> tuple[float, float, float] | None:
        """(latitude_deg, longitude_deg, altitude_m), or None if not set."""
        if self.origin_latitude_deg is None or self.origin_longitude_deg is None:
            return None
        return self.origin_latitude_deg, self.origin_longitude_deg, self.origin_altitude_m
