"""The recordings of a real PX4 v1.16 SIH (``../shared/real-px4``), a lockstep replay of what the
companion sent into the fake autopilot, and the measures both answers are compared by.

Times are the companion's clock (``*-sent.csv``, seconds from its start). The trace's own clock
is shifted onto it by the smallest command -> COMMAND_ACK delay (the ack cannot precede the
command), which puts it within a few milliseconds.
"""

from __future__ import annotations

import ast
import csv
import math
import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import all as mavlink

from ofpilot.fakeap.autopilot import FakeAutopilotConfig
from ofpilot.fakeap.lockstep import LockstepFake
from ofpilot.link.modes import px4_custom_mode

RECORDINGS = Path(__file__).parents[2] / ".." / "shared" / "real-px4"
SENT = "px4-sih-offboard-sent.csv"
PHASES = "px4-sih-offboard-phases.csv"
TRACE = "px4-sih-offboard-trace.tlog"

OFFBOARD = px4_custom_mode("OFFBOARD")
LOITER = px4_custom_mode("AUTO.LOITER")
LAND = px4_custom_mode("AUTO.LAND")


def recordings_dir() -> Path:
    """The recordings' folder; a missing one skips (fails under CI=true, which has them)."""
    missing = [n for n in (SENT, PHASES, TRACE) if not (RECORDINGS / n).is_file()]
    if missing:
        why = f"PX4 recordings missing in {RECORDINGS.resolve()}: {', '.join(missing)}"
        if os.environ.get("CI") == "true":
            pytest.fail(why)
        pytest.skip(why)
    return RECORDINGS


# -- what the companion sent ------------------------------------------------------------------


@dataclass(frozen=True)
class Sent:
    """``*-sent.csv``: setpoints ``(t, north, east, down, yaw)`` and commands
    ``(t, command, params)``; ``phases`` from ``*-phases.csv``."""

    setpoints: np.ndarray
    commands: list[tuple[float, int, tuple[float, ...]]]
    phases: list[tuple[float, str]]

    def phase(self, prefix: str) -> float:
        return next(t for t, name in self.phases if name.startswith(prefix))

    def silence(self) -> tuple[float, float]:
        """(last setpoint before the companion fell silent, first one after)."""
        t = self.setpoints[:, 0]
        i = int(np.argmax(np.diff(t)))
        return float(t[i]), float(t[i + 1])

    def target_at(self, t_s: float) -> np.ndarray:
        """The newest setpoint sent at or before ``t_s``: (north, east, down, yaw)."""
        i = int(np.searchsorted(self.setpoints[:, 0], t_s, side="right")) - 1
        return self.setpoints[max(i, 0), 1:]

    def steps(self) -> list[tuple[float, np.ndarray]]:
        """(time, change of (north, east, down, yaw)) of every change of target."""
        sp = self.setpoints
        out = []
        for i in range(1, len(sp)):
            d = sp[i, 1:] - sp[i - 1, 1:]
            if np.any(np.abs(d) > 1e-6):
                out.append((float(sp[i, 0]), d))
        return out


def load_sent(folder: Path) -> Sent:
    setpoints: list[list[float]] = []
    commands: list[tuple[float, int, tuple[float, ...]]] = []
    with (folder / SENT).open() as fh:
        for row in csv.DictReader(fh):
            t = float(row["t_s"])
            if row["what"] == "setpoint":
                setpoints.append(
                    [t, *(float(row[k]) for k in ("north_m", "east_m", "down_m", "yaw_rad"))]
                )
            else:  # "176 (1, 6, 0)": command number, then its params
                number, _, rest = row["detail"].partition(" ")
                params = ast.literal_eval(rest) if rest.strip() else ()
                commands.append((t, int(number), tuple(float(p) for p in params)))
    with (folder / PHASES).open() as fh:
        phases = [(float(r["t_s"]), r["phase"]) for r in csv.DictReader(fh)]
    return Sent(np.array(setpoints), commands, phases)


# -- an autopilot's answer --------------------------------------------------------------------


