"""Fixtures shared by the daemon tests (and the pose tests that fly the daemon)."""

from __future__ import annotations

from typing import Any

import pytest

from ofpilot.fakeap.autopilot import FakeAutopilot, FakeAutopilotConfig
from ofpilot.sim.vehicle import VehicleParams
from tests.link.conftest import free_udp_port


def fake_px4(port: int, **overrides: Any) -> FakeAutopilot:
    """A fake PX4 that streams to a daemon on UDP ``port``, no ground-station link.

    Its vehicle flies the setpoints cleanly: these tests check the daemon's logic (the PX4-like
    vehicle, with SIH's hold wander, is flown by tests/sitl and sitl table)."""
    return FakeAutopilot(
        FakeAutopilotConfig(
            personality="px4",
            offboard_local=("127.0.0.1", 0),
            offboard_remote=("127.0.0.1", port),
            gcs_local=None,
            vehicle=VehicleParams(),
            **overrides,
        )
    )


@pytest.fixture
async def px4() -> Any:
    port = free_udp_port()
    async with fake_px4(port) as ap:
        yield ap, port
