"""Fixtures shared by the daemon tests (and the pose tests that fly the daemon)."""

from __future__ import annotations

from typing import Any

import pytest

from ofpilot.fakeap.autopilot import FakeAutopilot, FakeAutopilotConfig
from ofpilot.sim.vehicle import VehicleParams
from tests.link.conftest import free_udp_port


@pytest.fixture
async def px4() -> Any:
    port = free_udp_port()
    ap = FakeAutopilot(
        FakeAutopilotConfig(
            personality="px4",
            offboard_local=("127.0.0.1", 0),
            offboard_remote=("127.0.0.1", port),
            gcs_local=None,
            # These check the daemon's logic: a vehicle that flies its setpoints cleanly (the
            # PX4-like one, with SIH's hold wander, is flown by tests/sitl and sitl table).
            vehicle=VehicleParams(),
        )
    )
    async with ap:
        yield ap, port