@dataclass
class Flight:
    """What an autopilot sent, by type, on the companion's clock."""

    pos_t: np.ndarray = field(default_factory=lambda: np.empty(0))
    pos: np.ndarray = field(default_factory=lambda: np.empty((0, 3)))  # north, east, down, m
    vel: np.ndarray = field(default_factory=lambda: np.empty((0, 3)))  # m/s, NED
    att_t: np.ndarray = field(default_factory=lambda: np.empty(0))
    att: np.ndarray = field(default_factory=lambda: np.empty((0, 6)))
    """roll, pitch, yaw, rad; roll, pitch, yaw rates, rad/s"""
    heartbeats: list[tuple[float, int, int, int]] = field(default_factory=list)
    """t, custom_mode, system_status, base_mode"""
    current_modes: list[tuple[float, int, int, int]] = field(default_factory=list)
    """t, standard_mode, custom_mode, intended_custom_mode"""
    acks: list[tuple[float, int, int]] = field(default_factory=list)  # t, command, result
    landed: list[tuple[float, int]] = field(default_factory=list)  # t, landed_state
    times: dict[str, list[float]] = field(default_factory=dict)
    mode_history: list[tuple[float, str]] = field(default_factory=list)
    """The fake's own record of its mode changes (empty for the real PX4)."""

    def rate_hz(self, name: str, lo: float, hi: float) -> float:
        ts = [t for t in self.times.get(name, []) if lo <= t < hi]
        return (len(ts) - 1) / (ts[-1] - ts[0]) if len(ts) > 1 else 0.0


def flight_from(messages: Iterable[tuple[float, Any]], shift_s: float = 0.0) -> Flight:
    pos: list[list[float]] = []
    att: list[list[float]] = []
    f = Flight()
    for t_raw, m in messages:
        t = t_raw - shift_s
        name = m.get_type()
        f.times.setdefault(name, []).append(t)
        if name == "LOCAL_POSITION_NED":
            pos.append([t, m.x, m.y, m.z, m.vx, m.vy, m.vz])
        elif name == "ATTITUDE":
            att.append([t, m.roll, m.pitch, m.yaw, m.rollspeed, m.pitchspeed, m.yawspeed])
        elif name == "HEARTBEAT" and m.get_srcComponent() == 1:
            f.heartbeats.append((t, m.custom_mode, m.system_status, m.base_mode))
        elif name == "CURRENT_MODE":
            f.current_modes.append((t, m.standard_mode, m.custom_mode, m.intended_custom_mode))
        elif name == "COMMAND_ACK":
            f.acks.append((t, m.command, m.result))
        elif name == "EXTENDED_SYS_STATE":
            f.landed.append((t, m.landed_state))
    p, a = np.array(pos), np.array(att)
    f.pos_t, f.pos, f.vel = p[:, 0], p[:, 1:4], p[:, 4:7]
    f.att_t, f.att = a[:, 0], a[:, 1:7]
    return f


def load_trace(folder: Path, sent: Sent) -> Flight:
    """The real PX4's answer, moved onto the companion's clock."""
    conn = mavutil.mavlink_connection(str(folder / TRACE), dialect="all")
    messages: list[tuple[float, Any]] = []
    while (m := conn.recv_match()) is not None:
        messages.append((m._timestamp, m))
    acks = [(t, m.command) for t, m in messages if m.get_type() == "COMMAND_ACK"]
    # Pair each command with its ack, in order (a DO_SET_MODE may be acknowledged twice).
    shift, k = math.inf, 0
    for t_cmd, cmd, _ in sent.commands:
        while k < len(acks) and acks[k][1] != cmd:
            k += 1
        if k == len(acks):
            break
        shift = min(shift, acks[k][0] - t_cmd)
        k += 1
        while k < len(acks) and acks[k][1] == cmd and acks[k][0] - acks[k - 1][0] < 0.1:
            k += 1
    assert math.isfinite(shift), "no COMMAND_ACK in the trace pairs with a command sent"
    return flight_from(messages, shift)


