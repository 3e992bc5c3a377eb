"""One real flight: an autopilot process, the daemon as a user runs it (``ofpilot run``, its
own processes, clocks and latencies), a scripted ground station, and a referee.

The sequence, as an operator flies it:

1. the autopilot starts (the fake at the flight's start pose; a SITL at its origin);
2. the daemon starts with ``camera.source = "sim:WORLD"`` (the world at the autopilot's local
   origin, rendered from its ground truth where it sends one -- PX4 SIH -- else from the pose
   it reports), the world's goal as its mission in the local frame, ``engage = "operator"``;
3. the ground station sets the safety parameters, arms, takes off to the start height and (a
   SITL) flies to the start pose -- PX4 with DO_REPOSITION in Hold, ArduCopter with a GUIDED
   position target, then BRAKE (it holds with no stick input); PX4 flying on the relayed
   truth (``FlightSpec.pose = "truth"``: GPS off, the daemon relays SIH's ground truth as
   external vision) arms in Takeoff mode once it has a global position;
4. the operator engages: OFFBOARD (PX4) / GUIDED (ArduCopter);
5. the referee judges every pose (``Judge``) -- the autopilot's ground truth where it sends
   one, else the pose it reports -- until the goal, a collision or the world's time limit;
   then the daemon gets SIGTERM (its final hold), and everything stops.

The start pose is drawn as ``sim table`` draws it for the same seed (``World.sample_start``
with ``default_rng([seed, 0])``), so the two tables fly the same starts.
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import socket
import statistics
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import structlog

from ofpilot.link.modes import offboard_mode
from ofpilot.sim.config import SimConfig
from ofpilot.sim.metrics import yaw_rate_sign_changes_per_min
from ofpilot.sim.table import RunSummary
from ofpilot.sim.world import World, load_world
from ofpilot.sitl.autopilots import AutopilotName, AutopilotProcess, Ports, Px4Process, make
from ofpilot.sitl.ground import GroundStation, GroundStationError
from ofpilot.sitl.judge import Judge, clock_slow_s

log = structlog.get_logger("ofpilot.sitl")

EARTH_RADIUS_M = 6_378_137.0

PoseSourceName = Literal["gps", "truth"]
"""What PX4 estimates its pose from in a flight: ``gps``, SIH's simulated GPS (and IMU,
magnetometer, barometer), as it starts; ``truth``, SIH's ground truth relayed back as
external vision by the daemon (``pose.source = "autopilot-truth"``), as a vehicle flies on
motion capture indoors."""

EV_PARAMS: dict[str, float] = {
    "EKF2_EV_CTRL": 11,  # horizontal and vertical position, yaw
    "EKF2_HGT_REF": 3,  # height from vision
    "EKF2_GPS_CTRL": 0,
    "EKF2_MAG_TYPE": 5,  # no magnetometer: the heading comes from the pose
    "EKF2_EV_DELAY": 0,  # the poses carry their time
    "EKF2_BARO_CTRL": 0,  # the height from vision only
    # The ground at 0 m above sea level: EKF2 (v1.16) with an origin takes the vision height
    # as the altitude itself, so its local height is off by the origin's altitude otherwise.
    "SIH_LOC_H0": 0,
}
"""PX4 parameters of a flight on external vision (README "Motion-capture pose")."""


PX4_RIG_PARAMS: tuple[tuple[str, int], ...] = (
    ("COM_OBL_RC_ACT", 5),  # offboard loss: Hold
    ("NAV_RCL_ACT", 0),  # no RC in SITL: no RC-loss failsafe
    ("NAV_DLL_ACT", 0),
    ("COM_RCL_EXCEPT", 4),
)
"""The integer parameters the rig sets on PX4 before its takeoff (and MIS_TAKEOFF_ALT)."""


def _f32(v: float) -> float:
    return float(np.float32(v))


ENGAGE_CLEARANCE_M = 0.1
"""The switch waits for the judged pose this far outside the walls' collision boundary (or as
far as the seeded start itself, where that is nearer): a hover's wander near the start must not
begin the flight inside the boundary the referee judges."""


SIH_ORIGIN = (_f32(47.397742), _f32(8.545594), 0.0)
"""Where PX4 SIH starts the vehicle (SIH_LOC_LAT0, SIH_LOC_LON0 in deg: float parameters, so
their single-precision values; SIH_LOC_H0 set to 0 m, ``EV_PARAMS``): the origin the daemon
sends PX4 when it flies on the truth, so that the world sits where the vehicle starts, as on
GPS."""


SETUP_PHASES = ("boot", "takeoff", "to_start", "daemon", "settle", "engage")
"""The set-up's phases, in order (``FlightResult.setup_phases_s``): ``boot``, the autopilot
up and heard (with PX4 the daemon starts here too); ``takeoff``, the parameters, arming and
the climb; ``to_start``, the flight to the start pose; ``daemon``, the daemon streaming
(ArduCopter's starts here) for a second; ``settle``, at rest at the start and clear of the
walls, re-flights to the start and the wait for a fresh ground truth included; ``engage``,
the switch until the autopilot reports the offboard mode. A phase that raised is timed too
(the flight was then not flown as scripted)."""


@dataclass(frozen=True, slots=True)
class FlightSpec:
    """What to fly: world, seed, autopilot and instance (ports), where to keep the logs."""

    world: str
    seed: int
    autopilot: AutopilotName = "fake"
    instance: int = 0
    out_dir: Path | None = None
    """Keep the daemon's MCAP log and every process's output here (None: a scratch folder,
    removed after the flight)."""
    time_limit_s: float | None = None
    """Flight time limit from the engage, s (None: the world's)."""
    daemon_overrides: dict[str, dict[str, Any]] = field(default_factory=dict)
    """TOML sections merged into the daemon's configuration (e.g. ``{"link": {...}}``)."""
    boot_timeout_s: float = 90.0
    pose: PoseSourceName = "gps"
    """What the autopilot estimates its pose from (``PoseSourceName``; ``truth``: PX4 only)."""
    daemon_nice: int = 0
    """The daemon's scheduling priority (nice; its flow worker inherits it). The systemd unit
    runs it at ``Nice=-5``; where raising it is not permitted ``nice`` says so in the daemon's
    output and it runs at the normal priority."""


@dataclass
class FlightResult:
    """A flight as ``sim table`` counts it (``summary``), plus what only the real loop has."""

    summary: RunSummary
    autopilot: str
    holds: dict[str, int] = field(default_factory=dict)
    stream_jitter_p99_ms: float = math.nan
    autopilot_clock_slow_s: float = 0.0
    """Wall seconds of the flight (from the engage) in which the autopilot's clock, as the
    ground station heard it, ran below 0.8 × wall time (``judge.clock_slow_s``)."""
    engage_altitude_m: float = math.nan
    daemon_rc: int | None = None
    error: str | None = None
    """Set when the flight could not be flown as scripted (the status is then ``error``)."""
    log_path: str | None = None
    setup_s: float = 0.0
    setup_phases_s: dict[str, float] = field(default_factory=dict)
    """Wall seconds of each set-up phase that ran (``SETUP_PHASES``)."""
    judged_pose: str = "estimate"
    """What the referee judged: ``truth`` (the autopilot's ground truth) or ``estimate`` (the
    pose it reports)."""
    camera_pose: str = "estimate"
    """What the daemon's camera rendered from (its ``camera.sim_pose``)."""
    autopilot_pose: str = "gps"
    """What the autopilot estimated its pose from (``FlightSpec.pose``)."""

    def describe(self) -> str:
        """One line: where, against what, the verdict and what the real loop adds."""
        s = self.summary
        return (
            f"{s.world} seed {s.seed} against {self.autopilot}: {s.status} after "
            f"{s.flight_time_s:.1f} s, min distance {s.min_distance_m:.2f} m, engaged at "
            f"{self.engage_altitude_m:.2f} m, holds {self.holds or 'none'}, stream jitter p99 "
            f"{self.stream_jitter_p99_ms:.1f} ms, "
            + (f"set-up {self.setup_s:.0f} s" if self.setup_s > 0 else "set-up not completed")
            + (f"; log {self.log_path}" if self.log_path else "")
            + (f"; {self.error}" if self.error else "")
        )


def start_pose(world: World, seed: int) -> tuple[float, float, float, float]:
    """(north_m, east_m, down_m, yaw_rad) of run ``seed``, drawn as ``sim table`` does."""
    p = world.sample_start(np.random.default_rng([seed, 0]))
    return p.north_m, p.east_m, p.down_m, p.yaw_rad


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(float(v)) if isinstance(v, float) else str(v)


def daemon_config(
    spec: FlightSpec,
    world: World,
    *,
    daemon_url: str,
    kind: str,
    record_dir: Path,
    ground_truth: bool = False,
) -> dict[str, dict[str, Any]]:
    """The daemon's configuration for this flight: the simulator's camera, flow and guidance
    (so the two tables fly the same law), the world's goal in the local frame; the camera
    renders from the autopilot's ground truth when it sends one (``ground_truth``), as a real
    camera sees the real world (``spec.daemon_overrides`` may say otherwise)."""
    sim = SimConfig()
    cam = sim.camera.model_dump(exclude_none=True)
    cam.update(
        source=f"sim:{spec.world}",
        width_px=sim.sim.render_width_px,
        height_px=sim.sim.render_height_px,
        sim_pose="truth" if ground_truth else "estimate",
    )
    cam.pop("fx_px", None)
    goal = world.waypoints[-1]
    sections: dict[str, dict[str, Any]] = {
        "camera": cam,
        "link": {
            "url": daemon_url,
            "autopilot": kind,
            "engage": "operator",
            "setpoint_frame": "local",
        },
        "record": {"directory": str(record_dir)},
        "daemon": {
            "waypoints": [
                {
                    "north_m": w.north_m,
                    "east_m": w.east_m,
                    "up_m": -w.down_m,
                    "acceptance_radius_m": w.acceptance_radius_m,
                }
                for w in world.waypoints
            ],
            "fence_radius_m": 10.0 + math.hypot(goal.north_m, goal.east_m),
        },
    }
    if spec.pose == "truth":
        lat, lon, alt = SIH_ORIGIN
        sections["link"]["backend"] = "pymavlink"  # it sends PX4 the origin
        # The daemon is the link's only reader: ~230 of PX4's ~400 messages a second unparsed.
        sections["link"]["stop_unused_streams"] = True
        sections["pose"] = {
            "source": "autopilot-truth",
            "frame": "ned",
            "origin_latitude_deg": lat,
            "origin_longitude_deg": lon,
            "origin_altitude_m": alt,
        }
    for name, table in spec.daemon_overrides.items():
        sections.setdefault(name, {}).update(table)
    return sections


def write_toml(sections: dict[str, dict[str, Any]], path: Path) -> None:
    lines: list[str] = []
    for name, table in sections.items():
        lines.append(f"[{name}]")
        lines.extend(f"{k} = {_toml_value(v)}" for k, v in table.items())
        lines.append("")
    path.write_text("\n".join(lines))


def _daemon_env() -> dict[str, str]:
    """The environment minus ``OFPILOT_*`` (the flight's own config file decides)."""
    return {k: v for k, v in os.environ.items() if not k.startswith("OFPILOT_")}


class Rest:
    """Whether a hovering vehicle is at rest, from the poses it reports: over the last
    ``for_s`` every pose lies within ``spread_m`` of every other (the diagonal of their box),
    and over the last ``recent_s`` it moved at under ``speed_m_s`` on average. The spread
    alone passes a slow swing as it turns (±0.35 m over 5 s: 0.13 m in the 2 s around a
    turning point, at 0.3 m/s at the end of them); the mean over ``recent_s``, unlike the
    instantaneous speed, passes a hover's jitter (0.1-0.3 m/s going nowhere). ``strict``
    False: only the net motion over ``for_s`` (first pose to last) under ``spread_m``, for a
    pose that wanders more than that (the fake's estimate)."""

    def __init__(
        self,
        *,
        for_s: float,
        spread_m: float,
        recent_s: float = 0.5,
        speed_m_s: float = 0.2,
        strict: bool = True,
    ) -> None:
        self.for_s, self.spread_m = for_s, spread_m
        self.recent_s, self.speed_m_s = recent_s, speed_m_s
        self.strict = strict
        self._track: deque[tuple[float, float, float, float]] = deque()

    def still(self, now_s: float, pose: Any) -> bool:
        """Add the pose at ``now_s`` (monotonic s); True while the vehicle is at rest."""
        tr = self._track
        tr.append((now_s, pose.north_m, pose.east_m, pose.down_m))
        while len(tr) > 1 and tr[1][0] <= now_s - self.for_s:
            tr.popleft()
        if now_s - tr[0][0] < self.for_s:
            return False
        if not self.strict:
            return math.dist(tr[0][1:], tr[-1][1:]) < self.spread_m
        spread = math.hypot(*(max(q[i] for q in tr) - min(q[i] for q in tr) for i in (1, 2, 3)))
        then = next(q for q in reversed(tr) if q[0] <= now_s - self.recent_s)
        moved = math.dist(then[1:], tr[-1][1:])
        return spread < self.spread_m and moved < self.speed_m_s * (now_s - then[0])


class Flight:
    def __init__(self, spec: FlightSpec, workdir: Path) -> None:
        self.spec = spec
        self.workdir = workdir
        self.world = load_world(spec.world)
        self.judge = Judge(self.world)
        self.autopilot_clock: list[tuple[float, float]] = []
        """(heard at s, the autopilot's boot time s) from the engage on (``watch``)."""
        self.autopilot: AutopilotProcess = make(
            spec.autopilot, spec.instance, workdir, world=spec.world
        )
        self.daemon: subprocess.Popen[bytes] | None = None
        self.gcs: GroundStation | None = None
        self.engaged_s = math.nan
        self.result_error: str | None = None
        self.engage_altitude_m = math.nan
        self.ports: Ports | None = None
        self.phases: dict[str, float] = {}
        """Wall seconds of each set-up phase so far (``SETUP_PHASES``)."""
        self.judged_pose = "truth" if self.autopilot.ground_truth else "estimate"
        self.camera_pose = "estimate"
        if spec.pose == "truth":
            if not isinstance(self.autopilot, Px4Process):
                raise ValueError(f"pose 'truth' flies PX4 SIH only, not {spec.autopilot}")
            self.autopilot.params.update(EV_PARAMS)

    # -- set-up ------------------------------------------------------------------------------

    def start_daemon(self, daemon_url: str) -> None:
        _check_not_stopping()
        record_dir = self.workdir / "log"
        record_dir.mkdir(exist_ok=True)
        cfg = daemon_config(
            self.spec,
            self.world,
            daemon_url=daemon_url,
            kind=self.autopilot.kind,
            record_dir=record_dir,
            ground_truth=self.autopilot.ground_truth,
        )
        self.camera_pose = str(cfg["camera"]["sim_pose"])
        path = self.workdir / "ofpilot.toml"
        write_toml(cfg, path)
        out = (self.workdir / "daemon.log").open("wb")
        argv = [sys.executable, "-m", "ofpilot", "run", "--config", str(path)]
        if self.spec.daemon_nice:
            argv = ["nice", "-n", str(self.spec.daemon_nice), *argv]
        self.daemon = subprocess.Popen(
            argv,
            cwd=self.workdir,
            env=_daemon_env(),
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        out.close()

    def wait_daemon_ready(self, timeout_s: float = 60.0) -> None:
        """Until the daemon's log says its task tree runs (link up, streaming)."""
        path = self.workdir / "daemon.log"
        end = time.monotonic() + timeout_s
        while b"daemon_started" not in (path.read_bytes() if path.exists() else b""):
            if self.daemon is not None and self.daemon.poll() is not None:
                raise GroundStationError(f"the daemon exited with {self.daemon.returncode}")
            if time.monotonic() > end:
                raise GroundStationError(f"the daemon did not start within {timeout_s:g} s")
            if self.gcs is not None:
                self.gcs.poll(0.2)
            else:
                time.sleep(0.2)

    def connect(self, ports: Ports) -> GroundStation:
        if ports.gcs_url.startswith("tcp:"):
            # Until the SITL listens (pymavlink would print a line per refused retry).
            host, port = ports.gcs_url.removeprefix("tcp:").rsplit(":", 1)
            end = time.monotonic() + self.spec.boot_timeout_s
            while True:
                try:
                    socket.create_connection((host, int(port)), timeout=1.0).close()
                    break
                except OSError as e:
                    if time.monotonic() > end or not self.autopilot.alive():
                        raise GroundStationError(f"no ground-station port {port}: {e}") from e
                    time.sleep(0.2)
        gcs = GroundStation(
            ports.gcs_url,
            kind=self.autopilot.kind,
            target_system=ports.system_id,
            accept_port=ports.gcs_accept_port,
        )
        self.gcs = gcs
        gcs.wait("the autopilot's heartbeat", lambda: gcs.heartbeat_s > 0, self.spec.boot_timeout_s)
        for msg_id, hz in ((32, 30.0), (30, 30.0), (245, 5.0), (33, 5.0), (85, 5.0)):
            # LOCAL_POSITION_NED, ATTITUDE, EXTENDED_SYS_STATE, GLOBAL_POSITION_INT,
            # POSITION_TARGET_LOCAL_NED: all the ground station reads (its link streams
            # nothing else)
            with contextlib.suppress(GroundStationError):
                gcs.request_interval(msg_id, hz)
        if self.judged_pose == "truth":
            gcs.request_ground_truth()
        return gcs

    def take_off(self, gcs: GroundStation, altitude_m: float) -> None:
        if gcs.kind == "px4":
            for name, value in PX4_RIG_PARAMS:
                gcs.set_param(name, value, integer=True)
            gcs.set_param("MIS_TAKEOFF_ALT", altitude_m, integer=False)
            gcs.wait("a local position", lambda: math.isfinite(gcs.pose.down_m), 60.0)
            if self.spec.pose == "truth":
                # Without GPS PX4 arms in Takeoff mode (POSCTL needs RC), once the poses
                # have aligned EKF2 and the origin gives it a global position.
                gcs.wait("a global position", gcs.global_known, 60.0)
                gcs.takeoff(altitude_m)
                gcs.arm(timeout_s=60.0)
            else:
                gcs.arm(timeout_s=60.0)
                gcs.takeoff(altitude_m)
            # PX4 SIH's height estimate wanders (SD ~0.2 m): near the height, and holding.
            gcs.wait(
                f"the takeoff to {altitude_m:.2f} m",
                lambda: -gcs.pose.down_m > altitude_m - 0.5 and gcs.mode == "AUTO.LOITER",
                40.0,
            )
        else:
            # The EKF has an origin once LOCAL_POSITION_NED flows; from then on real time.
            gcs.wait("a local position", lambda: math.isfinite(gcs.pose.down_m), 90.0)
            if not gcs.set_param("SIM_SPEEDUP", 1.0, integer=False):
                raise GroundStationError("SIM_SPEEDUP could not be set back to 1")
            gcs.set_mode("GUIDED")
            gcs.wait("GUIDED", lambda: gcs.mode == "GUIDED", 10.0)
            gcs.arm(timeout_s=90.0)
            gcs.takeoff(altitude_m)
            gcs.wait(
                f"the takeoff to {altitude_m:.2f} m",
                lambda: -gcs.pose.down_m > altitude_m - 0.25,
                40.0,
            )

    def fly_to_start(self, gcs: GroundStation, pose: tuple[float, float, float, float]) -> None:
        """To the start pose after the takeoff, or back to it from where the vehicle settled.
        An autopilot that starts on the pose is sent there too: its takeoff drifts 0.3-1 m
        (as SIH's does), and a vehicle left to hover there fails the start test more often
        than not (median set-up 17.6 s, p90 30 s, 80 fake flights)."""
        north, east, down, yaw = pose
        if gcs.kind == "px4":
            self._reposition_px4(gcs, north, east, down, yaw)
        else:
            for _ in range(200):
                gcs.goto_local(north, east, down, yaw)
                gcs.poll(0.1)
                if self._arrived(gcs, north, east, down):
                    break
            # BRAKE holds position and height with no stick input (LOITER with the SITL's
            # throttle at its low default descends to the ground).
            gcs.set_mode("BRAKE")
            gcs.wait("BRAKE", lambda: gcs.mode == "BRAKE", 10.0)
        gcs.wait(
            "the vehicle at the start pose",
            lambda: self._arrived(gcs, north, east, down),
            30.0,
        )

    @staticmethod
    def _arrived(gcs: GroundStation, north: float, east: float, down: float) -> bool:
        p = gcs.pose
        near = math.dist((p.north_m, p.east_m, p.down_m), (north, east, down)) < 0.4
        return near and math.hypot(p.vn_m_s, p.ve_m_s) < 0.2

    def _reposition_px4(
        self, gcs: GroundStation, north: float, east: float, down: float, yaw: float
    ) -> None:
        """DO_REPOSITION in Hold to a local position: the global reference from one
        GLOBAL_POSITION_INT beside the local position (flat earth over metres)."""
        ref = gcs.global_reference(timeout_s=10.0)
        lat0, lon0, alt0 = ref
        lat = lat0 + math.degrees(north / EARTH_RADIUS_M)
        lon = lon0 + math.degrees(east / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
        # The start height too: PX4 SIH ends its takeoff up to 0.5 m short of MIS_TAKEOFF_ALT.
        # alt0 is the local origin's AMSL from one GLOBAL_POSITION_INT beside the local
        # position, so the target is a change from the height now, whatever the offset between
        # the global altitude and the local z.
        gcs.reposition(lat, lon, alt0 - down, yaw)

    @staticmethod
    def settle(
        gcs: GroundStation,
        *,
        speed_m_s: float = 0.25,
        for_s: float = 1.0,
        rest: Rest | None = None,
        pose_of: Callable[[], Any] | None = None,
    ) -> None:
        """Until the vehicle has been still for ``for_s``: its 3-D speed under ``speed_m_s``
        throughout, or (``rest``) until ``rest.still`` of ``pose_of()`` (default: the pose it
        reports), whatever its hover's jitter (its track kept for the caller). An operator
        engages a hovering vehicle, not one still coasting from its takeoff or reposition
        (the law starts as the simulator starts, at rest)."""
        still_since: float | None = None
        end = time.monotonic() + 30.0
        while True:
            gcs.poll(0.1)
            p = gcs.pose
            now = time.monotonic()
            if rest is not None:
                if rest.still(now, p if pose_of is None else pose_of()):
                    return
            elif math.hypot(p.vn_m_s, p.ve_m_s, p.vd_m_s) < speed_m_s:
                still_since = now if still_since is None else still_since
                if now - still_since >= for_s:
                    return
            else:
                still_since = None
            if now > end:
                raise GroundStationError("the vehicle did not come to rest within 30 s")

    def settle_at_start(self, gcs: GroundStation, pose: tuple[float, float, float, float]) -> None:
        """Still, and at the start pose, before the switch. On relayed truth the vehicle must
        be at rest by ``Rest.still`` over 2 s, within 0.2 m, while it is within 0.3 m of the
        start, across and in height: PX4's reposition overshoots at 0.3 m/s for a few
        seconds after it first reads as arrived, and a switch then engaged 0.3-0.7 m off the
        seeded pose (measured: 4 of 20 L and T flights engaged inside the walls' boundary),
        while its hover jitters at 0.1-0.3 m/s on a busy machine with no net motion; its hold
        on a loaded machine can also swing (+-0.35 m, ~5 s period), and a switch as the swing
        passed the start engaged it at 0.5 m/s toward the wall (L seed 13, a collision 0.1 s
        in). On GPS the hold's own wander (~0.5 m) sets the looser test. A vehicle that
        settles elsewhere is sent back. The fake starts on the pose, but its takeoff drifts as
        SIH's hover does (0.3-1 m, measured): it is held to 0.3 m and to the net motion over
        2 s alone, its estimate wandering as SIH's GPS estimate does (+-0.3 m, 0.23 m from its
        truth, median): the rest and height tests left 5 of its first 50 flights unflown."""
        strict = self.spec.pose == "truth"
        tight = strict or self.autopilot.starts_on_pose
        near_m = 0.3 if tight else 0.4
        clear_m = self.engage_clearance_m(pose)
        # On relayed truth the vehicle is judged at rest, and near the start, by the pose the
        # referee judges: PX4's estimate can sit 0.1 m off its truth and lag its drift (T
        # seed 3: the estimate still, the truth 0.11 m/s toward the wall, into its boundary
        # before the switch was heard).
        judged = (lambda: self._judged(gcs)) if strict else (lambda: gcs.pose)
        for _ in range(3):
            rest = Rest(for_s=2.0, spread_m=0.2, strict=strict)
            try:
                if tight:
                    self.settle(gcs, rest=rest, pose_of=judged)
                else:
                    self.settle(gcs)
            except GroundStationError:  # still swinging after 30 s: sent to the start again
                self.fly_to_start(gcs, pose)
                continue
            # The hold wanders (SIH: 0.25 m SD per axis, over seconds): a vehicle at rest
            # near the start passes within the test soon; one that does not is sent back.
            end = time.monotonic() + 5.0
            while time.monotonic() < end:
                p = judged()
                near = math.hypot(p.north_m - pose[0], p.east_m - pose[1]) < near_m
                # The start's height too where the pose is good to it, as the lockstep
                # start's is 1.5 m (the fake engaged up to 0.5 m above it).
                near = near and (not strict or abs(p.down_m - pose[2]) < near_m)
                still = not strict or rest.still(time.monotonic(), p)
                if near and still and self._judged_clearance_m(gcs) >= clear_m:
                    return
                gcs.poll(0.1)
            self.fly_to_start(gcs, pose)
        raise GroundStationError(
            f"the vehicle did not settle within {near_m:g} m of the start "
            f"and {clear_m:.2f} m clear of the walls"
        )

    def engage_clearance_m(self, pose: tuple[float, float, float, float]) -> float:
        """How far from the walls the judged pose must be at the switch: ``ENGAGE_CLEARANCE_M``
        outside the collision boundary, or the seeded start's own distance where it is
        nearer (a start 0.08 m outside the boundary is flown from there, not from inside)."""
        start_m = self.world.distance_m(pose[0], pose[1], pose[2])
        return min(start_m, self.world.collision_radius_m + ENGAGE_CLEARANCE_M)

    def _judged(self, gcs: GroundStation) -> Any:
        """The pose the referee will judge: the ground truth where the autopilot sends one
        (while it is fresh: a stalled one would look still), else the pose it reports."""
        if self.judged_pose == "truth" and gcs.truth is not None and gcs.truth_fresh():
            return gcs.truth
        return gcs.pose

    def _judged_clearance_m(self, gcs: GroundStation) -> float:
        """The distance to the walls of the pose the referee will judge (``_judged``)."""
        p = self._judged(gcs)
        return self.world.distance_m(p.north_m, p.east_m, p.down_m)

    def engage(self, gcs: GroundStation) -> None:
        offboard = offboard_mode(gcs.kind)
        end = time.monotonic() + 30.0
        while gcs.mode != offboard:
            if time.monotonic() > end:
                raise GroundStationError(f"{offboard} was refused for 30 s")
            if self.daemon is not None and self.daemon.poll() is not None:
                raise GroundStationError(f"the daemon exited with {self.daemon.returncode}")
            with contextlib.suppress(GroundStationError):
                gcs.set_mode(offboard)
            # The next heartbeat says whether it took; a refusal is asked again a second on.
            asked = time.monotonic()
            while gcs.mode != offboard and time.monotonic() - asked < 1.0:
                gcs.poll(0.05)
        self.engaged_s = time.monotonic()
        self.engage_altitude_m = -gcs.pose.down_m

    @contextlib.contextmanager
    def _phase(self, name: str) -> Iterator[None]:
        t0 = time.monotonic()
        try:
            yield
        finally:
            self.phases[name] = self.phases.get(name, 0.0) + time.monotonic() - t0

    def begin(self) -> GroundStation:
        """Everything up to the operator's engage: autopilot, daemon, ground station, takeoff,
        the start pose, at rest, the switch (each phase timed, ``SETUP_PHASES``). Raises
        ``GroundStationError`` (or ``OSError``, ``RuntimeError``) when it cannot be done as
        scripted."""
        pose = start_pose(self.world, self.spec.seed)
        _check_not_stopping()
        with self._phase("boot"):
            ports = self.autopilot.start(
                north_m=pose[0], east_m=pose[1], yaw_rad=pose[3], seed=self.spec.seed
            )
            self.ports = ports
            if self.autopilot.kind == "px4":
                # PX4 takes OFFBOARD only while setpoints flow: the daemon streams hold-here
                # from the start (ignored outside OFFBOARD).
                self.start_daemon(ports.daemon_url)
            gcs = self.connect(ports)
        with self._phase("takeoff"):
            self.take_off(gcs, -pose[2])
        with self._phase("to_start"):
            self.fly_to_start(gcs, pose)
        with self._phase("daemon"):
            if self.daemon is None:
                # ArduCopter: started once the vehicle waits in BRAKE (its hold-here stream in
                # GUIDED would cancel the ground station's takeoff and its "fly to here").
                self.start_daemon(ports.daemon_url)
            self.wait_daemon_ready()
            gcs.poll(1.0)  # let the daemon's stream run before the switch
        with self._phase("settle"):
            self.settle_at_start(gcs, pose)
            if self.judged_pose == "truth":
                # The referee needs it from the first instant of the flight.
                gcs.wait("the autopilot's ground truth", gcs.truth_fresh, 10.0)
        with self._phase("engage"):
            self.engage(gcs)
        return gcs

    def end(self) -> int | None:
        """SIGTERM to the daemon (its final hold), then everything stops; the daemon's rc."""
        rc = self.stop_daemon()
        if self.gcs is not None:
            self.gcs.close()
        self.autopilot.stop()
        return rc

    # -- the flight --------------------------------------------------------------------------

    def watch(self, gcs: GroundStation) -> None:
        limit = self.spec.time_limit_s or self.world.time_limit_s
        offboard = offboard_mode(gcs.kind)

        def judge(p: Any) -> None:
            self.judge.update(
                p.time_s, north_m=p.north_m, east_m=p.east_m, down_m=p.down_m, yaw_rad=p.yaw_rad
            )

        by_truth = self.judged_pose == "truth"
        if by_truth:
            gcs.on_truth = judge
        else:
            gcs.on_pose = judge
        heard = gcs.pose.time_s
        while self.judge.status == "flying":
            gcs.poll(0.1)
            now = time.monotonic()
            if gcs.pose.time_s != heard and math.isfinite(gcs.pose.boot_s):
                heard = gcs.pose.time_s
                self.autopilot_clock.append((heard, gcs.pose.boot_s))
            if now - self.engaged_s > limit:
                self.judge.time_out(now)
            elif by_truth and not gcs.truth_fresh():
                self.result_error = "the autopilot's ground truth stopped arriving"
                self.judge.time_out(now)
            elif gcs.mode != offboard and gcs.mode != "UNKNOWN":
                self.result_error = f"left {offboard} for {gcs.mode} during the flight"
                self.judge.time_out(now)
            elif self.daemon is not None and self.daemon.poll() is not None:
                self.result_error = f"the daemon exited with {self.daemon.returncode}"
                self.judge.time_out(now)
        gcs.on_pose = gcs.on_truth = None

    def stop_daemon(self) -> int | None:
        d = self.daemon
        if d is None:
            return None
        if d.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(d.pid, signal.SIGTERM)
            try:
                d.wait(15.0)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(d.pid, signal.SIGKILL)
                d.wait(5.0)
        return d.returncode


def _from_log(workdir: Path) -> tuple[dict[str, int], float, list[float], str | None]:
    """Holds by reason, setpoint-stream jitter p99 (ms) and the commanded yaw rates, from the
    daemon's own MCAP log."""
    from ofpilot.messages import Hold, Setpoint
    from ofpilot.record.reader import GuidanceRecord, LogReader

    logs = sorted((workdir / "log").glob("**/*.mcap"))
    if not logs:
        return {}, math.nan, [], None
    holds: dict[str, int] = {}
    yaw_rates: list[float] = []
    sent: list[float] = []
    for path in logs:
        reader = LogReader(path, recover=True)
        for e in reader.entries(["/guidance/output", "/setpoint"]):
            v = e.value
            if isinstance(v, GuidanceRecord):
                out = v.output
                if isinstance(out, Hold):
                    key = str(getattr(out.reason, "value", out.reason))
                    holds[key] = holds.get(key, 0) + 1
                else:
                    yaw_rates.append(out.yaw_rate_rad_s)
            elif isinstance(v, Setpoint):
                sent.append(v.time_s)
    periods = np.diff(np.array(sent)) if len(sent) > 2 else np.array([])
    jitter = (
        float(np.percentile(np.abs(periods - statistics.median(periods)), 99) * 1e3)
        if periods.size
        else math.nan
    )
    return holds, jitter, yaw_rates, str(logs[-1])


_live: set[Flight] = set()
_live_lock = threading.Lock()
_stopping = threading.Event()


def stop_all_flights() -> None:
    """Stop the processes of every flight under way in this process (their daemons, then
    their autopilots) and start no more, for a table interrupted by the operator. Their
    threads end in errors of their own."""
    _stopping.set()
    for _ in range(2):  # all again after a moment: a flight between its check and a spawn
        with _live_lock:
            flights = list(_live)
        for f in flights:  # each stop does nothing to a process already stopped
            with contextlib.suppress(OSError, subprocess.SubprocessError):
                f.stop_daemon()
            with contextlib.suppress(OSError, subprocess.SubprocessError):
                f.autopilot.stop()
        time.sleep(0.5)


_warm_lock = threading.Lock()
_warmed = False


def warm_kernels(timeout_s: float = 900.0) -> None:
    """Compile the flow, render and world kernels into numba's cache (``python -m
    ofpilot.warmup``) once per process, before the first flight. A child in the daemon's
    environment does it, so it chooses the CPU features numba's cache is keyed by as ``ofpilot
    run`` does. With a cold cache each of the first flights' daemons compiles them itself and
    flies its first 10-45 s with no flow sample (measured, a table from a fresh checkout: 5 of
    its first 5 flights held for "no flow samples" until the hover's drift met a wall).
    Raises ``RuntimeError`` when the warm-up fails."""
    global _warmed
    with _warm_lock:
        if _warmed:
            return
        t0 = time.monotonic()
        try:
            r = subprocess.run(
                [sys.executable, "-m", "ofpilot.warmup"],
                env=_daemon_env(),
                stdin=subprocess.DEVNULL,
                capture_output=True,
                text=True,
                timeout=timeout_s,
                check=False,
            )
        except subprocess.TimeoutExpired as e:
            raise RuntimeError(f"the kernel warm-up took over {timeout_s:g} s") from e
        if r.returncode != 0:
            tail = (r.stderr or r.stdout).strip().splitlines()[-1:] or ["no output"]
            raise RuntimeError(f"the kernel warm-up failed (rc {r.returncode}): {tail[0]}")
        _warmed = True
        log.info("kernels_warm", seconds=round(time.monotonic() - t0, 1), said=r.stdout.strip())


def _check_not_stopping() -> None:
    if _stopping.is_set():
        raise GroundStationError("the table was interrupted")


def fly(spec: FlightSpec) -> FlightResult:
    """Fly ``spec`` once; never raises for a flight that went wrong (``error`` says why)."""
    from ofpilot.sitl.autopilots import remove, scratch_dir

    wall0 = time.monotonic()
    workdir = spec.out_dir or scratch_dir(f"ofpilot-{spec.autopilot}-{spec.world}-{spec.seed}-")
    workdir.mkdir(parents=True, exist_ok=True)
    f = Flight(spec, workdir)
    with _live_lock:
        _live.add(f)  # before anything starts: stop_all_flights sees it
    error: str | None = None
    rc: int | None = None
    setup_s = 0.0
    try:
        warm_kernels()
        wall0 = time.monotonic()  # a flight's own time, not the one-off warm-up
        gcs = f.begin()
        setup_s = time.monotonic() - wall0
        f.watch(gcs)
        error = f.result_error
    except (GroundStationError, OSError, RuntimeError) as e:
        error = str(e)
        log.warning("sitl_flight_failed", world=spec.world, seed=spec.seed, error=error)
    finally:
        rc = f.end()
        with _live_lock:
            _live.discard(f)
    holds, jitter, yaw_rates, log_path = _from_log(workdir)
    j = f.judge
    status = j.status if error is None or j.status in ("collision", "goal") else "error"
    if status == "flying":
        status = "error"
    summary = RunSummary(
        spec.world,
        spec.seed,
        status,
        j.min_distance_m if math.isfinite(j.min_distance_m) else math.nan,
        j.flight_time_s,
        j.u_turns,
        yaw_rate_sign_changes_per_min(yaw_rates, j.flight_time_s) if j.flight_time_s > 0 else 0.0,
        time.monotonic() - wall0,
    )
    result = FlightResult(
        summary,
        spec.autopilot,
        holds=holds,
        stream_jitter_p99_ms=jitter,
        autopilot_clock_slow_s=clock_slow_s(f.autopilot_clock),
        engage_altitude_m=f.engage_altitude_m,
        daemon_rc=rc,
        error=error,
        log_path=log_path if spec.out_dir is not None else None,
        setup_s=setup_s,
        setup_phases_s={k: round(v, 3) for k, v in f.phases.items()},
        judged_pose=f.judged_pose,
        camera_pose=f.camera_pose,
        autopilot_pose=spec.pose,
    )
    if spec.out_dir is None:
        remove(workdir)
    return result
