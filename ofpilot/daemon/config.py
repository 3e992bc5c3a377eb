"""Daemon configuration: the mission and the supervisor's fault limits."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class WaypointConfig(BaseModel):
    """A waypoint relative to the pose at engage: metres north/east of it, metres above it."""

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
    flow_worker_max_restarts: int = Field(
        3, ge=0, description="Flow worker crashes tolerated per minute before the daemon exits."
    )
    shutdown_timeout_s: float = Field(
        3.0, gt=0, description="Bound on the ordered shutdown (hold, flush log), seconds."
    )
