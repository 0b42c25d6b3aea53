"""Observations as MCAP records with Foxglove well-known schemas (JSON-schema encoding).

Each stored observation becomes Foxglove messages that Foxglove Studio can show:

| sensor | topic | schema |
|---|---|---|
| rgbd | ``/<robot>/<scene>/rgbd/depth`` then ``/<robot>/<scene>/rgbd/color`` | ``foxglove.CompressedImage`` (16-bit PNG, JPEG) |
| scan | ``/<robot>/<scene>/scan`` | ``foxglove.LaserScan`` |
| odom | ``/<robot>/<scene>/odom`` (+ ``/tf``) | ``foxglove.PoseInFrame`` (+ ``foxglove.FrameTransform`` map→base_link) |

Binary data is base64 in the JSON (as Foxglove's JSON encoding expects). The scene label
and seq are channel metadata (``robot``, ``scene``, ``sensor``), the MCAP message
``sequence`` and a ``cnlu`` member of each message. ``cnlu`` also holds the fields that
Foxglove's schemas lack (intrinsics, extrinsics, exact stamps, odometry, the raw float32
ranges), so that :func:`to_message` rebuilds exactly the ``shared.messages`` object that was
recorded, and :func:`shared.messages.encode` of it gives the same bytes that were served live.
The record of an RGB-D frame with the full ``cnlu`` is written *last* (colour after depth): an
observation exists in the log once that record is complete.
"""
from __future__ import annotations

import base64
import json
import math

import numpy as np

from shared.geometry import yaw_to_quaternion
from shared.messages import RGBD, Message, Odom, Scan

ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"

_TIME = {"type": "object", "title": "time", "properties": {"sec": {"type": "integer", "minimum": 0},
                                                         "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}}
_VEC3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}
_POSE = {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}}
_CNLU = {"type": "object", "description": "compact-nlu metadata: scene label, seq, and what the Foxglove schema lacks"}

SCHEMAS: dict[str, dict] = {
    "foxglove.CompressedImage": {
        "title": "foxglove.CompressedImage", "description": "A compressed image", "type": "object",
        "properties": {"timestamp": _TIME, "frame_id": {"type": "string"},
                       "data": {"type": "string", "contentEncoding": "base64"}, "format": {"type": "string"},
                       "cnlu": _CNLU}},
    "foxglove.LaserScan": {
        "title": "foxglove.LaserScan", "description": "A single scan from a planar laser range-finder", "type": "object",
        "properties": {"timestamp": _TIME, "frame_id": {"type": "string"}, "pose": _POSE,
                       "start_angle": {"type": "number"}, "end_angle": {"type": "number"},
                       "ranges": {"type": "array", "items": {"type": "number"}},
                       "intensities": {"type": "array", "items": {"type": "number"}}, "cnlu": _CNLU}},
    "foxglove.PoseInFrame": {
        "title": "foxglove.PoseInFrame", "description": "A timestamped pose in a named coordinate frame", "type": "object",
        "properties": {"timestamp": _TIME, "frame_id": {"type": "string"}, "pose": _POSE, "cnlu": _CNLU}},
    "foxglove.FrameTransform": {
        "title": "foxglove.FrameTransform", "description": "A transform between two reference frames", "type": "object",
        "properties": {"timestamp": _TIME, "parent_frame_id": {"type": "string"}, "child_frame_id": {"type": "string"},
                       "translation": _VEC3, "rotation": _QUAT}},
}


def stamp_time(stamp: float) -> dict:
    sec = math.floor(stamp) if stamp >= 0 else 0
    nsec = min(999_999_999, max(0, int(round((stamp - sec) * 1e9)))) if stamp >= 0 else 0
    return {"sec": int(sec), "nsec": nsec}


def stamp_ns(stamp: float) -> int:
    return max(0, int(round(stamp * 1e9)))


def _b64(b: bytes) -> str:
    return base64.b64encode(b).decode("ascii")


def _pose(x: float, y: float, yaw: float) -> dict:
    qx, qy, qz, qw = yaw_to_quaternion(yaw)
    return {"position": {"x": x, "y": y, "z": 0.0}, "orientation": {"x": qx, "y": qy, "z": qz, "w": qw}}


