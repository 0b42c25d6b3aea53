"""Planar (SE(2)) and spatial (SE(3)) pose helpers used throughout the system."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class Pose2D:
    """A planar pose: position in metres, heading ``yaw`` in radians (counter-clockwise)."""

    x: float
    y: float
    yaw: float

    def matrix(self) -> np.ndarray:
        """3x3 homogeneous transform (this frame -> parent frame)."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.array([[c, -s, self.x], [s, c, self.y], [0.0, 0.0, 1.0]])

    def matrix4(self) -> np.ndarray:
        """4x4 homogeneous transform with the pose lifted to z = 0."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        m = np.eye(4)
        m[:2, :2] = [[c, -s], [s, c]]
        m[0, 3], m[1, 3] = self.x, self.y
        return m

    @staticmethod
    def from_matrix(m: np.ndarray) -> "Pose2D":
        """From a 3x3 or 4x4 homogeneous transform (4x4: projected onto the plane)."""
        if m.shape == (4, 4):
            return Pose2D(float(m[0, 3]), float(m[1, 3]), math.atan2(m[1, 0], m[0, 0]))
        return Pose2D(float(m[0, 2]), float(m[1, 2]), math.atan2(m[1, 0], m[0, 0]))

    def compose(self, other: "Pose2D") -> "Pose2D":
        """``self ⊕ other``: ``other`` expressed in this frame, returned in the parent frame."""
        return Pose2D.from_matrix(self.matrix() @ other.matrix())

    def inverse(self) -> "Pose2D":
        return Pose2D.from_matrix(np.linalg.inv(self.matrix()))

    def between(self, other: "Pose2D") -> "Pose2D":
        """The relative pose ``self⁻¹ ⊕ other``."""
        return self.inverse().compose(other)

    def transform_points(self, xy: np.ndarray) -> np.ndarray:
        """Map Nx2 points from this frame to the parent frame."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        r = np.array([[c, -s], [s, c]])
        return np.asarray(xy, dtype=float) @ r.T + np.array([self.x, self.y])

    def as_tuple(self) -> tuple[float, float, float]:
        return (self.x, self.y, self.yaw)

    @staticmethod
    def parse(text: str) -> "Pose2D":
        """Parse ``"x,y,yaw"`` (yaw in radians)."""
        parts = [p for p in text.replace(" ", "").split(",") if p]
        if len(parts) != 3:
            raise ValueError(f"expected a pose as 'x,y,yaw', got {text!r}")
        x, y, yaw = (float(p) for p in parts)
        return Pose2D(x, y, yaw)


def compose_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise ``a ⊕ b`` of (N, 3) planar poses (x, y, yaw), yaw wrapped as :meth:`Pose2D.compose` does."""
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    return np.column_stack([a[:, 0] + c * b[:, 0] - s * b[:, 1], a[:, 1] + s * b[:, 0] + c * b[:, 1],
                            np.arctan2(np.sin(a[:, 2] + b[:, 2]), np.cos(a[:, 2] + b[:, 2]))])


def inverse_rows(p: np.ndarray) -> np.ndarray:
    """Row-wise inverse of (N, 3) planar poses."""
    c, s = np.cos(p[:, 2]), np.sin(p[:, 2])
    return np.column_stack([-c * p[:, 0] - s * p[:, 1], s * p[:, 0] - c * p[:, 1], -p[:, 2]])


def wrap_angle(a: float | np.ndarray) -> float | np.ndarray:
    """Wrap an angle (or array of angles) to (-pi, pi]."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi if isinstance(a, np.ndarray) else (a + math.pi) % (2 * math.pi) - math.pi


def yaw_to_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """(qx, qy, qz, qw) for a rotation of ``yaw`` about +z."""
    return (0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0))


def quaternion_matrix(qx: float, qy: float, qz: float, qw: float) -> np.ndarray:
    """The 3x3 rotation of a quaternion, normalised here (a zero quaternion is not refused: a caller
    that may meet one checks it first)."""
    q = np.array([qw, qx, qy, qz], float)
    w, x, y, z = q / max(float(np.linalg.norm(q)), 1e-12)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def rotation_angle_deg(m: np.ndarray) -> float:
    """The angle (degrees) of the rotation in ``m``'s top-left 3x3 (how far it turns, about any axis)."""
    r = np.asarray(m, float)[:3, :3]
    return math.degrees(math.acos(float(np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0))))


def matrix_quaternion(m: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation matrix (its top-left 3x3; the largest-component branch, unit length)."""
    r = np.asarray(m, float)[:3, :3]
    tr = np.trace(r)
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        w, x, y, z = 0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(max(1.0 + r[i, i] - r[j, j] - r[k, k], 1e-12))
        v = [0.0, 0.0, 0.0]
        v[i] = 0.25 * s
        v[j] = (r[j, i] + r[i, j]) / s
        v[k] = (r[k, i] + r[i, k]) / s
        w = (r[k, j] - r[j, k]) / s
        x, y, z = v
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return x / n, y / n, z / n, w / n


def quaternion_to_yaw(qx: float, qy: float, qz: float, qw: float) -> float:
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
