"""The UDP JSON schema: what is a pose and why the rest is not; and when it came."""

from __future__ import annotations

import asyncio
import json
import math
import socket
import sys
import time

import pytest

from ofpilot.messages import ExternalPose
from ofpilot.pose.config import UdpJsonConfig
from ofpilot.pose.udp_json import MAX_DATAGRAM_BYTES, ParsedPose, UdpJsonSource, parse_pose_json

from ..link.conftest import free_udp_port, wait_until

GOOD = {"t": 12.5, "x": 1.0, "y": 2.0, "z": 0.5, "qw": 1.0, "qx": 0.0, "qy": 0.0, "qz": 0.0}


def parse(obj: object, **fields: str) -> ParsedPose | str:
    return parse_pose_json(json.dumps(obj).encode(), fields=UdpJsonConfig(**fields))


def test_the_default_schema() -> None:
    p = parse(GOOD)
    assert isinstance(p, ParsedPose)
    assert (p.source_time_s, p.x_m, p.y_m, p.z_m, p.q) == (12.5, 1.0, 2.0, 0.5, (1, 0, 0, 0))


def test_field_names_and_nested_objects() -> None:
    msg = {
        "stamp": 3,
        "pose": {
            "position": {"x": 1, "y": 2, "z": 3},
            "orientation": {"w": 0.0, "x": 0.0, "y": 0.0, "z": 1.0},
        },
    }
    p = parse(
        msg,
        time_field="stamp",
        x_field="pose.position.x",
        y_field="pose.position.y",
        z_field="pose.position.z",
        qw_field="pose.orientation.w",
        qx_field="pose.orientation.x",
        qy_field="pose.orientation.y",
        qz_field="pose.orientation.z",
    )
    assert isinstance(p, ParsedPose)
    assert (p.x_m, p.y_m, p.z_m) == (1.0, 2.0, 3.0)
    assert p.q == (0.0, 0.0, 0.0, 1.0)


def test_no_time_field_configured() -> None:
    p = parse({k: v for k, v in GOOD.items() if k != "t"}, time_field="")
    assert isinstance(p, ParsedPose)
    assert math.isnan(p.source_time_s)


def test_a_quaternion_a_little_off_unit_is_normalised() -> None:
    p = parse({**GOOD, "qw": -0.5, "qx": 0.0, "qy": 0.0, "qz": -0.9})
    assert isinstance(p, ParsedPose)
    n = (0.5**2 + 0.9**2) ** 0.5
    assert p.q == pytest.approx((0.5 / n, 0.0, 0.0, 0.9 / n))  # same rotation, scalar >= 0


@pytest.mark.parametrize(
    ("data", "reason"),
    [
        (b"{not json", "not_json"),
        (b"\xff\xfe\x00", "not_json"),
        (b"[1, 2, 3]", "not_an_object"),
        (b'"pose"', "not_an_object"),
        (json.dumps({**GOOD, "x": "1.0"}).encode(), "not_a_number:x"),
        (json.dumps({**GOOD, "y": True}).encode(), "not_a_number:y"),
        (json.dumps({**GOOD, "z": None}).encode(), "not_a_number:z"),
        (json.dumps({k: v for k, v in GOOD.items() if k != "qx"}).encode(), "missing:qx"),
        (json.dumps({k: v for k, v in GOOD.items() if k != "t"}).encode(), "missing:t"),
        (b'{"t": 1, "x": NaN, "y": 0, "z": 0, "qw": 1, "qx": 0, "qy": 0, "qz": 0}', "not_finite:x"),
        (
            b'{"t": Infinity, "x": 0, "y": 0, "z": 0, "qw": 1, "qx": 0, "qy": 0, "qz": 0}',
            "not_finite:t",
        ),
        (json.dumps({**GOOD, "qw": 0.0}).encode(), "quaternion_not_unit"),
        (json.dumps({**GOOD, "qw": 3.0}).encode(), "quaternion_not_unit"),
        (b" " * (MAX_DATAGRAM_BYTES + 1), "too_large"),
        (b"[" * 100_00, "too_large"),
        (b"[" * 3000, "not_json"),
        (b"", "not_json"),
    ],
)
def test_what_is_no_pose_and_why(data: bytes, reason: str) -> None:
    assert parse_pose_json(data, fields=UdpJsonConfig()) == reason


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="kernel stamps: Linux only")
async def test_a_pose_that_waited_in_the_socket_is_dated_from_its_arrival() -> None:
    # A pose with no time of its own is dated when it came: a daemon starved of CPU read it
    # late, and dated from the read it went to the estimator as new.
    src = UdpJsonSource(
        UdpJsonConfig(port=free_udp_port(), time_field=""), frame="ned", clock=time.monotonic
    )
    got: list[ExternalPose] = []

    async def pull() -> None:
        async for p in src.poses():
            got.append(p)

    puller = asyncio.create_task(pull())
    try:
        await wait_until(lambda: src.local_port is not None, 5.0, "the source's socket")
        assert src.local_port is not None
        pose = {k: v for k, v in GOOD.items() if k != "t"}
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            sent: list[tuple[float, float]] = []
            for x in (1.0, 2.0):
                data = json.dumps({**pose, "x": x}).encode()
                before = time.monotonic()
                s.sendto(data, ("127.0.0.1", src.local_port))
                sent.append((before, time.monotonic()))
                time.sleep(0.3)  # noqa: ASYNC251 -- the stall under test: nothing reads
            await wait_until(lambda: len(got) == 2, 2.0, "both poses")
    finally:
        puller.cancel()
        await asyncio.gather(puller, return_exceptions=True)
    for p, (before, after) in zip(got, sent, strict=True):
        assert before - 0.005 <= p.received_s <= after + 0.02
