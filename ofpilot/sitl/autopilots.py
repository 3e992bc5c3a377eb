"""The autopilots a real flight runs against, each a process of its own on its own ports.

* ``fake`` -- ``ofpilot fake-autopilot`` (PX4 personality), started at the flight's start pose;
* ``px4`` -- PX4 SITL with its SIH quadrotor from a build in ``PX4_DIR`` (no Gazebo);
* ``ardupilot`` -- ArduCopter SITL from a build in ``ARDUPILOT_DIR``.

Instance ``N`` shifts every port (as PX4's ``-i N`` and ArduPilot's ``-I N`` do), so several
flights run side by side. Only processes started here are stopped here, by their own pid
(process group); nothing is killed by name. The builds are the user's: nothing here builds
them (README: "Flying against PX4 SITL / ArduPilot SITL").
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Literal

AutopilotName = Literal["fake", "px4", "ardupilot"]

AUTOPILOT_NICE = -10
"""The scheduling priority (nice) every autopilot process starts at. On a vehicle the autopilot
has a flight controller of its own; here it shares a small machine with the daemons it is
flown by, and a starved PX4 SIH runs its clock slow and then catches up, its estimate falling
0.4-0.9 m behind its own truth (measured: docs/realloop.md). Given the CPU first, it is load
on the companion's side that the flights measure. Where raising the priority is not
permitted (not root, no CAP_SYS_NICE) ``nice`` says so in the autopilot's log and the
process runs at the normal priority; ``autopilot_clock_slow_s`` in the table shows what that
cost."""

PX4_SIH_AUTOSTART = 10040
"""SYS_AUTOSTART of PX4's SIH quadrotor airframe (``sihsim_quadx``)."""


class AutopilotUnavailable(RuntimeError):
    """No build of that autopilot here (its ``*_DIR`` unset or wrong): says what to set."""


@dataclass(frozen=True, slots=True)
class Ports:
    """Where the daemon and the ground station reach one autopilot instance."""

    daemon_url: str
    """``link.url`` for the daemon, as a user writes it."""
    gcs_url: str
    """pymavlink URL of the ground-station link."""
    gcs_accept_port: int | None = None
    """Source port of this instance's ground-station frames (a shared UDP port)."""
    system_id: int = 1
    """The autopilot's MAVLink system id (PX4 SITL instance N is N + 1)."""


def px4_dir() -> Path:
    """The PX4 build to fly against: ``$PX4_DIR`` (a PX4-Autopilot tree with
    ``build/px4_sitl_default`` built)."""
    d = os.environ.get("PX4_DIR")
    if not d:
        raise AutopilotUnavailable(
            "PX4_DIR is not set (a PX4-Autopilot tree with px4_sitl_default built)"
        )
    build = Path(d) / "build" / "px4_sitl_default"
    if not (build / "bin" / "px4").is_file():
        raise AutopilotUnavailable(
            f"PX4_DIR={d}: no {build / 'bin' / 'px4'} (build px4_sitl_default)"
        )
    return Path(d)


def ardupilot_dir() -> Path:
    """The ArduPilot build to fly against: ``$ARDUPILOT_DIR`` (an ardupilot tree with
    ``build/sitl/bin/arducopter`` built)."""
    d = os.environ.get("ARDUPILOT_DIR")
    if not d:
        raise AutopilotUnavailable(
            "ARDUPILOT_DIR is not set (an ardupilot tree with the sitl copter built)"
        )
    binary = Path(d) / "build" / "sitl" / "bin" / "arducopter"
    if not binary.is_file():
        raise AutopilotUnavailable(
            f"ARDUPILOT_DIR={d}: no {binary} (./waf configure --board sitl && ./waf copter)"
        )
    return Path(d)


def available(name: AutopilotName) -> str | None:
    """None when ``name`` can be flown here, else the reason it cannot."""
    try:
        if name == "px4":
            px4_dir()
        elif name == "ardupilot":
            ardupilot_dir()
    except AutopilotUnavailable as e:
        return str(e)
    return None


