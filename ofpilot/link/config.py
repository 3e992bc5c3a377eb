"""Autopilot link configuration (docs/design.md §4) and the connection strings users write in
it (MAVSDK style)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator


class LinkConfig(BaseModel):
    """Where the autopilot is and how ofpilot engages."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    url: str = Field(
        "udp://:14540",
        description="Connection string: udp://[host]:port (listen), udpin://host:port, "
        "udpout://host:port, tcp://host:port, serial:///dev/ttyACM0:921600.",
    )
    autopilot: Literal["auto", "px4", "ardupilot"] = Field(
        "auto", description="Autopilot kind; 'auto' detects it from the heartbeat."
    )
    backend: Literal["auto", "mavsdk", "pymavlink"] = Field(
        "auto",
        description="MAVLink implementation: 'auto' uses MAVSDK for PX4 and pymavlink for "
        "ArduPilot; 'pymavlink' works for both.",
    )
    setpoint_rate_hz: float = Field(20.0, ge=10, description="Setpoint stream rate, Hz (>= 10).")
    setpoint_phase_lock: bool = Field(
        True,
        description="Switch: the stream's slots drift (at most 2 ms a period) until one falls "
        "just after each guidance decision, so a decision goes out within a few ms instead of "
        "waiting up to a period for the next slot (measured: 34 ms at p50); off = slots at a "
        "fixed phase.",
    )
    engage: Literal["operator", "auto"] = Field(
        "operator",
        description="'operator': never arm or take off; start commanding when the operator "
        "switches into OFFBOARD/GUIDED. 'auto' (simulation only): switch mode, arm, climb to "
        "start_altitude_m and engage without an operator.",
    )
    hold_after_takeover: bool = Field(
        True,
        description="After the operator leaves OFFBOARD/GUIDED keep streaming the vehicle's "
        "current position (hold-here, logged as such) so the operator can re-engage. Off: "
        "silence after a takeover -- except with the MAVSDK backend, which re-sends its last "
        "setpoint by itself; there the last target is hold-here kept at the current position.",
    )
    velocity_source: Literal["auto", "autopilot", "position"] = Field(
        "auto",
        description="The vehicle velocity the daemon uses (whether to split at the focus of "
        "expansion, setpoint lead): 'autopilot' = the one it reports; 'position' = the slope "
        "of its reported positions over velocity_window_s, for an autopilot whose velocity "
        "estimate disagrees with its position estimate; 'auto' = 'position' on PX4 (SIH's "
        "EKF2 misses 0.2-0.5 m/s of drift), 'autopilot' on ArduPilot (measured: "
        "docs/realloop.md).",
    )
    velocity_window_s: float = Field(
        0.3, gt=0, description="With velocity_source = 'position': the fit window, s."
    )
    reproject_setpoint: bool = Field(
        True,
        description="Between guidance ticks re-project the last command from the current pose "
        "(the decided heading and height, the point cruise x lookahead ahead of the current "
        "position, with guidance's setpoint lead against the autopilot's velocity lag) instead "
        "of re-sending it unchanged (a vehicle that slows down toward each tick's point). "
        "The simulator flies the same way (sim.reproject_setpoints) -- docs/realloop.md.",
    )
    reproject_lookahead_s: float | None = Field(
        None,
        gt=0,
        description="Re-projection look-ahead, s; unset: the guidance period the command was "
        "decided for.",
    )
    reproject_cruise_speed_m_s: float | None = Field(
        None,
        ge=0,
        description="Re-projection forward speed, m/s; unset: the command's own lead distance "
        "(from the pose it was written at) over its guidance period.",
    )
    setpoint_frame: Literal["engage", "local"] = Field(
        "engage",
        description="'engage': guidance setpoints and the pose given to guidance are relative to "
        "the pose at engage (local z at rest wanders); 'local': the autopilot's own frame.",
    )
    stale_setpoint_s: float = Field(
        2.5, gt=0, description="A guidance cell older than this, s, turns into hold-position."
    )
    telemetry_timeout_s: float = Field(
        0.5, gt=0, description="No pose for this long, s, is a fault: hold until re-engaged."
    )
    link_timeout_s: float = Field(
        3.0, gt=0, description="No heartbeat from the autopilot for this long, s: link lost."
    )
    engage_min_stream_s: float = Field(
        1.5,
        gt=0,
        description="A switch into OFFBOARD/GUIDED counts as an engage only if the link and the "
        "setpoint stream have been up this long, s (PX4 re-enters OFFBOARD by itself ~20 ms "
        "after setpoints resume: that must not re-engage guidance).",
    )
    failsafe_engage_block_s: float = Field(
        3.0,
        ge=0,
        description="Refuse an engage within this long, s, of a change from OFFBOARD/GUIDED "
        "into a failsafe mode (AUTO.LOITER, AUTO.LAND, AUTO.RTL; LAND, RTL) that ofpilot did "
        "not request (PX4 returns to OFFBOARD by itself once setpoints reach it again).",
    )
    stream_gap_s: float = Field(
        0.5, gt=0, description="A pause longer than this, s, in our own stream restarts it."
    )
    pose_jump_m: float = Field(
        2.0,
        ge=0,
        description="A reported position farther than this from the previous one, m, beyond "
        "what 20 m/s covers in the time between them, is a jump of the estimate (an estimator "
        "reset, a new origin): a fault (guidance stops, hold-here at the new pose; only a "
        "fresh operator engage resumes). 0: off.",
    )
    hold_leash_m: float = Field(
        0.05,
        ge=0,
        description="Outside OFFBOARD/GUIDED the hold-here point stays put while the vehicle "
        "is within this distance, m (and 0.2 rad of its heading), and moves to the vehicle "
        "beyond it. The autopilot switches up to a heartbeat before ofpilot hears of it and "
        "flies to the point meanwhile: a longer leash moves the vehicle that far at the "
        "switch (0.3 m: 0.12 m median, 0.25 m p90, measured against PX4 SIH and the fake). "
        "The short leash follows a drifting vehicle (it brakes where it is switched, not up "
        "to a leash back) and a GPS estimate's wander nearly every tick. 0: follow the "
        "vehicle every tick.",
    )
    heartbeat_rate_hz: float = Field(1.0, gt=0, description="Companion heartbeat rate, Hz.")
    system_id: int = Field(1, ge=1, le=255, description="Our MAVLink system id.")
    component_id: int = Field(
        191, ge=1, le=255, description="Our MAVLink component id (191 = onboard computer)."
    )
    connect_timeout_s: float = Field(
        15.0, gt=0, description="How long to wait for the autopilot's first heartbeat, s."
    )
    command_timeout_s: float = Field(
        1.5, gt=0, description="How long to wait for one COMMAND_ACK, s."
    )
    command_retries: int = Field(3, ge=1, description="Attempts per command before failing.")
    arm_timeout_s: float = Field(
        60.0,
        gt=0,
        description="How long the auto policy retries the mode switch and arming (pre-flight "
        "checks), s; then it gives up, holding, and says why.",
    )
    start_altitude_m: float = Field(
        1.5, gt=0, description="Auto policy: climb this far above the start pose, m."
    )
    telemetry_rate_hz: float = Field(
        30.0, gt=0, description="Rate requested for LOCAL_POSITION_NED and ATTITUDE, Hz."
    )
    stop_unused_streams: bool = Field(
        False,
        description="PX4, backend 'pymavlink': ask PX4 to stop sending on this link what "
        "ofpilot never reads (ATTITUDE_QUATERNION, HIGHRES_IMU, ODOMETRY and 8 more: ~230 of "
        "the ~400 messages a second of PX4's onboard link, each parsed in Python). Off: they "
        "stay, for other programs that share the link (a MAVLink router).",
    )
    final_hold_count: int = Field(
        5, ge=1, description="How many hold-here setpoints the link sends as its last act."
    )

    @field_validator("url")
    @classmethod
    def _url_parses(cls, v: str) -> str:
        parse_url(v)
        return v

    @model_validator(mode="after")
    def _backend_fits_autopilot(self) -> LinkConfig:
        if self.backend == "mavsdk" and self.autopilot == "ardupilot":
            raise ValueError("backend 'mavsdk' drives PX4 only; use 'pymavlink' for ardupilot")
        if self.stop_unused_streams and self.backend != "pymavlink":
            raise ValueError(
                "stop_unused_streams needs backend = 'pymavlink' (MAVSDK reads some of those "
                "streams itself)"
            )
        if self.stale_setpoint_s <= 1.0 / self.setpoint_rate_hz:
            raise ValueError("stale_setpoint_s must exceed one setpoint period")
        return self


