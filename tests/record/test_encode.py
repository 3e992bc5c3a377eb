"""The records' encodings on their own, no file: what ``Recorder`` writes is these bytes."""

from __future__ import annotations

import json
from typing import Any

import cv2
import numpy as np
import pytest
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory

from ofpilot.messages import BodyRates
from ofpilot.record import codec, encode
from tests.record._flight import vehicle_state


def decode(topic: str, data: bytes) -> Any:
    spec = encode.channel_spec(topic)
    schema = Schema(
        id=1, name=spec.schema_name, encoding=spec.schema_encoding, data=spec.schema_data
    )
    decoder = DecoderFactory().decoder_for(spec.message_encoding, schema)
    assert decoder is not None
    return decoder(data)


def test_a_prepared_frame_is_a_lossless_png_stamped_with_its_sample_time() -> None:
    gray = np.random.default_rng(3).integers(0, 256, (24, 32), dtype=np.uint8)
    msg = decode(codec.TOPIC_PREPARED, encode.png_image(gray, t_ns=1_500_000_001))
    assert (msg.format, msg.frame_id) == ("png", codec.FRAME_CAMERA)
    assert (msg.timestamp.seconds, msg.timestamp.nanos) == (1, 500_000_001)
    back = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_UNCHANGED)
    assert np.array_equal(back, gray)


def test_the_vehicle_pose_and_its_transform_carry_the_same_ned_position() -> None:
    state = vehicle_state(2.0)
    pose_bytes, tf_bytes = encode.vehicle_pose(state, t_ns=2_000_000_000)
    pose, tf = decode(codec.TOPIC_POSE, pose_bytes), decode(codec.TOPIC_TF, tf_bytes)
    p = pose.pose.position
    assert (p.x, p.y, p.z) == (state.north_m, state.east_m, state.down_m)
    assert (tf.parent_frame_id, tf.child_frame_id) == (codec.FRAME_NED, codec.FRAME_BODY)
    assert (tf.translation.x, tf.translation.y, tf.translation.z) == (p.x, p.y, p.z)
    assert str(tf.rotation) == str(pose.pose.orientation)


def test_flow_inputs_are_written_only_when_there_are_some() -> None:
    none = {"body_rates": None, "body_velocity": None, "attitude": None}
    assert encode.flow_inputs_record(1.0, **none) is None
    rates = BodyRates(0.1, 0.2, float("nan"))
    data = encode.flow_inputs_record(1.0, **{**none, "body_rates": rates})
    assert data is not None
    assert json.loads(data)["body_rates"] == {
        "roll_rate_rad_s": 0.1,
        "pitch_rate_rad_s": 0.2,
        "yaw_rate_rad_s": None,  # NaN as null: JSON has none
    }


def test_an_image_that_is_not_uint8_gray_or_bgr_is_refused_by_name() -> None:
    with pytest.raises(ValueError, match="frame must be a uint8"):
        encode.check_image(np.zeros((4, 4), np.float32), name="frame")
    with pytest.raises(ValueError, match=r"prepared must be a non-empty \(H, W\) array"):
        encode.check_image(np.zeros((4, 4, 3), np.uint8), name="prepared", gray_only=True)
