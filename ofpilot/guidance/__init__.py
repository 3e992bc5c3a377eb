"""Guidance core: the paper's hybrid law (eqs 14-32). Pure: no I/O, no clocks.

``Guidance(config, waypoints).step(t_s=..., samples=..., vehicle=...)`` returns a ``Command``
or a ``Hold(reason)`` once per guidance tick; ``reproject_command`` (``project_setpoint``)
re-anchors the last command at the current pose for the setpoint streamer.
"""

from ofpilot.guidance.aggregate import AggregateResult, FlowAggregate, HoldReason, aggregate_samples
from ofpilot.guidance.config import GuidanceConfig
from ofpilot.guidance.derivative import FilteredDerivative
from ofpilot.guidance.hybrid import Guidance
from ofpilot.guidance.law import Weights, sigmoid_weights, wrap_angle_rad
from ofpilot.guidance.setpoint import (
    FlowSideslip,
    guidance_setpoint,
    project_setpoint,
    reproject_command,
)
from ofpilot.guidance.terms import TERMS

__all__ = [
    "TERMS",
    "AggregateResult",
    "FilteredDerivative",
    "FlowAggregate",
    "FlowSideslip",
    "Guidance",
    "GuidanceConfig",
    "HoldReason",
    "Weights",
    "aggregate_samples",
    "guidance_setpoint",
    "project_setpoint",
    "reproject_command",
    "sigmoid_weights",
    "wrap_angle_rad",
]