class AutopilotProcess:
    """One running autopilot instance; ``stop`` ends it (SIGTERM, then SIGKILL)."""

    kind: Literal["px4", "ardupilot"]
    ground_truth = False
    """Whether it sends its simulator's ground truth over MAVLink (HIL_STATE_QUATERNION: PX4
    SIH's, and the fake's, built as SIH builds it). ArduCopter SITL's SIMSTATE carries no
    velocity and is not used."""
    starts_on_pose = False
    """Whether it starts on the flight's start pose (the fake): the ground station does not
    fly it there after the takeoff, only back to it when it settled elsewhere."""

    def __init__(
        self, name: AutopilotName, instance: int, workdir: Path, *, world: str = "none"
    ) -> None:
        self.name = name
        self.world = world
        self.instance = instance
        self.workdir = workdir
        self.proc: subprocess.Popen[bytes] | None = None
        self._log: IO[bytes] | None = None
        self.kind = "ardupilot" if name == "ardupilot" else "px4"
        self.params: dict[str, float] = {}
        """Parameters it boots with, set before ``start`` (so ones that need a reboot, like
        VISO_TYPE, work): PX4 as ``PX4_PARAM_<NAME>``, applied before its modules start;
        ArduCopter as a second defaults file over copter.parm; the fake takes none."""

    def _spawn(self, argv: list[str], *, cwd: Path, env: dict[str, str] | None = None) -> None:
        self._log = (self.workdir / f"{self.name}.log").open("wb")
        self.proc = subprocess.Popen(
            ["nice", "-n", str(AUTOPILOT_NICE), *argv],
            cwd=cwd,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            start_new_session=True,  # its own process group: stopped as a whole, by pid
        )

    def start(self, *, north_m: float, east_m: float, yaw_rad: float, seed: int) -> Ports:
        raise NotImplementedError

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self, timeout_s: float = 5.0) -> None:
        p = self.proc
        if p is not None and p.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGTERM)
            try:
                p.wait(timeout_s)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGKILL)
                p.wait(timeout_s)
        if self._log is not None:
            self._log.close()
            self._log = None


class FakeProcess(AutopilotProcess):
    """``ofpilot fake-autopilot`` at the start pose; its ground-station link on its own port.

    It sends its truth as PX4 SIH does, and it differs from the pose it reports as SIH's does
    (``PX4_SIH_NOISE``: the estimate's velocity and position error, the z wander): the camera
    renders the truth and the referee judges it, as against SIH and in ``sim table``."""

    ground_truth = True
    starts_on_pose = True

    def start(self, *, north_m: float, east_m: float, yaw_rad: float, seed: int) -> Ports:
        n = self.instance
        offboard_local, offboard_remote = 24580 + n, 24540 + n
        gcs_local, gcs_remote = 28570 + n, 24650 + n
        self._spawn(
            [
                sys.executable,
                "-m",
                "ofpilot",
                "fake-autopilot",
                "--listen",
                f"127.0.0.1:{offboard_local}",
                "--remote",
                f"127.0.0.1:{offboard_remote}",
                "--gcs-listen",
                f"127.0.0.1:{gcs_local}",
                "--gcs-remote",
                f"127.0.0.1:{gcs_remote}",
                "--gcs-mode",  # as the rig's link to PX4 runs
                "minimal",
                f"--start={north_m!r},{east_m!r},{yaw_rad!r}",  # "=": a negative north
                "--world",
                self.world,
                "--judge",
                "--seed",
                str(seed),
            ],
            cwd=self.workdir,
        )
        return Ports(f"udp://:{offboard_remote}", f"udpin:127.0.0.1:{gcs_remote}")


PX4_MAX_INSTANCE = 9
"""PX4 SITL instance N's offboard link is UDP 14540+N; from N = 10 on that is 14550+, where every
instance sends its ground-station link."""


