"""Camera model: pinhole intrinsics and the camera-to-base extrinsics of a D435-style RGB-D sensor."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class Intrinsics:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    def scaled(self, factor: float) -> "Intrinsics":
        return Intrinsics(round(self.width * factor), round(self.height * factor), self.fx * factor,
                          self.fy * factor, self.cx * factor, self.cy * factor)

    def as_list(self) -> list[float]:
        return [self.width, self.height, self.fx, self.fy, self.cx, self.cy]

    @staticmethod
    def from_list(v) -> "Intrinsics":
        w, h, fx, fy, cx, cy = v
        return Intrinsics(int(w), int(h), float(fx), float(fy), float(cx), float(cy))


# RealSense D435 colour stream at 640x480 (≈69°x42° field of view).
D435 = Intrinsics(640, 480, 615.0, 615.0, 320.0, 240.0)


def camera_extrinsics(height: float = 0.45, forward: float = 0.20, pitch: float = 0.0) -> np.ndarray:
    """4x4 camera-to-base transform for a forward-looking camera (optical frame: z forward,
    x right, y down) mounted ``forward`` m ahead of the base centre at ``height`` m."""
    # optical -> base rotation: z_opt -> x_base, x_opt -> -y_base, y_opt -> -z_base
    r = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], float)
    if pitch:
        c, s = np.cos(pitch), np.sin(pitch)  # positive pitch tilts the camera down
        ry = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
        r = ry @ r
    t = np.eye(4)
    t[:3, :3] = r
    t[:3, 3] = [forward, 0.0, height]
    return t


DEFAULT_EXTRINSICS = camera_extrinsics()
