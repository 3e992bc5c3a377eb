"""The engage rule against PX4's real behaviour, table-driven: scripted HEARTBEAT and
CURRENT_MODE sequences -- lost, delayed, duplicated and spoofed -- go through what the
pymavlink backend puts in front of the machine (``SourceLatch``, ``ModeReports``) and into a
PX4 ``EngageMachine`` stepped by hand with a 20 Hz setpoint stream (no sockets, no clock).

Facts (SPEC §4, shared/real-px4): PX4 re-enters OFFBOARD by itself ~0.2 s after setpoints
resume; in a failsafe CURRENT_MODE's custom mode leaves OFFBOARD while its intended mode stays
OFFBOARD and HEARTBEAT.system_status is CRITICAL (5); an operator's switch changes both modes;
heartbeats come at 1 Hz over UDP and can be lost.
"""

from __future__ import annotations

import csv
import itertools
import struct
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from ofpilot.link.engage import EngageEvent, EngageMachine, EngageSettings
from ofpilot.link.modes import PX4_FAILSAFE_MODES, px4_custom_mode, px4_mode_name
from ofpilot.link.transport import SourceLatch
from ofpilot.link.types import LandedStatus, ModeReports
from ofpilot.messages import VehicleState

OFF, LOITER, POSCTL = "OFFBOARD", "AUTO.LOITER", "POSCTL"
AP, SPOOFER = "127.0.0.1:14580", "127.0.0.1:40000"
ACTIVE, CRITICAL = 4, 5
RETURNED = "PX4 returned to OFFBOARD by itself after a failsafe; switch away and back to engage"


@dataclass(frozen=True)
class HB:
    """A HEARTBEAT from ``addr`` claiming system 1 (armed unless said otherwise)."""

    t: float
    mode: str
    status: int = ACTIVE
    armed: bool = True
    addr: str = AP


@dataclass(frozen=True)
class CM:
    """A CURRENT_MODE from ``addr`` claiming system 1."""

    t: float
    mode: str
    intended: str
    addr: str = AP


@dataclass(frozen=True)
class Requested:
    """ofpilot itself asks for ``mode`` (the auto policy)."""

    t: float
    mode: str


Step = HB | CM | Requested


@dataclass
class Run:
    machine: EngageMachine
    latch: SourceLatch
    events: list[EngageEvent] = field(default_factory=list)

    def names(self) -> list[str]:
        return [e.name for e in self.events]

    def refusals(self) -> list[EngageEvent]:
        return [e for e in self.events if e.name == "engage_refused"]