def replay(sent: Sent, *, seed: int = 0, **config: Any) -> Flight:
    """Replay the companion's stream into the fake autopilot in lockstep (its heartbeat at 1 Hz,
    every setpoint and command at its recorded time, as MAVLink bytes) and return its answer.
    The recorded PX4 ran with COM_OBL_RC_ACT = 5 (Hold), so does the fake."""
    fake = LockstepFake(FakeAutopilotConfig(seed=seed, **config))
    fake.ap.params["COM_OBL_RC_ACT"] = (5, mavlink.MAV_PARAM_TYPE_INT32)
    c = fake.companion
    events: list[tuple[float, Any]] = []
    t_end = max(t for t, _ in sent.phases)
    t_hb = min(t for t, _ in sent.phases)
    while t_hb < t_end:
        hb = c.heartbeat_encode(
            mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 4
        )
        events.append((t_hb, hb))
        t_hb += 1.0
    for t, n, e, d, yaw in sent.setpoints:
        msg = c.set_position_target_local_ned_encode(
            int(t * 1000), 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0x9F8, n, e, d, 0, 0, 0, 0, 0, 0,
            yaw, 0,
        )  # fmt: skip
        events.append((float(t), msg))
    for t, cmd, params in sent.commands:
        p = [*params, *([0.0] * (7 - len(params)))]
        events.append((t, c.command_long_encode(1, 1, cmd, 0, *p)))
    for t, msg in sorted(events, key=lambda e: e[0]):
        fake.advance_to(t)
        fake.send(msg)
    fake.advance_to(t_end)
    flight = flight_from(fake.received)
    flight.mode_history = list(fake.ap.commander.mode_history)
    return flight


# -- measures ---------------------------------------------------------------------------------


def changes(seq: Iterable[tuple[Any, ...]]) -> list[tuple[Any, ...]]:
    """``seq`` without repeats of the same value (times dropped: ``item[1:]``)."""
    out: list[tuple[Any, ...]] = []
    for item in seq:
        if not out or out[-1] != item[1:]:
            out.append(item[1:])
    return out


def first_time(seq: Iterable[tuple[Any, ...]], after: float, pred: Any) -> float:
    return next(item[0] for item in seq if item[0] > after and pred(item))


@dataclass(frozen=True)
class StepResponse:
    size: float  # m, along the step
    t50_s: float
    t90_s: float
    peak_speed_m_s: float
    overshoot_m: float
    peak_accel_m_s2: float


def step_response(f: Flight, t0: float, axis: np.ndarray, window_s: float = 5.0) -> StepResponse:
    """The response along ``axis`` (unit, NED) to a position step sent at ``t0``, measured from
    where the vehicle was to where it settled (its mean over the window's last second): a
    hold wanders ~0.3 m around the target sent, the real PX4's as the fake's. The overshoot is
    past the settled position, within ``window_s``."""
    m = (f.pos_t >= t0) & (f.pos_t < t0 + window_s)
    p0 = f.pos[np.searchsorted(f.pos_t, t0)]
    s = (f.pos[m] - p0) @ axis
    v = f.vel[m] @ axis
    tt = f.pos_t[m] - t0
    size = float(s[tt >= window_s - 1.0].mean())

    def reach(frac: float) -> float:
        hit = s >= frac * size
        return float(tt[np.argmax(hit)]) if hit.any() else math.inf

    a = np.diff(v) / np.maximum(np.diff(tt), 1e-3)
    a = np.convolve(a, np.ones(3) / 3, mode="same")  # 0.1 s at ~30 Hz
    return StepResponse(
        size, reach(0.5), reach(0.9), float(v.max()), max(0.0, float(s.max()) - size),
        float(a.max()),
    )  # fmt: skip


