"""Guidance configuration (SPEC §2)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class GuidanceConfig(BaseModel):
    """Gains, thresholds and limits of the hybrid law (eqs 14-32)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    rate_hz: float = Field(1.0, gt=0, description="Guidance tick rate, Hz.")
    cruise_speed_m_s: float = Field(1.0, gt=0, description="Cruise speed r_c, m/s.")