def run(
    steps: list[Step],
    *,
    start: float = 0.0,
    end: float | None = None,
    silent: tuple[float, float] | None = None,
) -> Run:
    """A daemon started at ``start`` (link up, airborne) streams hold/guidance at 20 Hz until
    ``end`` (default: the last step + 1 s), sending nothing during ``silent``; the steps are
    delivered at their times, before the tick of that time."""
    m = EngageMachine(
        EngageSettings(
            offboard_mode=OFF,
            failsafe_modes=PX4_FAILSAFE_MODES,
            failsafe_engage_block_s=3.0,
            autopilot_returns_to_offboard=True,
        )
    )
    r = Run(m, SourceLatch())
    reports = ModeReports("px4")
    r.events += m.on_link(time_s=start, connected=True)
    r.events += m.on_landed(LandedStatus(start, "in_air"))
    t_end = end if end is not None else max(s.t for s in steps) + 1.0
    pending = sorted(steps, key=lambda s: s.t)
    k = 0
    while (t := round(start + 0.05 * k, 6)) <= t_end + 1e-9:
        while pending and pending[0].t <= t + 1e-9:
            r.events += deliver(r, reports, pending.pop(0))
        m.on_pose(VehicleState(t, 0.0, 0.0, -2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        sp, ev = m.tick(time_s=t)
        r.events += ev
        if sp is not None and not (silent and silent[0] <= t < silent[1]):
            m.on_sent(time_s=t)
        k += 1
    return r


def deliver(r: Run, reports: ModeReports, step: Step) -> list[EngageEvent]:
    if isinstance(step, Requested):
        r.machine.on_mode_requested(step.mode, time_s=step.t)
        return []
    if not r.latch.latched and isinstance(step, HB):
        r.latch.latch(step.addr, 1)  # the first heartbeat names the autopilot's address
    if not r.latch.accepts(step.addr, 1):
        return []  # a spoof: dropped before the machine
    if isinstance(step, HB):
        item = reports.heartbeat(
            step.t,
            custom_mode=px4_custom_mode(step.mode),
            armed=step.armed,
            system_status=step.status,
        )
    else:
        cm = reports.current_mode(
            step.t,
            custom_mode=px4_custom_mode(step.mode),
            intended_custom_mode=px4_custom_mode(step.intended),
        )
        if cm is None:
            return []
        item = cm
    return r.machine.on_mode(item)


def beats(t0: float, t1: float, mode: str, *, status: int = ACTIVE) -> list[Step]:
    """1 Hz heartbeats in ``mode`` from t0 to t1 (inclusive)."""
    n = round(t1 - t0)
    return [HB(t0 + i, mode, status) for i in range(n + 1)]


def modes(t0: float, t1: float, mode: str, intended: str, *, status: int = ACTIVE) -> list[Step]:
    """PX4 with CURRENT_MODE: 1 Hz heartbeats and 2 Hz CURRENT_MODE (as PX4 sends it when
    asked for 5 Hz) in ``mode`` / ``intended`` from t0 to t1."""
    out: list[Step] = list(beats(t0, t1, mode, status=status))
    n = round((t1 - t0) * 2)
    out += [CM(t0 + 0.25 + 0.5 * i, mode, intended) for i in range(n)]
    return out


def engaged_at(*, t: float = 3.0, current_mode: bool = True) -> list[Step]:
    """POSCTL from 0 s, the operator's switch into OFFBOARD at ``t`` (engages)."""
    if current_mode:
        return [*modes(0.0, t - 0.5, POSCTL, POSCTL), CM(t, OFF, OFF), HB(t + 0.5, OFF)]
    return [*beats(0.0, t - 1.0, POSCTL), HB(t, OFF)]


# -- the four wrong cases of today, now right ----------------------------------------------


@pytest.mark.parametrize(
    ("name", "steps", "reason"),
    [
        (
            # Heartbeats only (older PX4): the report before OFFBOARD came before our stream
            # could have been established -- and it is 2 s before it (one heartbeat lost).
            "heartbeats only",
            [HB(10.0, LOITER), HB(12.0, OFF)],
            "stream_not_established_before_switch",
        ),
        (
            "heartbeats only, failsafe status",
            [HB(10.0, LOITER, CRITICAL), HB(12.0, OFF)],
            "unrequested_exit_to:AUTO.LOITER:system_status_critical",
        ),
        (
            # (the CURRENT_MODE before the first heartbeat only tells the intended mode)
            "CURRENT_MODE",
            [CM(10.0, LOITER, OFF), HB(10.4, LOITER, CRITICAL), CM(11.8, OFF, OFF), HB(12.0, OFF)],
            "unrequested_exit_to:AUTO.LOITER:intended_offboard",
        ),
    ],
)
def test_restart_seeing_loiter_then_offboard_after_a_lost_heartbeat_does_not_engage(
    name: str, steps: list[Step], reason: str
) -> None:
    # The daemon restarts at 10 s during PX4's offboard-loss failsafe; its hold-here stream
    # makes PX4 return to OFFBOARD by itself; the heartbeat at 11 s is lost.
    r = run(steps, start=10.0, end=16.0)
    assert "engaged" not in r.names(), name
    assert r.machine.state == "waiting"
    refused = r.refusals()
    assert len(refused) == 1
    assert str(refused[0].detail["reason"]) == reason
    assert "switch away and back to engage" in str(refused[0].detail["message"])


@pytest.mark.parametrize(
    ("name", "failsafe", "back"),
    [
        (
            "CURRENT_MODE",
            [CM(5.0, POSCTL, OFF), HB(5.3, POSCTL, CRITICAL), CM(5.5, POSCTL, OFF)],
            [CM(6.0, OFF, OFF), HB(6.3, OFF), CM(6.5, OFF, OFF)],
        ),
        (
            "heartbeats only",
            [HB(5.0, POSCTL, CRITICAL), HB(6.0, POSCTL, CRITICAL)],
            [HB(7.0, OFF), HB(8.0, OFF)],
        ),
    ],
)
def test_failsafe_into_posctl_and_px4s_return_do_not_engage(
    name: str, failsafe: list[Step], back: list[Step]
) -> None:
    # COM_OBL_RC_ACT = Position (PX4's default): the failsafe goes to POSCTL, which is no
    # failsafe mode by name -- only the intended mode and the failsafe status tell.
    cm = name == "CURRENT_MODE"
    r = run([*engaged_at(current_mode=cm), *failsafe, *back], end=10.0)
    assert r.names().count("engaged") == 1
    takeover = [e for e in r.events if e.name == "takeover"]
    assert len(takeover) == 1
    assert takeover[0].detail["failsafe"] == (
        "intended_offboard" if cm else "system_status_critical"
    )
    refused = r.refusals()
    assert len(refused) == 1
    assert str(refused[0].detail["reason"]).startswith("unrequested_exit_to:POSCTL")
    assert refused[0].detail["message"] == RETURNED
    assert r.machine.state == "taken_over"


@pytest.mark.parametrize("within_s", [0.4, 1.0, 2.9])
def test_operator_hold_then_offboard_within_seconds_engages(within_s: float) -> None:
    # Intended LOITER -> OFFBOARD is the operator's, however soon after the exit.
    hold = [CM(5.0, LOITER, LOITER), HB(5.2, LOITER)]
    t = 5.0 + within_s
    r = run([*engaged_at(), *hold, CM(t, OFF, OFF), HB(t + 0.3, OFF)], end=9.0)
    assert r.names().count("engaged") == 2, r.events
    assert r.refusals() == []
    assert [e.detail.get("failsafe") for e in r.events if e.name == "takeover"] == [None]
    assert r.machine.engaged


def test_operator_hold_then_offboard_without_current_mode_keeps_the_window() -> None:
    # Older PX4 (heartbeats only) and status ACTIVE: a Hold and a failsafe look the same
    # (the fake, like some PX4 builds, may not report CRITICAL): today's 3 s window stays,
    # but the operator is told why.
    r = run([*engaged_at(current_mode=False), HB(4.0, LOITER), HB(5.0, OFF)], end=6.0)
    assert r.names().count("engaged") == 1
    refused = r.refusals()
    assert len(refused) == 1
    assert str(refused[0].detail["reason"]).startswith("unrequested_exit_to:AUTO.LOITER:1.00s")
    assert "switch away and back to engage" in str(refused[0].detail["message"])
    # After the window a fresh switch engages.
    r = run(
        [*engaged_at(current_mode=False), HB(4.0, LOITER), *beats(5.0, 7.0, LOITER), HB(8.0, OFF)]
    )
    assert r.names().count("engaged") == 2


def test_spoofed_heartbeats_from_another_port_are_dropped() -> None:
    # Three heartbeats claiming system 1 from another UDP port (POSCTL: a takeover if
    # believed), then a fake LOITER -> OFFBOARD "switch": nothing reaches the machine.
    spoof = [HB(4.0 + 0.1 * i, POSCTL, addr=SPOOFER) for i in range(3)]
    spoof += [CM(5.0, LOITER, LOITER, addr=SPOOFER), CM(5.5, OFF, OFF, addr=SPOOFER)]
    real = [*modes(3.5, 7.0, OFF, OFF)]
    r = run([*engaged_at(), *spoof, *real], end=8.0)
    assert r.latch.address == AP
    assert r.latch.spoofed == 5
    assert r.names().count("engaged") == 1
    assert "takeover" not in r.names()
    assert r.machine.engaged


# -- more sequences --------------------------------------------------------------------


def test_failsafe_loiter_with_intended_offboard_and_status_critical_then_return() -> None:
    # As recorded on PX4 v1.16 SIH: companion silent 3 s -> LOITER / intended OFFBOARD /
    # status 5; setpoints resume -> OFFBOARD ~0.2 s later, status 4.
    failsafe = [
        CM(5.0, LOITER, OFF),
        HB(5.4, LOITER, CRITICAL),
        CM(5.5, LOITER, OFF),
        HB(6.4, LOITER, CRITICAL),
        CM(6.5, LOITER, OFF),
    ]
    back = [CM(7.4, OFF, OFF), HB(7.6, OFF), *modes(8.6, 12.0, OFF, OFF)]
    r = run([*engaged_at(), *failsafe, *back], silent=(3.9, 7.2), end=13.0)
    assert r.names().count("engaged") == 1
    assert "takeover" in r.names()
    refused = r.refusals()
    assert [e.detail["reason"] for e in refused] == [
        "unrequested_exit_to:AUTO.LOITER:intended_offboard"
    ]
    assert refused[0].detail["message"] == RETURNED
    assert r.machine.state == "taken_over"  # hold-here only, PX4 back in OFFBOARD


def test_duplicated_reports_engage_once_and_refuse_once() -> None:
    twice = lambda s: [s, s]  # noqa: E731
    steps = [
        *modes(0.0, 2.0, POSCTL, POSCTL),
        *twice(CM(3.0, OFF, OFF)),
        *twice(HB(3.5, OFF)),
        *twice(HB(4.5, OFF)),
    ]
    r = run(steps)
    assert r.names().count("engaged") == 1
    assert r.refusals() == []
    # A duplicated OFFBOARD report after a failsafe return: one refusal, not two.
    r = run([*engaged_at(), CM(5.0, LOITER, OFF), *twice(CM(6.0, OFF, OFF)), *twice(HB(6.2, OFF))])
    assert len(r.refusals()) == 1


def test_delayed_current_mode_after_the_heartbeat_still_engages() -> None:
    # The heartbeat shows OFFBOARD first and still carries the last (stale) intended mode;
    # nothing is decided until CURRENT_MODE catches up 0.4 s later.
    steps = [*modes(0.0, 2.5, POSCTL, POSCTL), HB(3.0, OFF)]
    r = run(steps, end=3.3)
    assert r.refusals() == []  # no word yet: the intended mode lags
    assert not r.machine.engaged
    r = run([*steps, CM(3.4, OFF, OFF), HB(4.0, OFF)])
    assert r.names().count("engaged") == 1
    assert r.refusals() == []
    engaged = next(e for e in r.events if e.name == "engaged")
    assert engaged.time_s == pytest.approx(3.4)


def test_delayed_current_mode_at_an_operator_hold_is_no_failsafe() -> None:
    # The heartbeat shows LOITER with the stale intended OFFBOARD, CURRENT_MODE then says the
    # operator asked for LOITER: the switch back to OFFBOARD 0.8 s later engages.
    steps = [*engaged_at(), HB(5.0, LOITER), CM(5.3, LOITER, LOITER), CM(6.1, OFF, OFF)]
    r = run(steps)
    assert r.names().count("engaged") == 2
    assert r.refusals() == []


def test_restart_seeing_offboard_first_never_engages_until_a_fresh_operator_switch() -> None:
    r = run(modes(0.0, 6.0, OFF, OFF))
    assert "engaged" not in r.names()
    refused = r.refusals()
    assert [e.detail["reason"] for e in refused] == ["no_switch_seen"]  # said once
    steps = [*modes(0.0, 6.0, OFF, OFF), CM(6.7, LOITER, LOITER), HB(7.0, LOITER)]
    steps += [CM(7.7, OFF, OFF), HB(8.0, OFF)]
    r = run(steps)
    assert r.names().count("engaged") == 1
    assert next(e for e in r.events if e.name == "engaged").time_s == pytest.approx(7.7)


def test_restart_seeing_offboard_first_with_heartbeats_only() -> None:
    r = run(beats(0.0, 6.0, OFF))
    assert "engaged" not in r.names()
    assert [e.detail["reason"] for e in r.refusals()] == ["no_switch_seen"]
    r = run([*beats(0.0, 6.0, OFF), HB(7.0, POSCTL), HB(8.0, OFF)])
    assert r.names().count("engaged") == 1


@pytest.mark.parametrize(
    ("gap_s", "engages"),
    [(1.0, True), (1.4, True), (1.6, False), (2.0, False)],
)
def test_heartbeats_only_a_switch_counts_between_reports_close_enough(
    gap_s: float, engages: bool
) -> None:
    # A daemon streaming long since: POSCTL at 10 s, the next report OFFBOARD ``gap_s`` later
    # (a late or lost heartbeat). Across a lost one the change was not seen.
    r = run([*beats(0.0, 10.0, POSCTL), HB(10.0 + gap_s, OFF)])
    assert ("engaged" in r.names()) is engages
    if not engages:
        assert str(r.refusals()[0].detail["reason"]).startswith("switch_not_seen")


def test_intended_mode_evidence_needs_no_consecutive_reports() -> None:
    # Only a user (or ofpilot) moves PX4's intended mode into OFFBOARD: a change seen across
    # lost reports still is the operator's switch.
    steps = [*modes(0.0, 3.0, LOITER, LOITER), CM(5.6, OFF, OFF), HB(6.0, OFF)]
    r = run(steps)
    assert r.names().count("engaged") == 1


def test_stale_current_mode_falls_back_to_heartbeats() -> None:
    # CURRENT_MODE stops (e.g. its stream lost): heartbeats 3 s later carry no intended mode
    # and the heartbeat rule decides (here: a switch between consecutive reports).
    steps = [*modes(0.0, 2.0, POSCTL, POSCTL), *beats(3.0, 6.0, POSCTL), HB(7.0, OFF)]
    r = run(steps)
    assert r.names().count("engaged") == 1


def test_after_a_link_fault_offboard_all_along_never_re_engages() -> None:
    # The link is lost from 4.1 to 8 s (no reports): the machine faults and latches. Reports
    # resume in OFFBOARD with intended OFFBOARD: no engage, and the operator is told ...
    steps = [*engaged_at(), *modes(3.5, 4.0, OFF, OFF), *modes(8.0, 12.0, OFF, OFF)]
    r = run_with_fault(steps, fault=(4.1, 8.0))
    assert r.names().count("engaged") == 1
    assert r.machine.state == "faulted"
    assert [e.detail["reason"] for e in r.refusals()] == ["no_switch_seen"]
    # ... until the operator switches away and back.
    r = run_with_fault([*steps, CM(12.5, LOITER, LOITER), CM(13.0, OFF, OFF)], fault=(4.1, 8.0))
    assert r.names().count("engaged") == 2


def run_with_fault(steps: list[Step], *, fault: tuple[float, float]) -> Run:
    """``run`` with the link lost from fault[0] to fault[1] (reports in between dropped)."""
    kept = [s for s in steps if not (fault[0] <= s.t < fault[1])]
    r = run([s for s in kept if s.t < fault[0]], end=fault[0])
    m = r.machine
    r.events += m.on_link(time_s=fault[0], connected=False)
    r.events += m.on_link(time_s=fault[1], connected=True)
    reports = ModeReports("px4")
    later = sorted((s for s in kept if s.t >= fault[1]), key=lambda s: s.t)
    end = max(s.t for s in steps) + 1.0
    k = 0
    while (t := round(fault[1] + 0.05 * k, 6)) <= end + 1e-9:
        while later and later[0].t <= t + 1e-9:
            r.events += deliver(r, reports, later.pop(0))
        m.on_pose(VehicleState(t, 0.0, 0.0, -2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        sp, ev = m.tick(time_s=t)
        r.events += ev
        if sp is not None:
            m.on_sent(time_s=t)
        k += 1
    return r


def test_our_own_request_engages_with_heartbeats_only() -> None:
    # The auto policy: ofpilot asks for OFFBOARD itself, soon after the link came up.
    steps: list[Step] = [HB(0.0, POSCTL), Requested(0.7, OFF), HB(1.0, OFF), HB(2.0, OFF)]
    r = run(steps)
    assert "engage_refused" in r.names()  # stream not up 1.5 s when the switch was seen
    r = run([*beats(0.0, 2.0, POSCTL), Requested(2.7, OFF), HB(3.0, OFF)])
    assert r.names().count("engaged") == 1


# -- the real PX4 recording ------------------------------------------------------------

RECORDINGS = Path(__file__).parents[2] / ".." / "shared" / "real-px4"
TRACE_OFFSET_S = 0.964  # trace time = the companion's clock - this (the 511 ack, 0.004 s in)


def _trace_steps(path: Path) -> list[Step]:
    """HEARTBEAT and CURRENT_MODE of a tlog (8-byte big-endian µs stamp, then a frame)."""
    from pymavlink.dialects.v20 import all as mavlink

    data = path.read_bytes()
    mav = mavlink.MAVLink(None)
    mav.robust_parsing = True
    steps: list[Step] = []
    i, t0 = 0, None
    while i + 10 < len(data):
        (us,) = struct.unpack(">Q", data[i : i + 8])
        magic, n = data[i + 8], data[i + 9]
        size = (12 + n + (13 if data[i + 10] & 1 else 0)) if magic == 0xFD else 8 + n
        frame = data[i + 8 : i + 8 + size]
        i += 8 + size
        t0 = us if t0 is None else t0
        t = (us - t0) / 1e6
        for m in mav.parse_buffer(frame) or []:
            if m.get_type() == "HEARTBEAT":
                armed = bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                steps.append(HB(t, px4_mode_name(m.custom_mode), m.system_status, armed))
            elif m.get_type() == "CURRENT_MODE":
                steps.append(
                    CM(t, px4_mode_name(m.custom_mode), px4_mode_name(m.intended_custom_mode))
                )
    return steps


def test_the_recorded_px4_session_engages_exactly_on_the_operators_switches() -> None:
    # PX4 v1.16 SIH (shared/real-px4): OFFBOARD + arm at ~4 s; companion silent 3 s -> failsafe
    # LOITER / intended OFFBOARD / status 5 at 45 s, PX4 back in OFFBOARD by itself at 46.9 s;
    # an operator-like switch to LOITER at 53 s and back to OFFBOARD at 58 s; LAND at 63 s.
    trace, sent = (
        RECORDINGS / "px4-sih-offboard-trace.tlog",
        RECORDINGS / "px4-sih-offboard-sent.csv",
    )
    if not (trace.is_file() and sent.is_file()):
        pytest.skip(f"PX4 recordings missing in {RECORDINGS.resolve()}")
    steps = _trace_steps(trace)
    with sent.open() as f:
        sends = [
            float(r["t_s"]) - TRACE_OFFSET_S for r in csv.DictReader(f) if r["what"] == "setpoint"
        ]
    silence = max(itertools.pairwise(sends), key=lambda p: p[1] - p[0])
    assert 2.9 < silence[1] - silence[0] < 3.1
    r = run(steps, end=steps[-1].t + 0.5, silent=(silence[0] + 0.01, silence[1]))
    got = [
        (round(e.time_s), e.name, e.detail.get("failsafe") or e.detail.get("reason"))
        for e in r.events
        if e.name in ("engaged", "takeover", "engage_refused")
    ]
    assert got == [
        (5, "engaged", None),  # armed in OFFBOARD after the switch (landed state not fed)
        (45, "takeover", "intended_offboard"),  # the offboard-loss failsafe
        (47, "engage_refused", "unrequested_exit_to:AUTO.LOITER:intended_offboard"),
        (58, "engaged", None),  # the operator's LOITER -> OFFBOARD
        (63, "takeover", None),  # LAND
    ]