def lean_into(f: Flight, t0: float, axis: np.ndarray, window_s: float = 1.0) -> float:
    """The largest tilt toward ``axis`` (horizontal, NED) within ``window_s`` of ``t0``, rad,
    from ATTITUDE: > 0 leaning into the step (nose down forward, right wing down to the right)."""
    m = (f.att_t >= t0) & (f.att_t < t0 + window_s)
    yaw = f.att[np.searchsorted(f.att_t, t0), 2]
    fwd = axis[0] * math.cos(yaw) + axis[1] * math.sin(yaw)
    right = -axis[0] * math.sin(yaw) + axis[1] * math.cos(yaw)
    lean = -f.att[m, 1] * fwd + f.att[m, 0] * right
    return float(lean[np.argmax(np.abs(lean))])


@dataclass(frozen=True)
class YawResponse:
    size_rad: float
    t90_s: float
    peak_rate_rad_s: float
    t_peak_rate_s: float
    overshoot_rad: float
    settle_s: float  # when it last left +-10 % of the step around the target


def yaw_response(f: Flight, t0: float, target: float, window_s: float = 5.0) -> YawResponse:
    m = (f.att_t >= t0) & (f.att_t < t0 + window_s)
    tt = f.att_t[m] - t0
    y = f.att[m, 2]
    d = math.remainder(target - y[0], 2 * math.pi)
    s = np.array([math.remainder(v - y[0], 2 * math.pi) for v in y]) * math.copysign(1.0, d)
    size = abs(d)
    rate = np.abs(f.att[m, 5])
    out = np.nonzero(np.abs(s - size) > 0.1 * size)[0]
    settle = float(tt[out[-1] + 1]) if len(out) and out[-1] + 1 < len(tt) else math.inf
    return YawResponse(
        size, float(tt[np.argmax(s >= 0.9 * size)]), float(rate.max()),
        float(tt[np.argmax(rate)]), max(0.0, float(s.max()) - size), settle,
    )  # fmt: skip


@dataclass(frozen=True)
class Jitter:
    roll_rate_sd: float
    pitch_rate_sd: float
    yaw_rate_sd: float
    roll_hf: float  # fraction of the rate's power above 4 Hz
    pitch_hf: float
    roll_sd_rad: float
    pitch_sd_rad: float


def jitter(f: Flight, lo: float, hi: float) -> Jitter:
    m = (f.att_t >= lo) & (f.att_t < hi)
    t, a = f.att_t[m], f.att[m]
    tu = np.arange(t[0], t[-1], 0.01)

    def hf(col: int) -> float:
        x = np.interp(tu, t, a[:, col])
        x = x - x.mean()
        freq = np.fft.rfftfreq(len(x), 0.01)
        power = np.abs(np.fft.rfft(x * np.hanning(len(x)))) ** 2
        return float(power[freq > 4.0].sum() / power[1:].sum())

    return Jitter(
        float(a[:, 3].std()), float(a[:, 4].std()), float(a[:, 5].std()), hf(3), hf(4),
        float(a[:, 0].std()), float(a[:, 1].std()),
    )  # fmt: skip


def hold_error(f: Flight, sent: Sent, windows: list[tuple[float, float]]) -> np.ndarray:
    """Horizontal distance from the target sent, m, at every LOCAL_POSITION_NED in
    ``windows``."""
    out = []
    for lo, hi in windows:
        m = (f.pos_t >= lo) & (f.pos_t < hi)
        for t, p in zip(f.pos_t[m], f.pos[m], strict=True):
            target = sent.target_at(t)
            out.append(math.hypot(p[0] - target[0], p[1] - target[1]))
    return np.array(out)


def hover_windows(sent: Sent) -> list[tuple[float, float]]:
    """Where the vehicle holds a fixed OFFBOARD target, settled (4 s after a step, 3 s after a
    yaw or a mode change), until the next event."""
    names = ["hover", "step north", "yaw", "step east", "climb", "companion silent"]
    starts = [sent.phase(n) for n in names]
    settle = [0.0, 4.0, 3.0, 4.0, 3.0]
    out = [(starts[i] + settle[i], starts[i + 1]) for i in range(len(settle))]
    out.append((sent.phase("setpoints resume") + 3.0, sent.phase("operator-like")))
    out.append((sent.phase("switch back") + 3.0, sent.phase("land")))
    return out