# Connection strings as users write them.

TransportKind = Literal["udpin", "udpout", "tcpout", "tcpin", "serial"]

_SCHEMES: dict[str, TransportKind] = {
    "udp": "udpin",
    "udpin": "udpin",
    "udpout": "udpout",
    "tcp": "tcpout",
    "tcpout": "tcpout",
    "tcpin": "tcpin",
    "serial": "serial",
}


@dataclass(frozen=True, slots=True)
class Endpoint:
    """A parsed connection string.

    ``udpin`` listens on ``host:port`` and answers whoever sent last; ``udpout`` sends to
    ``host:port``; ``tcpout`` connects to ``host:port``; ``tcpin`` accepts on it; ``serial``
    opens ``device`` at ``baud``. ``str()`` spells it as MAVSDK (v2+) takes it.
    """

    kind: TransportKind
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"serial://{self.device}:{self.baud}"
        return f"{self.kind}://{self.host}:{self.port}"


def parse_url(url: str) -> Endpoint:
    """Parse ``udp://:14540``, ``udpout://host:port``, ``tcp://host:5760``,
    ``serial:///dev/ttyACM0:921600``; raise ``ValueError`` naming what is wrong."""
    if not isinstance(url, str) or "://" not in url:
        raise ValueError(f"connection string {url!r} must look like scheme://address")
    scheme, rest = url.split("://", 1)
    kind = _SCHEMES.get(scheme.lower())
    if kind is None:
        raise ValueError(
            f"connection string {url!r}: unknown scheme {scheme!r} (use one of {sorted(_SCHEMES)})"
        )
    if kind == "serial":
        device, sep, baud_s = rest.rpartition(":")
        if not sep or not device.startswith("/"):
            raise ValueError(f"connection string {url!r}: expected serial:///dev/NAME:BAUD")
        try:
            baud = int(baud_s)
        except ValueError:
            raise ValueError(
                f"connection string {url!r}: baud {baud_s!r} is not an integer"
            ) from None
        if baud <= 0:
            raise ValueError(f"connection string {url!r}: baud must be positive")
        return Endpoint(kind, device=device, baud=baud)
    host, sep, port_s = rest.rpartition(":")
    if not sep:
        raise ValueError(f"connection string {url!r}: expected {scheme}://[host]:port")
    try:
        port = int(port_s)
    except ValueError:
        raise ValueError(f"connection string {url!r}: port {port_s!r} is not an integer") from None
    if not 0 < port < 65536:
        raise ValueError(f"connection string {url!r}: port {port} out of range 1..65535")
    if kind in ("udpout", "tcpout") and not host:
        raise ValueError(f"connection string {url!r}: {scheme} needs a host")
    return Endpoint(kind, host=host or "0.0.0.0", port=port)
