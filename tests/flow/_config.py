"""The flow settings these tests were written against: single-scale Horn-Schunck at 160x120,
no blur, no derotation (the paper's flow). The shipped defaults differ (see FlowConfig)."""

from __future__ import annotations

from typing import Any

from ofpilot.flow.config import FlowConfig

BASE: dict[str, Any] = {
    "width_px": 160,
    "height_px": 120,
    "blur_px": 0.0,
    "pyramid_levels": 1,
    "derotate": False,
}


def flow_config(**overrides: Any) -> FlowConfig:
    """``FlowConfig`` over ``BASE``."""
    return FlowConfig(**{**BASE, **overrides})