def px4_instance_problem(first: int, last: int) -> str | None:
    """Why PX4 instances ``first``..``last`` cannot run side by side here, or None."""
    if first < 0 or last > PX4_MAX_INSTANCE:
        return (
            f"PX4 instances {first}-{last}: PX4 SITL takes instances 0-{PX4_MAX_INSTANCE} "
            "(instance N's offboard port 14540+N meets the ground-station port 14550 from "
            "N = 10 on); lower --instance0 or --parallel"
        )
    return None


_PX4_UNUSED_LINKS = (18570, 14280, 13030)
"""The local ports (for instance 0) of the MAVLink links PX4's SITL startup opens that a
flight here does not use: the ground-station link to 14550 (every instance sends there),
the camera and the gimbal."""


class Px4Process(AutopilotProcess):
    """PX4 SITL (SIH quadrotor, instance ``N``) from ``PX4_DIR``, working in its own directory
    (fresh parameters every flight); PX4's startup gives instance N the system id N + 1.

    Ports: PX4's own offboard-API link 14580+N -> 14540+N (the daemon's). PX4 sends its
    ground-station link to 14550 from every instance, so the ground station here gets a
    MAVLink instance of its own, started in the running PX4 (``px4-mavlink start``):
    18600+N -> 14650+N.

    SIH sends its ground truth (HIL_STATE_QUATERNION) once asked for it on a link: the daemon
    renders from it and the ground station judges from it.
    """

    ground_truth = True
    lean = True
    """Only what a scripted flight reads: no ulog, the links no flight reads stopped, the
    ground station's link in minimal mode (it asks for what it reads). ``sitl start`` (flown
    by hand, QGroundControl on 14550) sets it off: PX4's SITL startup as it is."""

    def start(self, *, north_m: float, east_m: float, yaw_rad: float, seed: int) -> Ports:
        problem = px4_instance_problem(self.instance, self.instance)
        if problem:
            raise AutopilotUnavailable(problem)
        root = px4_dir()
        build = root / "build" / "px4_sitl_default"
        n = self.instance
        rootfs = self.workdir / "px4-rootfs"
        rootfs.mkdir(exist_ok=True)
        env = dict(os.environ)
        env.update(
            PX4_SYS_AUTOSTART=str(PX4_SIH_AUTOSTART),
            PX4_SIMULATOR="sihsim",
            PX4_SIM_MODEL="sihsim_quadx",
            PX4_PARAM_COM_OBL_RC_ACT="5",  # offboard loss: Hold (the default descends)
        )
        if self.lean:
            env["PX4_PARAM_SDLOG_MODE"] = "-1"  # its high-rate ulog: a third of an idle SIH
        env.update({f"PX4_PARAM_{k}": f"{v:g}" for k, v in self.params.items()})
        self._spawn(
            [str(build / "bin" / "px4"), "-d", str(build / "etc"), "-i", str(n), "-w", str(rootfs)],
            cwd=rootfs,
            env=env,
        )
        gcs_local, gcs_remote = 18600 + n, 14650 + n
        deadline = time.monotonic() + 20.0
        log_path = self.workdir / f"{self.name}.log"
        # Once its own startup script is done (it starts five MAVLink instances of six).
        while b"Startup script returned" not in log_path.read_bytes():
            if not self.alive() or time.monotonic() > deadline:
                raise AutopilotUnavailable(f"PX4 instance {n} did not start (see {log_path})")
            time.sleep(0.2)
        while True:
            done = subprocess.run(
                [
                    str(build / "bin" / "px4-mavlink"),
                    "--instance",
                    str(n),
                    "start",
                    "-u",
                    str(gcs_local),
                    "-o",
                    str(gcs_remote),
                    "-r",
                    "400000",
                    "-m",
                    "minimal" if self.lean else "onboard",
                ],
                cwd=rootfs,
                env=env,
                capture_output=True,
                check=False,
            )
            if done.returncode == 0:
                break
            if not self.alive() or time.monotonic() > deadline:
                raise AutopilotUnavailable(
                    f"PX4 instance {n} did not take a ground-station link: "
                    f"{done.stdout.decode(errors='replace')[-300:]}"
                )
            time.sleep(0.5)
        if self.lean:
            for port in _PX4_UNUSED_LINKS:
                # Nobody listens there, and each costs SIH CPU. The daemon's offboard-API
                # link stays.
                self.shell("mavlink", "stop", "-u", str(port + n))
            for stream in ("HIL_ACTUATOR_CONTROLS", "HIL_STATE_QUATERNION"):
                # SIH's display link (200 + 25 messages a second) stays open, quiet.
                self.shell("mavlink", "stream", "-r", "0", "-s", stream, "-u", str(19450 + n))
        return Ports(f"udp://:{14540 + n}", f"udpin:127.0.0.1:{gcs_remote}", system_id=n + 1)

    def shell(self, module: str, *args: str) -> subprocess.CompletedProcess[str]:
        """Run ``px4-<module> --instance N args...`` against this running instance (PX4's own
        shell commands: ``listener``, ``param``, ``mavlink stream`` ...)."""
        build = px4_dir() / "build" / "px4_sitl_default"
        return subprocess.run(
            [str(build / "bin" / f"px4-{module}"), "--instance", str(self.instance), *args],
            cwd=self.workdir / "px4-rootfs",
            capture_output=True,
            text=True,
            check=False,
        )


