"""Simulator configuration: the same flow / guidance / camera / record sections as the daemon,
plus what only the simulator has (render size and noise, vehicle parameters, loop rates, the
setpoint re-projection switch, a time limit).

The sim flies with the shipped defaults (tuned in this simulator, ``docs/tuning.md``) unless
told otherwise; the ``paper`` preset keeps the paper-literal numbers for comparison. A sim TOML
file holds any of the ``[camera]``, ``[flow]``, ``[guidance]``, ``[record]`` sections of
``OfpilotConfig`` plus ``[sim]`` (the fields of ``SimSettings``) and ``[sim.vehicle]``
(``VehicleConfig``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from ofpilot.camera.config import CameraConfig
from ofpilot.config import OfpilotConfig, format_validation_error, merge_tables, read_toml
from ofpilot.errors import ConfigError
from ofpilot.flow.config import FlowConfig
from ofpilot.guidance.config import GuidanceConfig
from ofpilot.messages import CameraIntrinsics
from ofpilot.record.config import RecordConfig

Response = Literal["kinematic", "px4"]


@dataclass(frozen=True, slots=True)
class VehicleParams:
    """Vehicle parameters, named after the PX4 parameters they mimic (indoor values)."""

    mpc_xy_p: float = 0.95
    """MPC_XY_P: horizontal position gain, 1/s (PX4 default 0.95)."""
    mpc_z_p: float = 1.0
    """MPC_Z_P: vertical position gain, 1/s (PX4 default 1.0)."""
    mpc_xy_vel_max_m_s: float = 2.0
    """MPC_XY_VEL_MAX: horizontal speed limit, m/s (PX4 default 12; indoor 2)."""
    mpc_z_vel_max_up_m_s: float = 1.0
    """MPC_Z_VEL_MAX_UP: climb-rate limit, m/s (PX4 default 3; indoor 1)."""
    mpc_z_vel_max_dn_m_s: float = 1.0
    """MPC_Z_VEL_MAX_DN: descent-rate limit, m/s (PX4 default 1.5; indoor 1)."""
    mpc_acc_hor_m_s2: float = 3.0
    """MPC_ACC_HOR: horizontal acceleration limit, m/s^2 (PX4 default 3)."""
    mpc_acc_up_max_m_s2: float = 4.0
    """MPC_ACC_UP_MAX: upward acceleration limit, m/s^2 (PX4 default 4)."""
    mpc_acc_down_max_m_s2: float = 3.0
    """MPC_ACC_DOWN_MAX: downward acceleration limit, m/s^2 (PX4 default 3)."""
    mc_yaw_p: float = 2.8
    """MC_YAW_P: yaw angle gain, 1/s (PX4 default 2.8)."""
    mpc_yawrauto_max_rad_s: float = math.radians(45.0)
    """MPC_YAWRAUTO_MAX: yaw-rate limit, rad/s (PX4 default 45 deg/s)."""
    tau_vel_s: float = 0.25
    """Velocity response time constant, s."""
    tau_yaw_s: float = 0.15
    """Yaw-rate response time constant, s."""
    tilt_from_accel: bool = True
    """Lean into horizontal acceleration (the camera sees the tilt)."""
    size_x_m: float = 0.665
    """Vehicle length, m (the paper's vehicle)."""
    size_y_m: float = 0.665
    """Vehicle width, m (the paper's vehicle: collision radius 1.5 x 0.665/2 = 0.499 m)."""
    size_z_m: float = 0.165
    """Vehicle height, m (the paper's vehicle: collision radius 1.5 x 0.165/2 = 0.124 m)."""
    response: Response = "kinematic"
    """``kinematic`` (the first-order sketch) or ``px4`` (PX4's cascade, ``ofpilot.sim.vehicle``).
    The fields below are used by ``px4`` only; ``tau_vel_s``, ``tau_yaw_s``, the ``mpc_acc_*``
    limits, ``mpc_yawrauto_max_rad_s`` and ``tilt_from_accel`` by ``kinematic`` only."""
    mpc_xy_vel_p_acc: float = 1.8
    """MPC_XY_VEL_P_ACC: horizontal velocity P gain, 1/s (PX4 default 1.8)."""
    mpc_xy_vel_i_acc: float = 0.4
    """MPC_XY_VEL_I_ACC: horizontal velocity I gain, 1/s^2 (PX4 default 0.4)."""
    mpc_xy_vel_d_acc: float = 0.2
    """MPC_XY_VEL_D_ACC: horizontal velocity D gain, dimensionless (PX4 default 0.2)."""
    mpc_z_vel_p_acc: float = 4.0
    """MPC_Z_VEL_P_ACC: vertical velocity P gain, 1/s (PX4 default 4)."""
    mpc_z_vel_i_acc: float = 2.0
    """MPC_Z_VEL_I_ACC: vertical velocity I gain, 1/s^2 (PX4 default 2)."""
    mpc_tiltmax_air_rad: float = math.radians(45.0)
    """MPC_TILTMAX_AIR: tilt limit, rad (PX4 default 45 deg)."""
    mc_att_p: float = 6.5
    """MC_ROLL_P / MC_PITCH_P: roll and pitch angle gain, 1/s (PX4 default 6.5)."""
    mc_rp_rate_max_rad_s: float = math.radians(220.0)
    """MC_ROLLRATE_MAX / MC_PITCHRATE_MAX: roll and pitch rate limit, rad/s (PX4: 220 deg/s)."""
    tau_rate_s: float = 0.10
    """How the roll / pitch rate lags its setpoint (rate loop and airframe), s (fitted)."""
    tau_thrust_s: float = 0.045
    """How the vertical acceleration lags its setpoint, s (fitted)."""
    drag_per_s: float = 1.0
    """Linear drag per unit mass, 1/s (SIH_KDV 1 N s/m over SIH_MASS 1 kg; fitted: 1.0)."""
    mc_yawrate_max_rad_s: float = math.radians(200.0)
    """MC_YAWRATE_MAX: yaw-rate limit, rad/s (PX4 default 200 deg/s)."""
    yaw_rate_gain_per_s: float = 3.28
    """Yaw acceleration per unit yaw-rate error, 1/s (rate loop and airframe; fitted)."""
    yaw_acc_max_rad_s2: float = 5.06
    """Yaw acceleration limit, rad/s^2 (the airframe's yaw authority; fitted)."""
    tau_yaw_acc_s: float = 0.136
    """How the yaw acceleration lags, s (fitted).

    The yaw fields and ``PX4_SIH_VEHICLE.mc_yaw_p`` are fitted together to PX4 SIH's 90 deg
    offboard step and to the yaw it flew under two 75 s daemon flights' 1 Hz heading steps
    (``../shared/real-px4``; tests/fakeap/test_px4_yaw_in_flight.py): there PX4 answers 0.55 s
    late and overshoots the small steps (1.1 x), which a fit to the step alone missed."""


_VP = VehicleParams()


class VehicleConfig(BaseModel):
    """The simulated vehicle (``VehicleParams``, named after PX4's parameters)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    mpc_xy_p: float = Field(_VP.mpc_xy_p, gt=0, description="MPC_XY_P, 1/s.")
    mpc_z_p: float = Field(_VP.mpc_z_p, gt=0, description="MPC_Z_P, 1/s.")
    mpc_xy_vel_max_m_s: float = Field(_VP.mpc_xy_vel_max_m_s, gt=0, description="m/s.")
    mpc_z_vel_max_up_m_s: float = Field(_VP.mpc_z_vel_max_up_m_s, gt=0, description="m/s.")
    mpc_z_vel_max_dn_m_s: float = Field(_VP.mpc_z_vel_max_dn_m_s, gt=0, description="m/s.")
    mpc_acc_hor_m_s2: float = Field(_VP.mpc_acc_hor_m_s2, gt=0, description="m/s^2.")
    mpc_acc_up_max_m_s2: float = Field(_VP.mpc_acc_up_max_m_s2, gt=0, description="m/s^2.")
    mpc_acc_down_max_m_s2: float = Field(_VP.mpc_acc_down_max_m_s2, gt=0, description="m/s^2.")
    mc_yaw_p: float = Field(_VP.mc_yaw_p, gt=0, description="MC_YAW_P, 1/s.")
    mpc_yawrauto_max_deg_s: float = Field(
        math.degrees(_VP.mpc_yawrauto_max_rad_s), gt=0, description="MPC_YAWRAUTO_MAX, deg/s."
    )
    tau_vel_s: float = Field(_VP.tau_vel_s, gt=0, description="Velocity time constant, s.")
    tau_yaw_s: float = Field(_VP.tau_yaw_s, gt=0, description="Yaw-rate time constant, s.")
    tilt_from_accel: bool = Field(
        _VP.tilt_from_accel, description="Lean into acceleration (the camera sees it)."
    )

    def params(self) -> VehicleParams:
        d = self.model_dump()
        d["mpc_yawrauto_max_rad_s"] = math.radians(d.pop("mpc_yawrauto_max_deg_s"))
        return VehicleParams(**d)


class SimSettings(BaseModel):
    """What only the simulator has."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    render_width_px: int = Field(160, ge=16, description="Rendered frame width, pixels.")
    render_height_px: int = Field(120, ge=12, description="Rendered frame height, pixels.")
    noise_sd: float = Field(
        2.0, ge=0, description="Gaussian sensor noise per pixel, SD in intensity units (0-255)."
    )
    brightness_sd: float = Field(
        0.02,
        ge=0,
        le=0.5,
        description="Frame-to-frame brightness change: SD of a per-frame gain around 1.",
    )
    gyro_noise_sd_rad_s: float = Field(
        0.01,
        ge=0,
        description="Gaussian noise on each body rate handed to the flow step (derotation), "
        "SD in rad/s; 0 = the exact rates of the simulated attitude. With 0.03 the L and T "
        "success rates fall to 90 % and 85 % (docs/tuning.md).",
    )
    physics_hz: float = Field(
        40.0,
        gt=0,
        description="Vehicle-model step rate, Hz; flow, stream and guidance rates must divide it.",
    )
    stream_hz: float = Field(
        20.0, gt=0, description="Setpoint stream rate, Hz (as the daemon's streamer)."
    )
    velocity_source: Literal["auto", "autopilot", "position"] = Field(
        "auto",
        description="The velocity guidance and flow use, as the daemon's link.velocity_source: "
        "'autopilot' = the reported one (with the px4-sih model, the estimate with its error); "
        "'position' = the slope of the reported positions over 0.3 s; 'auto' = 'position' "
        "with the px4-sih vehicle, 'autopilot' with the kinematic one.",
    )
    reproject_setpoints: bool = Field(
        True,
        description="Switch: between guidance ticks re-project the last command from the "
        "current pose at stream rate (off = eq 30 only at the tick, re-sent unchanged).",
    )
    reproject_lookahead_s: float | None = Field(
        None, gt=0, description="Re-projection lookahead, s (None = one guidance period)."
    )
    time_limit_s: float | None = Field(
        None, gt=0, description="Flight time limit, s (None = the world's)."
    )
    command_latency_s: float = Field(
        0.04,
        ge=0,
        description="How long after a guidance tick (at the newest frame's exposure) its "
        "decision reaches the autopilot, s: the daemon's exposure -> flow sample -> tick -> "
        "first setpoint carrying it, 25-45 ms at p50 (docs/realloop.md, 'The daemon's "
        "timing'); 0 = at the tick, as the paper's loop.",
    )
    autopilot: Literal["kinematic", "px4-sih"] = Field(
        "px4-sih",
        description="The vehicle the simulator flies: 'kinematic' = the first-order sketch "
        "[sim.vehicle] describes; 'px4-sih' = PX4 v1.16's position/attitude cascade as recorded "
        "on PX4 SIH, with its hover wander (~0.3 m) and attitude jitter (the fake autopilot's "
        "PX4 vehicle; [sim.vehicle] is then not used).",
    )
    vehicle: VehicleConfig = Field(default_factory=VehicleConfig)


class SimConfig(BaseModel):
    """Everything one simulated flight needs; frozen."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    camera: CameraConfig = Field(default_factory=CameraConfig)
    flow: FlowConfig = Field(default_factory=FlowConfig)
    guidance: GuidanceConfig = Field(default_factory=GuidanceConfig)
    record: RecordConfig = Field(default_factory=RecordConfig)
    sim: SimSettings = Field(default_factory=SimSettings)

    @model_validator(mode="after")
    def _rates_divide(self) -> SimConfig:
        for name, hz in (
            ("camera.fps_hz", self.camera.fps_hz),
            ("sim.stream_hz", self.sim.stream_hz),
            ("guidance.rate_hz", self.guidance.rate_hz),
        ):
            ratio = self.sim.physics_hz / hz
            if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
                raise ValueError(
                    f"{name} ({hz} Hz) must divide sim.physics_hz ({self.sim.physics_hz} Hz)"
                )
        return self

    def intrinsics(self) -> CameraIntrinsics:
        """The camera at render size: field of view and principal point from ``[camera]``."""
        return self.camera.intrinsics().scaled(self.sim.render_width_px, self.sim.render_height_px)

    def ofpilot_config(self) -> OfpilotConfig:
        """The daemon-shaped part (what a log records as the resolved configuration)."""
        return OfpilotConfig(
            camera=self.camera, flow=self.flow, guidance=self.guidance, record=self.record
        )

    def with_overrides(
        self, overrides: Mapping[str, Any], *, origin: str = "overrides"
    ) -> SimConfig:
        """A copy with some fields replaced: ``{"flow": {"derotate": True}, ...}``; validated.
        ``ConfigError`` names every bad field, each line starting with ``origin``."""
        data = merge_tables(self.model_dump(), overrides)
        try:
            return SimConfig.model_validate(data)
        except ValidationError as e:
            raise ConfigError(format_validation_error(e, origin=origin)) from None


def nest_dotted(settings: Mapping[str, Any], *, origin: str = "overrides") -> dict[str, Any]:
    """``{"guidance.k_p_eta": 2.0, "flow.derotate": False}`` as the nested tables
    ``with_overrides`` takes: ``{"guidance": {"k_p_eta": 2.0}, "flow": {"derotate": False}}``.
    A key that is not ``SECTION.KEY`` (two or more non-empty parts) is a ``ConfigError``."""
    out: dict[str, Any] = {}
    for key, value in settings.items():
        parts = key.strip().split(".")
        if len(parts) < 2 or not all(parts):
            raise ConfigError(f"{origin}: {key!r}: expected SECTION.KEY")
        node = out
        for i, part in enumerate(parts[:-1]):
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                prefix = ".".join(parts[: i + 1])
                raise ConfigError(f"{origin}: {key!r}: {prefix} is set to a value, not a table")
        node[parts[-1]] = value
    return out


PAPER_WORLDS: tuple[str, ...] = ("l-shape", "t-junction", "ramp", "complex")
"""The paper's four maps: what `sim table`, `sitl table` and the benchmarks fly by default."""

DEFAULT_PRESET: str | None = None


def load_sim_config(
    *, preset: str | None = DEFAULT_PRESET, path: str | Path | None = None
) -> SimConfig:
    """The sim configuration: defaults, then the named preset's sections, then the file's.

    ``ConfigError`` names every bad field. Environment variables are not read: a simulated
    flight is reproducible from its arguments alone.
    """
    data: dict[str, Any] = {}
    if preset is not None:
        from ofpilot.presets import preset_path

        try:
            p = preset_path(preset)
        except ValueError as e:
            raise ConfigError(str(e)) from None
        data = merge_tables(data, read_toml(p))
    origin = f"preset {preset}" if preset else "defaults"
    if path is not None:
        origin = str(path)
        data = merge_tables(data, read_toml(path))
    # Sections the daemon has and the sim does not use (link, daemon, ...) are left out;
    # anything else is a mistake and is named.
    known = set(SimConfig.model_fields)
    daemon_only = set(OfpilotConfig.model_fields) - known
    data = {k: v for k, v in data.items() if k not in daemon_only}
    try:
        return SimConfig.model_validate(data)
    except ValidationError as e:
        raise ConfigError(format_validation_error(e, origin=origin)) from None
