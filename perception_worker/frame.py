"""One RGB-D observation, decoded lazily: the colour image for the detector, the depth image
only when a detection needs 3D points."""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import cv2
import numpy as np

from shared.camera import Intrinsics
from shared.geometry import Pose2D
from shared.messages import RGBD, DecodeError, decode, observation_digest

_REDUCED = {2: cv2.IMREAD_REDUCED_COLOR_2, 4: cv2.IMREAD_REDUCED_COLOR_4, 8: cv2.IMREAD_REDUCED_COLOR_8}


class FrameError(ValueError):
    """An observation whose payload or images cannot be decoded."""


class DepthMissing(FrameError):
    """The frame was fetched without its depth image (``_parts=color``) and a stage needs it."""


@dataclass
class Frame:
    msg: RGBD
    digest: str = ""
    _decoded: dict = field(default_factory=dict, repr=False)

    @staticmethod
    def from_payload(payload: bytes, digest: str | None = None) -> "Frame":
        """``digest``: the whole stored observation's (from the reply's attachment) when the
        payload is a partial reply; by default the payload's own."""
        try:
            msg = decode(payload, RGBD)
        except DecodeError as e:
            raise FrameError(str(e)) from None
        return Frame(msg, digest or observation_digest(payload))

    @property
    def has_depth(self) -> bool:
        return len(self.msg.depth_png) > 0

    def add_depth(self, payload: bytes) -> None:
        """Complete a colour-only frame with the depth image of a ``_parts=depth`` reply."""
        try:
            other = decode(payload, RGBD)
        except DecodeError as e:
            raise FrameError(str(e)) from None
        if (other.robot, other.seq) != (self.msg.robot, self.msg.seq):
            raise FrameError(f"depth reply is for {other.robot}/{other.seq}, not {self.msg.robot}/{self.msg.seq}")
        self.msg.depth_png = other.depth_png
        self.__dict__.pop("depth", None)

    def revise_pose(self, pose) -> None:
        """Place this frame's objects with ``pose`` (x, y, yaw; the robot's newest pose revision,
        ``shared/pose_revisions.py``) instead of the pose it was stored with; its digest, and so its
        cached pose-free results (detections, base-frame geometry, colours), stay the same."""
        self.msg.pose = [float(v) for v in pose]
        self.__dict__.pop("pose", None)

    @property
    def seq(self) -> int:
        return self.msg.seq

    @property
    def scene(self) -> str:
        return self.msg.scene

    @cached_property
    def intrinsics(self) -> Intrinsics:
        return Intrinsics.from_list(self.msg.intrinsics)

    @cached_property
    def extrinsics(self) -> np.ndarray:
        return np.asarray(self.msg.extrinsics, float).reshape(4, 4)

    @cached_property
    def pose(self) -> Pose2D:
        return Pose2D(*self.msg.pose)

    @cached_property
    def rgb(self) -> np.ndarray:
        buf = np.frombuffer(self.msg.color_jpeg, np.uint8)
        img = cv2.imdecode(buf, cv2.IMREAD_COLOR) if buf.size else None
        if img is None:
            raise FrameError(f"frame {self.seq}: colour image is not a decodable JPEG/PNG ({buf.size} bytes)")
        self._check_size(img, "colour")
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)

    def rgb_at(self, factor: int) -> np.ndarray:
        """The colour image at 1/``factor`` resolution (1, 2, 4 or 8), decoded at that size:
        a JPEG decoder scales in the DCT domain, so a smaller image costs less to decode."""
        if factor == 1:
            return self.rgb
        if factor not in _REDUCED:
            raise ValueError(f"reduction factor must be 1, 2, 4 or 8, not {factor}")
        got = self._decoded.get(("rgb", factor))
        if got is None:
            buf = np.frombuffer(self.msg.color_jpeg, np.uint8)
            img = cv2.imdecode(buf, _REDUCED[factor]) if buf.size else None
            if img is None:
                raise FrameError(f"frame {self.seq}: colour image is not a decodable JPEG/PNG ({buf.size} bytes)")
            k = self.intrinsics
            if img.shape[1] != -(-k.width // factor) or img.shape[0] != -(-k.height // factor):
                raise FrameError(f"frame {self.seq}: colour image is {img.shape[1] * factor}x{img.shape[0] * factor}, "
                                 f"intrinsics say {k.width}x{k.height}")
            got = self._decoded[("rgb", factor)] = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        return got

    def has_rgb(self, factor: int) -> bool:
        return "rgb" in self.__dict__ if factor == 1 else ("rgb", factor) in self._decoded

    @cached_property
    def depth(self) -> np.ndarray:
        """Depth in metres (0 = no return)."""
        if not self.has_depth:
            raise DepthMissing(f"frame {self.seq}: fetched without its depth image")
        buf = np.frombuffer(self.msg.depth_png, np.uint8)
        img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED) if buf.size else None
        if img is None or img.ndim != 2:
            raise FrameError(f"frame {self.seq}: depth image is not a decodable single-channel 16-bit PNG")
        self._check_size(img, "depth")
        return img.astype(np.float32) * np.float32(self.msg.depth_scale)

    def _check_size(self, img: np.ndarray, what: str) -> None:
        k = self.intrinsics
        if img.shape[1] != k.width or img.shape[0] != k.height:
            raise FrameError(f"frame {self.seq}: {what} image is {img.shape[1]}x{img.shape[0]}, "
                             f"intrinsics say {k.width}x{k.height}")


def encode_rgbd(robot: str, seq: int, scene: str, pose: Pose2D, rgb: np.ndarray, depth_m: np.ndarray,
                intrinsics: Intrinsics, extrinsics: np.ndarray, stamp: float = 0.0, jpeg_quality: int = 90) -> RGBD:
    """Build an RGBD message from images (used by test stores and benchmarks)."""
    ok, jpg = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
    mm = np.clip(np.nan_to_num(depth_m) * 1000.0, 0, 65535).astype(np.uint16)
    ok2, png = cv2.imencode(".png", mm)
    assert ok and ok2
    return RGBD(robot=robot, seq=seq, stamp=stamp, scene=scene, pose=list(pose.as_tuple()),
                intrinsics=intrinsics.as_list(), extrinsics=[float(v) for v in np.asarray(extrinsics).ravel()],
                color_jpeg=jpg.tobytes(), depth_png=png.tobytes())
