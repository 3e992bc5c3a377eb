"""The first guidance tick of an engage decides on the flow samples already in, as the lockstep
simulator's first tick does: an engage does not begin with a "no flow samples" hold."""

from __future__ import annotations

from ofpilot.config import OfpilotConfig
from ofpilot.daemon.supervisor import Daemon
from ofpilot.messages import Command, Hold, VehicleState
from tests.guidance.helpers import sample


class _Link:
    """What constructing the daemon reads of a link (nothing here connects)."""

    kind = "px4"
    offboard_mode = "OFFBOARD"
    repeats_last_setpoint = False


def _engaged_daemon(now: float) -> Daemon:
    d = Daemon(OfpilotConfig(), camera=None, link=_Link(), recorder=None, clock=lambda: now)  # type: ignore[arg-type]
    pose = VehicleState(now - 0.01, 0.0, 0.0, -1.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    machine = d.streamer.machine
    machine.state = "engaged"
    machine.origin = pose
    d.latest = pose
    return d


def test_the_first_tick_after_an_engage_commands_on_the_samples_already_in() -> None:
    now = 20.0
    d = _engaged_daemon(now)
    d._samples = [sample(now - 0.5 + 0.125 * i) for i in range(4)]
    d._tick(now)
    assert d.stats.engagements == 1
    assert isinstance(d.last_output, Command), d.last_output
    assert d.last_output.terms["n_samples_used"] == 4.0


def test_without_samples_the_first_tick_still_holds_for_no_flow() -> None:
    now = 20.0
    d = _engaged_daemon(now)
    d._tick(now)
    assert isinstance(d.last_output, Hold)
    assert "flow" in str(d.last_output.reason)
