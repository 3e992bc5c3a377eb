"""The live view through the whole daemon: ``ofpilot run --live`` flying the fake autopilot,
watched by a WebSocket client speaking Foxglove's protocol, as the Foxglove app would."""

from __future__ import annotations

import asyncio
import json
import re
import signal
import struct
import sys
from pathlib import Path
from typing import Any

import pytest
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed

from ofpilot.fakeap.autopilot import FakeAutopilot
from ofpilot.record import LogReader
from ofpilot.record.encode import recorded_topics
from ofpilot.record.summary import summarize

SUBPROTOCOL = "foxglove.sdk.v1"
LAYOUT = Path(__file__).resolve().parents[2] / "foxglove" / "ofpilot-layout.json"
WATCHED = ("/vehicle/state", "/guidance/output", "/camera/image", "/flow/sample", "/setpoint")


def _config(tmp_path: Path, port: int) -> Path:
    cfg = tmp_path / "ofpilot.toml"
    cfg.write_text(
        '[camera]\nsource = "sim:l-shape"\nwidth_px = 160\nheight_px = 120\nhfov_deg = 90.0\n'
        "[flow]\nwidth_px = 80\nheight_px = 60\niterations = 30\n"
        f'[link]\nurl = "udpin://127.0.0.1:{port}"\nautopilot = "px4"\nbackend = "pymavlink"\n'
        'engage = "auto"\nstart_altitude_m = 1.5\n'
        "[guidance]\nrate_hz = 2.0\n"
        "[daemon]\nwaypoints = [{north_m = 8.0, east_m = 0.0, up_m = 1.5}]\n"
        f'[record]\ndirectory = "{tmp_path / "logs"}"\n'
    )
    return cfg


async def _live_url(stderr: asyncio.StreamReader, lines: list[str]) -> str:
    """The URL the daemon's ``live_view`` line names (port 0: the one the server got)."""
    while True:
        line = (await stderr.readline()).decode()
        if not line:
            raise AssertionError("the daemon ended before serving:\n" + "".join(lines))
        lines.append(line)
        if "live_view" in line and (m := re.search(r"url=(ws://\S+)", line)):
            return m.group(1)


async def _drain(stderr: asyncio.StreamReader, lines: list[str]) -> None:
    while line := await stderr.readline():
        lines.append(line.decode())


async def test_a_viewer_of_a_daemon_flight_gets_the_log_s_channels_and_their_messages(
    px4: tuple[FakeAutopilot, int], tmp_path: Path
) -> None:
    ap, port = px4
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        *("-m", "ofpilot", "run", "--no-status", "--live", "127.0.0.1:0"),
        *("--config", str(_config(tmp_path, port))),
        stdout=asyncio.subprocess.DEVNULL,
        stderr=asyncio.subprocess.PIPE,
    )
    assert proc.stderr is not None
    lines: list[str] = []
    advertised: dict[str, dict[str, Any]] = {}
    received: dict[str, list[bytes]] = {t: [] for t in WATCHED}
    try:
        url = await asyncio.wait_for(_live_url(proc.stderr, lines), 30)
        drain = asyncio.create_task(_drain(proc.stderr, lines))
        async with connect(url, subprotocols=[SUBPROTOCOL]) as ws:  # type: ignore[list-item]
            info = json.loads(await asyncio.wait_for(ws.recv(), 5))
            assert info["op"] == "serverInfo"
            by_sub: dict[int, str] = {}
            errors: list[str] = []

            async def watch() -> None:
                while not all(received.values()):
                    msg = await ws.recv()
                    op = json.loads(msg) if isinstance(msg, str) else {"op": None}
                    if op["op"] == "advertise":
                        new = [c for c in op["channels"] if c["topic"] in WATCHED]
                        advertised.update({c["topic"]: c for c in op["channels"]})
                        if new:
                            subs = [{"id": c["id"], "channelId": c["id"]} for c in new]
                            by_sub.update({c["id"]: c["topic"] for c in new})
                            await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                    elif op["op"] == "status":
                        errors.append(op["message"])  # e.g. a subscription refused
                    elif isinstance(msg, bytes) and msg[0] == 1:  # opcode 1: message data
                        (sub,) = struct.unpack_from("<I", msg, 1)
                        received[by_sub[sub]].append(msg[13:])

            # Guidance ticks once the fake has taken off and the daemon engaged.
            try:
                await asyncio.wait_for(watch(), 90)
            except TimeoutError:
                counts = {t: len(m) for t, m in received.items()}
                pytest.fail(f"messages {counts}, server said {errors}:\n" + "".join(lines[-30:]))
            assert not errors
            assert ap.setpoints, "the daemon streamed setpoints meanwhile"
            proc.send_signal(signal.SIGTERM)
            try:  # the channels advertised until the daemon closes the server
                while True:
                    msg = await asyncio.wait_for(ws.recv(), 15)
                    if isinstance(msg, str) and (op := json.loads(msg))["op"] == "advertise":
                        advertised.update({c["topic"]: c for c in op["channels"]})
            except ConnectionClosed:
                pass
        assert await asyncio.wait_for(proc.wait(), 15) == 0, "".join(lines)
        await drain
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()

    # Every channel the recorder can write is advertised from the start, so a subscription
    # never races the channel's creation; every channel of the flight's MCAP among them, with
    # its schema.
    assert set(advertised) == set(recorded_topics())
    (log_file,) = (tmp_path / "logs").glob("*.mcap")
    logged = summarize(LogReader(log_file)).channels
    assert set(logged) <= set(advertised), sorted(set(logged) - set(advertised))
    for topic in logged:
        assert advertised[topic]["schemaName"] == logged[topic].schema, topic
    # Every topic the shipped layout shows is served by a real flight.
    shown = set(re.findall(r'"(/[a-z_]+(?:/[a-z_]+)*)', LAYOUT.read_text(encoding="utf-8")))
    assert shown - {"/pose/external"} <= set(logged)  # pose in is opt-in
    # The messages are the flight's: states of the vehicle in the air, guidance commands.
    states = [json.loads(p) for p in received["/vehicle/state"]]
    assert all(s["time_s"] > 0 for s in states)
    outputs = [json.loads(p) for p in received["/guidance/output"]]
    assert outputs
    assert all(len(image) > 1000 for image in received["/camera/image"])