def topic(robot: str, scene: str, stream: str) -> str:
    return f"/{robot}/{scene}/{stream}"


def records(msg: Message) -> list[tuple[str, str, dict]]:
    """(stream, schema name, JSON body) records of one observation, in write order; the last
    one completes the observation. ``stream`` is ``rgbd/depth``, ``rgbd/color``, ``scan``, ``odom`` or ``tf``."""
    t = stamp_time(msg.stamp)
    if isinstance(msg, RGBD):
        meta = msg.model_dump(mode="python", exclude={"color_jpeg", "depth_png"})
        return [
            ("rgbd/depth", "foxglove.CompressedImage",
             {"timestamp": t, "frame_id": "camera_depth_optical", "data": _b64(msg.depth_png), "format": "png",
              "cnlu": {"seq": msg.seq, "scene": msg.scene}}),
            ("rgbd/color", "foxglove.CompressedImage",
             {"timestamp": t, "frame_id": "camera_color_optical", "data": _b64(msg.color_jpeg), "format": "jpeg",
              "cnlu": meta}),
        ]
    if isinstance(msg, Scan):
        r = np.frombuffer(msg.ranges, dtype="<f4")
        meta = msg.model_dump(mode="python", exclude={"ranges"})
        meta["ranges_f32"] = _b64(msg.ranges)
        shown = np.where(np.isfinite(r), r, 0.0).astype(float).tolist()
        return [("scan", "foxglove.LaserScan",
                 {"timestamp": t, "frame_id": "laser", "pose": _pose(0.0, 0.0, 0.0),
                  "start_angle": msg.angle_min, "end_angle": msg.angle_min + msg.angle_increment * max(0, len(r) - 1),
                  "ranges": shown, "intensities": [], "cnlu": meta})]
    if isinstance(msg, Odom):
        x, y, yaw = msg.pose
        qx, qy, qz, qw = yaw_to_quaternion(yaw)
        return [
            ("tf", "foxglove.FrameTransform",
             {"timestamp": t, "parent_frame_id": "map", "child_frame_id": f"{msg.robot}/base_link",
              "translation": {"x": x, "y": y, "z": 0.0}, "rotation": {"x": qx, "y": qy, "z": qz, "w": qw}}),
            ("odom", "foxglove.PoseInFrame",
             {"timestamp": t, "frame_id": "map", "pose": _pose(x, y, yaw), "cnlu": msg.model_dump(mode="python")}),
        ]
    raise TypeError(f"cannot record a {type(msg).__name__}")


def dumps(body: dict) -> bytes:
    return json.dumps(body, separators=(",", ":"), allow_nan=False).encode()


class RecordError(ValueError):
    """A stored record cannot be turned back into an observation."""


def to_message(sensor: str, parts: dict[str, bytes]) -> Message:
    """Rebuild the observation from its records' JSON bodies (keyed by stream)."""
    try:
        if sensor == "rgbd":
            color, depth = json.loads(parts["rgbd/color"]), json.loads(parts["rgbd/depth"])
            return RGBD(**color["cnlu"], color_jpeg=base64.b64decode(color["data"]),
                        depth_png=base64.b64decode(depth["data"]))
        if sensor == "scan":
            meta = dict(json.loads(parts["scan"])["cnlu"])
            raw = base64.b64decode(meta.pop("ranges_f32"))
            return Scan(**meta, ranges=raw)
        if sensor == "odom":
            return Odom(**json.loads(parts["odom"])["cnlu"])
    except RecordError:
        raise
    except Exception as e:
        raise RecordError(f"stored {sensor} record is damaged: {type(e).__name__}: {e}") from None
    raise RecordError(f"unknown sensor {sensor!r}")


SENSOR_STREAMS = {"rgbd": ("rgbd/depth", "rgbd/color"), "scan": ("scan",), "odom": ("odom",)}
LAST_STREAM = {s: streams[-1] for s, streams in SENSOR_STREAMS.items()}
STREAM_SENSOR = {st: s for s, streams in SENSOR_STREAMS.items() for st in streams}
