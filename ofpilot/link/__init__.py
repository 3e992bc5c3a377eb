"""Autopilot link: PX4 (MAVSDK) and ArduPilot (pymavlink) behind one async interface.

``open_link(config)`` gives a connected ``AutopilotLink`` (use ``async with``);
``SetpointStreamer`` streams what the ``EngageMachine`` decides.
"""

from __future__ import annotations

import importlib
import time
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from typing import TYPE_CHECKING, Any

from ofpilot.link.config import LinkConfig

if TYPE_CHECKING:
    from ofpilot.link.engage import EngageEvent, EngageMachine, EngageSettings
    from ofpilot.link.streamer import SetpointStreamer
    from ofpilot.link.types import AutopilotLink, LandedStatus, LinkError, LinkHealth, ModeStatus

# Imported when first used, so that the configuration (``ofpilot.link.config``) does not load
# pymavlink, NumPy and structlog.
_EXPORTS = {
    "AutopilotLink": "types",
    "EngageEvent": "engage",
    "EngageMachine": "engage",
    "EngageSettings": "engage",
    "LandedStatus": "types",
    "LinkError": "types",
    "LinkHealth": "types",
    "ModeStatus": "types",
    "SetpointStreamer": "streamer",
}

__all__ = [
    "AutopilotLink",
    "EngageEvent",
    "EngageMachine",
    "EngageSettings",
    "LandedStatus",
    "LinkConfig",
    "LinkError",
    "LinkHealth",
    "ModeStatus",
    "SetpointStreamer",
    "open_link",
]


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


@asynccontextmanager
async def open_link(
    config: LinkConfig,
    *,
    clock: Callable[[], float] = time.monotonic,
    ground_truth: bool = False,
) -> AsyncIterator[AutopilotLink]:
    """Connect to the autopilot ``config`` describes and yield the link.

    With ``backend = "auto"`` PX4 is driven through MAVSDK and ArduPilot through pymavlink;
    with ``autopilot = "auto"`` the kind is read from the first heartbeat first. With
    ``ground_truth`` the link asks a simulating autopilot for its ground truth and publishes
    it (``AutopilotLink.ground_truths``).
    """
    from ofpilot.link.mavlink_backend import MavlinkLink

    backend = config.backend
    kind = config.autopilot
    if backend == "auto" and kind == "auto":
        async with MavlinkLink(config, clock=clock) as probe:
            kind = probe.kind
    if backend == "auto":
        backend = "mavsdk" if kind == "px4" else "pymavlink"
    resolved = config.model_copy(update={"autopilot": kind})
    link: AutopilotLink
    if backend == "mavsdk":
        from ofpilot.link.mavsdk_backend import MavsdkLink

        link = MavsdkLink(resolved, clock=clock, ground_truth=ground_truth)
    else:
        link = MavlinkLink(resolved, clock=clock, ground_truth=ground_truth)
    async with link:
        yield link