class ArduPilotProcess(AutopilotProcess):
    """ArduCopter SITL (instance ``N``) from ``ARDUPILOT_DIR``, GPS on (its default): SERIAL0
    TCP 5760+10N for the daemon, SERIAL1 5762+10N for the ground station.

    It boots at ``boot_speedup`` times real time (the EKF takes ~42 s of simulated time to
    align on GPS) and SERIAL0 does not wait for a client; the ground station sets
    ``SIM_SPEEDUP`` back to 1 before anything flies (``real_time``).
    """

    boot_speedup = 10
    """Times real time until the ground station sets SIM_SPEEDUP to 1 (``sitl start``: 1)."""
    HOME = "-35.363262,149.165237,584,0"
    """SITL's home: latitude, longitude (deg), altitude (m AMSL), heading (deg)."""

    def start(self, *, north_m: float, east_m: float, yaw_rad: float, seed: int) -> Ports:
        root = ardupilot_dir()
        n = self.instance
        defaults = str(root / "Tools" / "autotest" / "default_params" / "copter.parm")
        if self.params:
            extra = self.workdir / "ofpilot.parm"
            extra.write_text("".join(f"{k} {v:g}\n" for k, v in self.params.items()))
            defaults += f",{extra}"
        home = self.HOME
        self._spawn(
            [
                str(root / "build" / "sitl" / "bin" / "arducopter"),
                "--model",
                "+",
                "--speedup",
                str(self.boot_speedup),
                "--serial0",
                "tcp:0",
                "--defaults",
                defaults,
                "-I",
                str(n),
                "--home",
                home,
            ],
            cwd=self.workdir,
        )
        return Ports(f"tcp://127.0.0.1:{5760 + 10 * n}", f"tcp:127.0.0.1:{5762 + 10 * n}")


def make(
    name: AutopilotName, instance: int, workdir: Path, *, world: str = "none"
) -> AutopilotProcess:
    """An instance of ``name``; ``world``: the fake judges collisions against it too."""
    cls = {"fake": FakeProcess, "px4": Px4Process, "ardupilot": ArduPilotProcess}[name]
    return cls(name, instance, workdir, world=world)


def scratch_dir(prefix: str) -> Path:
    """A fresh working directory for one flight's processes."""
    return Path(tempfile.mkdtemp(prefix=prefix))


def remove(path: Path) -> None:
    shutil.rmtree(path, ignore_errors=True)
