"""How each record becomes the bytes of its MCAP channel, apart from the file they go to
(``ofpilot.record.writer``).

Foxglove's well-known types (CompressedImage, ImageAnnotations, PoseInFrame, FrameTransform)
are encoded by foxglove-sdk as protobuf, ofpilot's own messages as JSON with a JSON Schema
(``ofpilot.record.codec``). Every function here takes a record and its stamp and returns bytes:
no file, no clock.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import cv2
import numpy as np
from foxglove.messages import (
    Color,
    CompressedImage,
    FrameTransform,
    ImageAnnotations,
    Point2,
    PointsAnnotation,
    PointsAnnotationType,
    Pose,
    PoseInFrame,
    Quaternion,
    Timestamp,
    Vector3,
)

from ofpilot.flow.arrows import FlowArrows, flow_arrows
from ofpilot.messages import (
    Attitude,
    BodyRates,
    BodyVelocity,
    CameraIntrinsics,
    FlowSample,
    GuidanceOutput,
    RelayedPose,
    VehicleState,
    Waypoint,
    quaternion_wxyz_from_euler,
)
from ofpilot.record import codec
from ofpilot.record.live import ChannelSpec

_FOXGLOVE_TYPES: dict[str, Any] = {
    codec.TOPIC_FRAME: CompressedImage,
    codec.TOPIC_PREPARED: CompressedImage,
    codec.TOPIC_OVERLAY: ImageAnnotations,
    codec.TOPIC_POSE: PoseInFrame,
    codec.TOPIC_TF: FrameTransform,
    codec.TOPIC_EXTERNAL_POSE: PoseInFrame,
}

# NED (child) expressed in ENU "world" (parent): 180 deg about (1, 1, 0)/sqrt(2).
_NED_IN_ENU = Quaternion(x=math.sqrt(0.5), y=math.sqrt(0.5), z=0.0, w=0.0)
_OVERLAY_COLOR = Color(r=0.1, g=1.0, b=0.2, a=1.0)


@functools.cache
def channel_spec(topic: str) -> ChannelSpec:
    """How ``topic`` is written: protobuf for Foxglove's well-known types, else JSON with a
    JSON Schema."""
    if topic in _FOXGLOVE_TYPES:
        s = _FOXGLOVE_TYPES[topic].get_schema()
        return ChannelSpec(topic, "protobuf", s.name, s.encoding, bytes(s.data))
    name, schema = codec.JSON_CHANNELS[topic]
    return ChannelSpec(topic, "json", name, "jsonschema", codec.dumps(schema))


def recorded_topics() -> tuple[str, ...]:
    """Every topic the recorder can write."""
    return (*_FOXGLOVE_TYPES, *codec.JSON_CHANNELS)


def _stamp(t_ns: int) -> Timestamp:
    return Timestamp(sec=t_ns // 1_000_000_000, nsec=t_ns % 1_000_000_000)


def quaternion_from_euler(*, roll_rad: float, pitch_rad: float, yaw_rad: float) -> Quaternion:
    """Body (FRD) orientation in NED from ZYX Euler angles, as a Foxglove quaternion."""
    w, x, y, z = quaternion_wxyz_from_euler(roll_rad=roll_rad, pitch_rad=pitch_rad, yaw_rad=yaw_rad)
    return Quaternion(x=x, y=y, z=z, w=w)


def check_image(image: np.ndarray, *, name: str, gray_only: bool = False) -> np.ndarray:
    """``image`` if it is a non-empty uint8 (H, W) gray (or, unless ``gray_only``, (H, W, 3)
    BGR) array; ``ValueError`` naming it otherwise."""
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8:
        raise ValueError(
            f"{name} must be a uint8 numpy array, got {getattr(image, 'dtype', image)}"
        )
    ok_color = image.ndim == 3 and image.shape[2] in (1, 3) and not gray_only
    if not (image.ndim == 2 or ok_color) or image.size == 0:
        want = "(H, W)" if gray_only else "(H, W) gray or (H, W, 3) BGR"
        raise ValueError(f"{name} must be a non-empty {want} array, got shape {image.shape}")
    return image


def jpeg_image(image: np.ndarray, *, t_ns: int, quality: int) -> bytes:
    """A camera frame as a JPEG ``foxglove.CompressedImage``."""
    return _compressed(image, ".jpg", [int(cv2.IMWRITE_JPEG_QUALITY), quality], t_ns, "jpeg")


def png_image(gray: np.ndarray, *, t_ns: int) -> bytes:
    """A prepared frame as a lossless PNG ``foxglove.CompressedImage``."""
    # PNG level 1: lossless like every level, and the cheapest to encode.
    return _compressed(gray, ".png", [int(cv2.IMWRITE_PNG_COMPRESSION), 1], t_ns, "png")


def _compressed(image: np.ndarray, ext: str, params: list[int], t_ns: int, fmt: str) -> bytes:
    ok, buf = cv2.imencode(ext, image, params)
    if not ok:
        raise ValueError(f"{fmt.upper()} encoding failed for a frame of shape {image.shape}")
    msg = CompressedImage(
        timestamp=_stamp(t_ns), frame_id=codec.FRAME_CAMERA, data=buf.tobytes(), format=fmt
    )
    return msg.encode()


def flow_overlay(
    field: tuple[np.ndarray, np.ndarray], *, t_ns: int, step_px: int, scale: float
) -> ImageAnnotations:
    """The flow field ``(u, v)`` (px/frame, shape (H, W)) as arrow segments on a grid.

    Drawn in the processing image's pixel coordinates: view it over ``/flow/prepared``.
    """
    return arrows_overlay(flow_arrows(*field, step_px=step_px), t_ns=t_ns, scale=scale)


def arrows_overlay(arrows: FlowArrows, *, t_ns: int, scale: float) -> ImageAnnotations:
    """``FlowArrows`` as line segments, each ``scale`` times its flow long."""
    xs, ys = arrows.x_px, arrows.y_px
    du, dv = arrows.u_px * scale, arrows.v_px * scale
    seg = np.stack([xs, ys, xs + du, ys + dv], axis=-1).reshape(-1, 4).astype(float)
    points = []
    for x0, y0, x1, y1 in seg.tolist():
        points.append(Point2(x=x0, y=y0))
        points.append(Point2(x=x1, y=y1))
    stamp = _stamp(t_ns)
    return ImageAnnotations(
        timestamp=stamp,
        points=[
            PointsAnnotation(
                timestamp=stamp,
                type=PointsAnnotationType.LineList,
                points=points,
                outline_color=_OVERLAY_COLOR,
                thickness=1.0,
            )
        ],
    )


def intrinsics_metadata(intrinsics: CameraIntrinsics) -> dict[str, str]:
    """The camera intrinsics as the ``"ofpilot.camera"`` metadata record's strings."""
    return {k: repr(v) for k, v in codec.to_dict(intrinsics).items()}


