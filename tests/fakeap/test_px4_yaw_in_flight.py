"""The vehicle model's yaw against PX4 v1.16 SIH's in flight: the daemon's own yaw setpoints
(``../shared/real-px4/ofpilot-l-shape-*.mcap``, 75 s each of 1 Hz heading steps of a few
degrees to tens) drive the model's yaw loop, and the model's yaw must follow the yaw PX4
reported. The 90 deg step of the offboard recording (``test_px4_recordings.py``) checks the
large-signal end; this checks the regime guidance flies in, where PX4 answers with a lag of
~0.55 s and overshoots (the 0.1-0.5 Hz part of its yaw is ~1.1 x the setpoint's).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest
from scipy.signal import butter, sosfiltfilt

from ofpilot.messages import Setpoint
from ofpilot.record import LogReader
from ofpilot.sim.vehicle import PX4_SIH_VEHICLE, TruthState, step
from tests.fakeap.recordings import RECORDINGS

FLIGHTS = ("ofpilot-l-shape-vs-px4-sih.mcap", "ofpilot-l-shape-vs-px4-sih-pymavlink.mcap")
DT_S = 0.01  # the rate the model was fitted at


def _flight(name: str) -> tuple[np.ndarray, np.ndarray]:
    """(setpoints: time, yaw), (reported: time, yaw, yaw rate), on the log's clock."""
    path = RECORDINGS / name
    if not path.is_file():
        why = f"PX4 daemon log missing: {Path(path).resolve()}"
        if os.environ.get("CI") == "true":
            pytest.fail(why)
        pytest.skip(why)
    r = LogReader(path)
    sp: list[tuple[float, float]] = []
    st: list[tuple[float, float, float]] = []
    for schema, ch, m in r.messages(["/setpoint", "/vehicle/state"]):
        d = r.decode(ch, schema, m.data)
        t = m.log_time / 1e9
        if ch.topic == "/setpoint":
            sp.append((t, d.yaw_rad))
        else:
            st.append((t, d.yaw_rad, d.yaw_rate_rad_s))
    return np.array(sp), np.array(st)


def _model_yaw(sp: np.ndarray, st: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The model's yaw (unwrapped) at DT_S from the first report on, each setpoint held until
    the next; the position setpoint is the vehicle's own place, so only the yaw loop acts."""
    ts = np.arange(st[0, 0], st[-1, 0], DT_S)
    s = TruthState(ts[0], 0.0, 0.0, -1.5, yaw_rad=st[0, 1], yaw_rate_rad_s=st[0, 2])
    held = np.searchsorted(sp[:, 0], ts, side="right") - 1
    out = np.empty(len(ts))
    for i, t in enumerate(ts):
        out[i] = s.yaw_rad
        if held[i] >= 0:
            target = Setpoint(t, s.north_m, s.east_m, -1.5, float(sp[held[i], 1]), "guidance")
            s = step(s, target, DT_S, PX4_SIH_VEHICLE)
    return ts, np.unwrap(out)


def _band(ts: np.ndarray, x: np.ndarray) -> np.ndarray:
    sos = butter(2, [0.1, 0.5], btype="band", fs=1.0 / (ts[1] - ts[0]), output="sos")
    out: np.ndarray = sosfiltfilt(sos, x)
    return out


def _lag_and_ratio(ts: np.ndarray, x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """How late y follows x (s, the best correlation of their 0.1-0.5 Hz parts) and how large
    y's part is against x's there."""
    xf, yf = _band(ts, x), _band(ts, y)
    shifts = range(int(1.5 / DT_S))
    corr = [np.corrcoef(xf[: len(xf) - k], yf[k:])[0, 1] for k in shifts]
    k = int(np.argmax(corr))
    return k * DT_S, float(np.std(yf[k:]) / np.std(xf[: len(xf) - k]))


@pytest.mark.parametrize("name", FLIGHTS)
def test_the_model_follows_px4s_yaw_in_flight(name: str) -> None:
    sp, st = _flight(name)
    ts, model = _model_yaw(sp, st)
    px4 = np.interp(ts, st[:, 0], np.unwrap(st[:, 1]))
    setpoint = np.interp(ts, sp[:, 0], np.unwrap(sp[:, 1]))
    error = (model - px4 + math.pi) % (2 * math.pi) - math.pi
    # The fitted yaw loop: 0.022-0.024 rad RMS on these flights (the loop fitted to the 90 deg
    # step alone: 0.045-0.048).
    assert float(np.sqrt(np.mean(error**2))) < 0.032
    lag_px4, ratio_px4 = _lag_and_ratio(ts, setpoint, px4)
    lag_model, ratio_model = _lag_and_ratio(ts, setpoint, model)
    assert lag_px4 == pytest.approx(0.55, abs=0.05)  # the recording itself
    assert ratio_px4 > 1.05  # PX4 overshoots the small steps
    assert lag_model == pytest.approx(lag_px4, abs=0.04)
    assert ratio_model == pytest.approx(ratio_px4, abs=0.05)
