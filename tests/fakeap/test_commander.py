"""The fake's commander on its own: arming, modes and PX4's offboard-loss failsafe, stepped by
hand through time (no sockets, no MAVLink; the same rules as MAVLink answers: test_px4_model.py,
the failsafe over UDP: tests/link/test_fakeap.py)."""

from __future__ import annotations

import pytest

from ofpilot.fakeap.autopilot import COPTER_DEFAULT_PARAMS, PX4_DEFAULT_PARAMS
from ofpilot.fakeap.commander import PX4_FAILSAFE_LATENCY_S, Commander, Result
from ofpilot.link.modes import COPTER_MODES, PX4_MODES

LOSS_S = 1.0 + PX4_FAILSAFE_LATENCY_S  # COM_OF_LOSS_T 1.0 (PX4: ~1.07 s)
A, D = Result.ACCEPTED, Result.DENIED


def px4(**params: float) -> Commander:
    table = dict(PX4_DEFAULT_PARAMS)
    for name, value in params.items():
        table[name] = (value, table[name][1])
    return Commander("px4", table)


def run(c: Commander, t0: float, t1: float, dt: float = 0.01) -> None:
    """Tick ``c`` at ``dt`` from ``t0`` to ``t1``, no setpoints."""
    for k in range(round((t1 - t0) / dt) + 1):
        c.tick(t0 + k * dt)


def offboard_armed(c: Commander, t: float = 1.0) -> float:
    """Setpoints flowing, OFFBOARD, armed at ``t``: returns the last setpoint's time."""
    c.offboard_setpoint(t)
    assert c.request_mode("OFFBOARD", now_s=t)[0] == A
    assert c.arm(now_s=t) == A
    return t


@pytest.mark.parametrize(
    ("personality", "boots_in", "modes"),
    [("px4", "POSCTL", PX4_MODES), ("ardupilot", "STABILIZE", COPTER_MODES)],
)
def test_the_mode_table(personality: str, boots_in: str, modes: dict[str, object]) -> None:
    params = PX4_DEFAULT_PARAMS if personality == "px4" else COPTER_DEFAULT_PARAMS
    c = Commander(personality, dict(params))  # type: ignore[arg-type]
    assert (c.mode, c.intended_mode, c.mode_history) == (boots_in, boots_in, [(0.0, boots_in)])
    assert all(c.known_mode(m) for m in modes)
    assert not c.known_mode("GUIDED" if personality == "px4" else "OFFBOARD")
    assert c.request_mode("NOT_A_MODE", now_s=1.0) == (D, False)
    assert c.mode == boots_in


def test_px4_offboard_needs_setpoints_to_arm_or_to_switch_in_armed() -> None:
    c = px4()
    # Disarmed: OFFBOARD accepted with no setpoints ...
    assert c.request_mode("OFFBOARD", now_s=1.0) == (A, True)
    # ... but arming in OFFBOARD is refused until setpoints flow.
    assert c.arm(now_s=1.0) == D
    c.offboard_setpoint(1.1)
    assert c.arm(now_s=1.2) == A
    # Armed in POSCTL: switching to OFFBOARD needs a setpoint within COM_OF_LOSS_T.
    assert c.request_mode("POSCTL", now_s=1.3) == (A, True)
    assert c.request_mode("OFFBOARD", now_s=2.15) == (D, False)
    # Setpoints count as offboard signal even outside OFFBOARD.
    c.offboard_setpoint(2.2)
    assert c.mode == "POSCTL"
    assert c.request_mode("OFFBOARD", now_s=3.2) == (A, True)


def test_offboard_loss_holds_after_the_timeout_then_lands_after_com_fail_act_t() -> None:
    c = px4(COM_FAIL_ACT_T=0.5)
    last = offboard_armed(c)
    run(c, last, last + LOSS_S - 0.01)
    assert c.mode == "OFFBOARD"
    assert not c.failsafe_active
    assert c.tick(last + LOSS_S + 0.001)
    t_fs = last + LOSS_S + 0.001
    assert (c.mode, c.intended_mode, c.failsafe_active) == ("AUTO.LOITER", "OFFBOARD", True)
    assert c.mode_history[-1] == (t_fs, "AUTO.LOITER")
    run(c, t_fs, t_fs + 0.5)
    assert c.mode == "AUTO.LOITER"
    assert c.tick(t_fs + 0.51)
    assert (c.mode, c.intended_mode) == ("AUTO.LAND", "OFFBOARD")
    # Setpoints resume: PX4 returns to OFFBOARD by itself, the failsafe is over.
    assert c.offboard_setpoint(t_fs + 0.6)
    assert (c.mode, c.failsafe_active) == ("OFFBOARD", False)
    assert c.mode_history[-1] == (t_fs + 0.6, "OFFBOARD")