def waypoints_record(
    t_s: float,
    waypoints: Sequence[Waypoint],
    *,
    origin_down_m: float,
    frame_origin_ned_m: tuple[float, float, float] | None,
) -> bytes:
    """The route a ``Guidance`` was made with, on ``/guidance/waypoints`` (JSON)."""
    record: dict[str, Any] = {
        "time_s": t_s,
        "origin_down_m": origin_down_m,
        "waypoints": [codec.to_dict(w) for w in waypoints],
    }
    if frame_origin_ned_m is not None:
        n, e, d = frame_origin_ned_m
        record["frame_origin"] = {"north_m": n, "east_m": e, "down_m": d}
    return codec.dumps(record)


def flow_inputs_record(
    t_s: float,
    *,
    body_rates: BodyRates | None,
    body_velocity: BodyVelocity | None,
    attitude: Attitude | None,
) -> bytes | None:
    """What the flow step was handed with a prepared frame, on ``/flow/body_rates`` (JSON);
    None when it was handed none of them."""
    handed = {"body_rates": body_rates, "body_velocity": body_velocity, "attitude": attitude}
    if all(v is None for v in handed.values()):
        return None
    record = {k: codec.to_dict(v) for k, v in handed.items() if v is not None}
    return codec.dumps({"t_s": t_s, **record})


def guidance_record(
    output: GuidanceOutput,
    *,
    samples: Iterable[FlowSample] | None,
    vehicle: VehicleState | None,
    veto: bool,
) -> bytes:
    """A guidance tick with the inputs it consumed, on ``/guidance/output`` (JSON)."""
    d = codec.guidance_to_dict(output)
    if veto:
        d["veto"] = True
    if samples is not None or vehicle is not None:
        d["inputs"] = {
            "sample_t_curr_s": [s.t_curr_s for s in samples or ()],
            "vehicle_time_s": vehicle.time_s if vehicle is not None else None,
            "vehicle": codec.to_dict(vehicle) if vehicle is not None else None,
        }
    return codec.dumps(d)


def vehicle_pose(state: VehicleState, *, t_ns: int) -> tuple[bytes, bytes]:
    """``foxglove.PoseInFrame`` of ``state`` in the local NED frame, and the ``local_ned ->
    base_link`` ``FrameTransform``."""
    stamp = _stamp(t_ns)
    position = Vector3(x=state.north_m, y=state.east_m, z=state.down_m)
    q = quaternion_from_euler(
        roll_rad=state.roll_rad, pitch_rad=state.pitch_rad, yaw_rad=state.yaw_rad
    )
    pose = PoseInFrame(
        timestamp=stamp, frame_id=codec.FRAME_NED, pose=Pose(position=position, orientation=q)
    )
    tf = FrameTransform(
        timestamp=stamp,
        parent_frame_id=codec.FRAME_NED,
        child_frame_id=codec.FRAME_BODY,
        translation=position,
        rotation=q,
    )
    return pose.encode(), tf.encode()


def ned_in_world(*, t_ns: int) -> bytes:
    """The static ``world -> local_ned`` ``FrameTransform`` (NED hung under ENU)."""
    return FrameTransform(
        timestamp=_stamp(t_ns),
        parent_frame_id=codec.FRAME_WORLD,
        child_frame_id=codec.FRAME_NED,
        translation=Vector3(x=0.0, y=0.0, z=0.0),
        rotation=_NED_IN_ENU,
    ).encode()


def external_pose(pose: RelayedPose, *, t_ns: int) -> bytes:
    """A relayed external pose as ``foxglove.PoseInFrame`` in the local NED frame."""
    msg = PoseInFrame(
        timestamp=_stamp(t_ns),
        frame_id=codec.FRAME_NED,
        pose=Pose(
            position=Vector3(x=pose.north_m, y=pose.east_m, z=pose.down_m),
            orientation=Quaternion(x=pose.q_x, y=pose.q_y, z=pose.q_z, w=pose.q_w),
        ),
    )
    return msg.encode()


def event_record(t_s: float, name: str, fields: Mapping[str, Any]) -> bytes:
    """A named event with its fields, on ``/events`` (JSON)."""
    return codec.dumps({"time_s": t_s, "name": name, "fields": dict(fields)})
