"""MAVSDK's own client (an outside implementation) flies the fake autopilot as it would PX4:
connect, arm, start offboard, fly a position setpoint, stop offboard (-> Hold)."""

from __future__ import annotations

import asyncio
import math

import pytest

from ofpilot.sim.vehicle import VehicleParams

from .conftest import FAST_VEHICLE, start_rig, wait_until


async def test_mavsdk_flies_the_fake_as_px4() -> None:
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.autopilot import Autopilot
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.offboard import Offboard, OffboardError, OffboardResult, PositionNedYaw
    from mavsdk.plugins.telemetry import FlightMode, Telemetry

    ap, rig = await start_rig("px4", vehicle=VehicleParams(**FAST_VEHICLE))  # type: ignore[arg-type]
    loop = asyncio.get_running_loop()
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        sdk.add_any_connection(rig.link_url)
        system = await loop.run_in_executor(None, sdk.first_autopilot, 5.0)
        assert system is not None
        assert system.autopilot_type() == Autopilot.PX4
        telemetry, action, offboard = Telemetry(system), Action(system), Offboard(system)

        # Offboard refuses to start before a setpoint is set (MAVSDK's own check).
        with pytest.raises(OffboardError) as err:
            offboard.start()
        assert err.value.result == OffboardResult.NO_SETPOINT_SET

        await loop.run_in_executor(None, action.arm)
        await wait_until(lambda: ap.armed, 2.0, "armed")
        offboard.set_position_ned(PositionNedYaw(0.5, -0.3, -1.0, 30.0))
        await loop.run_in_executor(None, offboard.start)
        await wait_until(lambda: ap.mode == "OFFBOARD", 2.0, "OFFBOARD")

        def there() -> bool:
            n, e, d, yaw = ap.reported_pose()
            return (
                math.hypot(n - 0.5, e + 0.3) < 0.1
                and abs(d + 1.0) < 0.1
                and abs(yaw - math.radians(30)) < 0.05
            )

        await wait_until(there, 6.0, "setpoint reached")
        # MAVSDK's telemetry sees what the fake reports.
        await wait_until(lambda: telemetry.flight_mode() == FlightMode.OFFBOARD, 2.0, "mode")
        pv = telemetry.position_velocity_ned()
        assert abs(pv.position.north_m - 0.5) < 0.15
        assert telemetry.armed()

        await loop.run_in_executor(None, offboard.stop)
        await wait_until(lambda: ap.mode == "AUTO.LOITER", 2.0, "Hold after offboard stop")
        assert offboard.is_active() is False
    finally:
        sdk.destroy()
        await ap.__aexit__(None, None, None)
