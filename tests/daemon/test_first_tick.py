"""The first guidance tick of an engage holds: the flow samples from before the engage are
dropped, so the first command comes a period later, while the autopilot settles into its
offboard mode (deciding on them at once measured worse against PX4 SIH: docs/realloop.md)."""

from __future__ import annotations

from ofpilot.config import OfpilotConfig
from ofpilot.daemon.supervisor import Daemon
from ofpilot.messages import Command, Hold, VehicleState
from tests.daemon.helpers import OfflineLink
from tests.guidance.helpers import sample


def _engaged_daemon(now: float) -> Daemon:
    d = Daemon(OfpilotConfig(), camera=None, link=OfflineLink(), recorder=None, clock=lambda: now)  # type: ignore[arg-type]
    pose = VehicleState(now - 0.01, 0.0, 0.0, -1.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    machine = d.streamer.machine
    machine.state = "engaged"
    machine.origin = pose
    d.latest = pose
    return d


def test_the_first_tick_of_an_engage_holds_and_the_next_one_commands() -> None:
    now = 20.0
    d = _engaged_daemon(now)
    d._samples = [sample(now - 0.5 + 0.125 * i) for i in range(4)]  # from before the engage
    d._tick(now)
    assert d.stats.engagements == 1
    assert isinstance(d.last_output, Hold), d.last_output
    assert "flow" in str(d.last_output.reason)
    later = now + 1.0
    d.latest = VehicleState(later - 0.01, 0.0, 0.0, -1.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    d._samples = [sample(later - 0.5 + 0.125 * i) for i in range(4)]  # flown in the engage
    d._tick(later)
    assert d.stats.engagements == 1, "the same engage"
    assert isinstance(d.last_output, Command), d.last_output
    assert d.last_output.terms["n_samples_used"] == 4.0
