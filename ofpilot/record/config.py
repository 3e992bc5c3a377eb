"""Recorder configuration."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class RecordConfig(BaseModel):
    """What goes into the MCAP log and where."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    enabled: bool = Field(True, description="Write an MCAP log.")
    directory: str = Field("logs", description="Directory for MCAP files.")
