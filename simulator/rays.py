"""Ray bundles for the camera and the LIDAR.

Camera rays go through pixel centres with the convention of ``Intrinsics``: pixel column
``u`` (0-based) looks along ``((u - cx) / fx, (v - cy) / fy, 1)`` in the optical frame, the
same convention as ``open3d.geometry.PointCloud.create_from_depth_image``. The direction is
*not* normalised: its optical-z component is 1, so a hit distance is the z-depth.
(``RaycastingScene.create_rays_pinhole`` gives the same rays when passed cx + 0.5, cy + 0.5.)
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from shared.camera import Intrinsics
from simulator.kernels import transform_rays


@lru_cache(maxsize=16)
def optical_directions(intr: Intrinsics) -> np.ndarray:
    """(H*W, 3) ray directions in the optical frame, row-major over the image, z = 1."""
    u, v = np.meshgrid(np.arange(intr.width, dtype=np.float64), np.arange(intr.height, dtype=np.float64))
    d = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], -1).reshape(-1, 3)
    d = d.astype(np.float32)
    d.setflags(write=False)
    return d


def camera_rays(intr: Intrinsics, world_from_camera: np.ndarray) -> np.ndarray:
    """(H*W, 6) float32 rays [origin, direction] in the world frame."""

    d = optical_directions(intr)
    rays = np.empty((len(d), 6), np.float32)
    # one compiled pass (a BLAS matmul is multi-threaded and slower on a busy machine; filling
    # origins and directions as numpy slices costs 4 ms a 640x480 frame)
    m = np.asarray(world_from_camera, np.float32)
    transform_rays(d, np.ascontiguousarray(m[:3, :3]), np.ascontiguousarray(m[:3, 3]), rays)
    return rays


@lru_cache(maxsize=8)
def lidar_directions(beams: int, angle_min: float, angle_increment: float) -> np.ndarray:
    a = angle_min + angle_increment * np.arange(beams)
    return np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], -1)


def lidar_rays(x: float, y: float, yaw: float, height: float, beams: int, angle_min: float,
               angle_increment: float) -> np.ndarray:
    """(beams, 6) float32 horizontal unit rays from a sensor at (x, y, height) facing ``yaw``."""
    d = lidar_directions(beams, angle_min, angle_increment)
    c, s = np.cos(yaw), np.sin(yaw)
    dw = np.column_stack([c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1], d[:, 2]])
    o = np.broadcast_to(np.array([x, y, height]), dw.shape)
    return np.concatenate([o, dw], axis=1).astype(np.float32)