@pytest.mark.parametrize(
    ("action", "after"), [(0, "AUTO.LAND"), (4, "AUTO.LAND"), (5, "AUTO.LOITER")]
)
def test_the_failsafe_action_is_com_obl_rc_act(action: int, after: str) -> None:
    c = px4(COM_OBL_RC_ACT=action, COM_FAIL_ACT_T=1.0)
    last = offboard_armed(c)
    run(c, last, last + LOSS_S + 2.0)
    assert c.mode == after
    assert c.failsafe_active


def test_no_failsafe_while_disarmed_or_outside_offboard() -> None:
    c = px4()
    c.request_mode("OFFBOARD", now_s=0.5)
    run(c, 0.5, 5.0)  # disarmed in OFFBOARD, no setpoints
    assert (c.mode, c.failsafe_active) == ("OFFBOARD", False)
    last = offboard_armed(c, 5.0)
    c.request_mode("AUTO.LOITER", now_s=5.1)
    run(c, last, last + 5.0)
    assert (c.mode, c.failsafe_active) == ("AUTO.LOITER", False)


def test_an_operator_switch_changes_the_intention_and_ends_the_failsafe() -> None:
    c = px4(COM_OBL_RC_ACT=5)
    last = offboard_armed(c)
    run(c, last, last + LOSS_S + 0.1)
    assert c.failsafe_active
    assert c.set_mode("POSCTL", now_s=3.0, by="operator")
    assert (c.mode, c.intended_mode, c.failsafe_active) == ("POSCTL", "POSCTL", False)
    # Setpoints now bring no return to OFFBOARD: the user asked for another mode.
    assert not c.offboard_setpoint(3.1)
    assert c.mode == "POSCTL"
    # A failsafe's switch leaves the intention; a commanded one into the mode it is already in
    # changes the intention alone.
    assert c.set_mode("AUTO.LOITER", now_s=3.2, by="failsafe")
    assert c.intended_mode == "POSCTL"
    assert not c.set_mode("AUTO.LOITER", now_s=3.3, by="command")
    assert (c.mode, c.intended_mode) == ("AUTO.LOITER", "AUTO.LOITER")


def test_vehicle_status_is_fresh_at_2_hz_and_on_every_change() -> None:
    c = px4()
    seen = c.status_count
    published: list[bool] = []

    def fresh() -> bool:  # as one link sees it: a publication since it last looked
        nonlocal seen
        out, seen = c.status_count != seen, c.status_count
        return out

    c.tick(0.0)
    published.append(fresh())
    published.append(fresh())
    c.tick(0.3)
    published.append(fresh())
    c.tick(0.5)
    published.append(fresh())
    c.set_mode("AUTO.LOITER", now_s=0.6, by="command")
    published.append(fresh())
    c.set_mode("AUTO.LOITER", now_s=0.7, by="command")  # no change: nothing published
    published.append(fresh())
    assert published == [True, False, False, True, True, False]


def test_an_injected_rejection_denies_that_many_requests() -> None:
    c = px4()
    c.reject_modes["AUTO.LOITER"] = 2
    assert c.request_mode("AUTO.LOITER", now_s=1.0) == (D, False)
    assert c.request_mode("AUTO.LOITER", now_s=1.1) == (D, False)
    assert c.request_mode("AUTO.LOITER", now_s=1.2) == (A, True)


def test_disarm_is_refused_in_the_air_unless_forced() -> None:
    c = px4()
    offboard_armed(c)
    assert c.disarm(on_ground=False, force=False) == D
    assert c.armed
    assert c.disarm(on_ground=False, force=True) == A
    assert not c.armed


def test_a_landing_disarms_com_disarm_land_after_the_land_detector() -> None:
    c = px4(COM_DISARM_LAND=2.0)
    offboard_armed(c)
    c.request_mode("AUTO.LAND", now_s=2.0)
    assert not c.landed(now_s=5.0, land_detected_s=None)  # still in the air
    assert not c.landed(now_s=5.0, land_detected_s=3.0)
    assert c.armed
    assert c.landed(now_s=5.01, land_detected_s=3.0)
    assert not c.armed


def test_ardupilot_refuses_to_arm_while_its_prearm_checks_fail_and_has_no_offboard_failsafe() -> (
    None
):
    c = Commander("ardupilot", dict(COPTER_DEFAULT_PARAMS), arm_refused_for_s=2.0)
    assert c.request_mode("GUIDED", now_s=0.5) == (A, True)
    assert c.arm(now_s=1.0) == Result.FAILED
    assert c.arm(now_s=1.5) == Result.FAILED
    assert c.arm_refusals == 2
    assert c.arm(now_s=2.0) == A
    run(c, 2.0, 10.0)  # no targets at all
    assert (c.mode, c.failsafe_active) == ("GUIDED", False)
