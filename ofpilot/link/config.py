"""Autopilot link configuration (SPEC §4)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class LinkConfig(BaseModel):
    """Where the autopilot is and how ofpilot engages."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    url: str = Field(
        "udp://:14540",
        description="Connection string: udp://[host]:port, "
        "udpout://host:port, tcp://host:port, serial:///dev/ttyACM0:921600.",
    )
    autopilot: Literal["auto", "px4", "ardupilot"] = Field(
        "auto", description="Autopilot kind; 'auto' detects it from the heartbeat."
    )
    setpoint_rate_hz: float = Field(20.0, ge=10, description="Setpoint stream rate, Hz (>= 10).")
