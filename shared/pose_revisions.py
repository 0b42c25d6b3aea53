"""Revisions of the poses of a robot's stored observations (loop closure, issue 16).

A stored observation keeps the pose it was taken with. When the robot's pose graph is re-solved
(a loop closed), the robot makes a new **revision**: the optimised pose of every stored
observation of one sensor, numbered ``1, 2, …`` (a higher number is newer; 0 would be the
poses as stored and is never sent). It is answered by the robot's store on
``robots/<r>/map/poses/<sensor>`` (:func:`shared.keyspace.poses_key`) and put there on every
revision. A perception worker places the objects of an RGB-D frame with the newest revision's
pose of that frame (the stored pose where the revision has none).

Wire form: a msgpack map ``{schema, robot, sensor, revision, stamp, seqs, poses}`` with ``seqs``
little-endian uint32 and ``poses`` little-endian float64 (x, y, yaw) per seq; encoding
:data:`POSE_REVISION_ENCODING`. :meth:`PoseRevision.from_bytes` checks every field and raises
:class:`RevisionError` with a readable reason.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import msgpack
import numpy as np

from shared.messages import MAX_MESSAGE_BYTES, MAX_POSE_M
from shared.vocabulary import SENSORS

SCHEMA = "cnlu.PoseRevision/1"
POSE_REVISION_ENCODING = f"application/msgpack;{SCHEMA}"


class RevisionError(ValueError):
    """A payload is not a valid pose revision."""


@dataclass(frozen=True)
class PoseRevision:
    robot: str
    sensor: str
    revision: int
    stamp: float  # when it was made (epoch seconds)
    seqs: np.ndarray  # (N,) int
    poses: np.ndarray  # (N, 3) x, y, yaw in the map frame

    def __post_init__(self) -> None:
        if self.sensor not in SENSORS:
            raise RevisionError(f"unknown sensor {self.sensor!r}")
        if not isinstance(self.revision, int) or self.revision < 1:
            raise RevisionError(f"a revision number is a positive integer, got {self.revision!r}")
        seqs, poses = np.asarray(self.seqs), np.asarray(self.poses, float)
        if seqs.ndim != 1 or poses.shape != (len(seqs), 3):
            raise RevisionError(f"{len(seqs)} seqs need {len(seqs)}x3 poses, got shape {poses.shape}")
        if len(seqs) and (seqs.min() < 0 or len(np.unique(seqs)) != len(seqs)):
            raise RevisionError("seqs must be distinct and non-negative")
        if not np.all(np.isfinite(poses)) or (len(poses) and np.abs(poses[:, :2]).max() > MAX_POSE_M):
            raise RevisionError(f"a revised pose is not finite or more than {MAX_POSE_M:g} m from the map origin")
        if not math.isfinite(self.stamp):
            raise RevisionError("the revision's stamp is not finite")

    def __len__(self) -> int:
        return len(self.seqs)

    def pose_of(self) -> dict[int, tuple[float, float, float]]:
        """``seq → (x, y, yaw)``."""
        return {int(s): (float(p[0]), float(p[1]), float(p[2])) for s, p in zip(self.seqs, self.poses)}

    def to_bytes(self) -> bytes:
        return msgpack.packb({"schema": SCHEMA, "robot": self.robot, "sensor": self.sensor, "revision": self.revision,
                              "stamp": float(self.stamp), "seqs": np.asarray(self.seqs, "<u4").tobytes(),
                              "poses": np.asarray(self.poses, "<f8").tobytes()}, use_bin_type=True)

    @staticmethod
    def from_bytes(payload: bytes | bytearray | memoryview) -> "PoseRevision":
        if not isinstance(payload, (bytes, bytearray, memoryview)) or not 0 < len(payload) <= MAX_MESSAGE_BYTES:
            raise RevisionError("a pose revision is a non-empty payload within the message size limit")
        try:
            body = msgpack.unpackb(bytes(payload), raw=False)
        except Exception as e:
            raise RevisionError(f"payload is not valid msgpack: {type(e).__name__}") from None
        if not isinstance(body, dict) or body.get("schema") != SCHEMA:
            raise RevisionError(f"payload is not a {SCHEMA} map")
        try:
            seqs_b, poses_b = body["seqs"], body["poses"]
            if not isinstance(seqs_b, bytes) or not isinstance(poses_b, bytes) or len(seqs_b) % 4 or len(poses_b) % 24:
                raise RevisionError("seqs and poses must be uint32 and 3 x float64 byte strings")
            robot, sensor, revision, stamp = body["robot"], body["sensor"], body["revision"], body["stamp"]
            if not isinstance(robot, str) or not isinstance(stamp, (int, float)) or isinstance(revision, bool):
                raise RevisionError("robot, revision or stamp has the wrong type")
            return PoseRevision(robot, sensor, revision, float(stamp), np.frombuffer(seqs_b, "<u4").astype(np.int64),
                                np.frombuffer(poses_b, "<f8").reshape(-1, 3))
        except KeyError as e:
            raise RevisionError(f"pose revision lacks the field {e.args[0]!r}") from None
        except TypeError as e:
            raise RevisionError(f"pose revision has a field of the wrong type: {e}") from None
