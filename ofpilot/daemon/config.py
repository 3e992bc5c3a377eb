"""Daemon configuration: the mission and the supervisor's fault limits."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, model_validator


class WaypointConfig(BaseModel):
    """A waypoint: metres north/east of the pose at engage and metres above it -- or, with
    ``link.setpoint_frame = "local"``, in the autopilot's local frame (north, east, up)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    north_m: float
    east_m: float
    up_m: float = 0.0
    acceptance_radius_m: float = Field(0.5, gt=0)


class DaemonConfig(BaseModel):
    """What the daemon flies and when it gives up."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    waypoints: tuple[WaypointConfig, ...] = Field(
        (WaypointConfig(north_m=10.0, east_m=0.0),),
        description="Mission, relative to the engage pose (north/east/up, metres).",
    )
    fence_radius_m: float = Field(
        30.0,
        gt=0,
        description="Horizontal distance from the engage pose beyond which the "
        "daemon holds, metres.",
    )
    altitude_min_m: float | None = Field(
        None,
        description="Lowest altitude a guidance setpoint may ask for, metres up in the "
        "autopilot's local frame (absolute, not relative to the engage pose); None: no limit.",
    )
    altitude_max_m: float | None = Field(
        None,
        description="Highest altitude a guidance setpoint may ask for, metres up in the "
        "autopilot's local frame (absolute: set it below the ceiling); None: no limit.",
    )
    flow_worker_max_restarts: int = Field(
        3, ge=0, description="Flow worker crashes tolerated per minute before the daemon exits."
    )
    shutdown_timeout_s: float = Field(
        3.0, gt=0, description="Bound on the ordered shutdown (hold, flush log), seconds."
    )
    status_line: bool = Field(
        True,
        description="Show a one-line status (engaged or holding and why, waypoint, flow "
        "rate, link, altitude), redrawn each second, when stdout is a terminal; never under "
        "systemd. `ofpilot run --no-status` turns it off too.",
    )

    @model_validator(mode="after")
    def _band(self) -> DaemonConfig:
        lo, hi = self.altitude_min_m, self.altitude_max_m
        if lo is not None and hi is not None and lo >= hi:
            raise ValueError(f"altitude_min_m ({lo}) must be below altitude_max_m ({hi})")
        return self
