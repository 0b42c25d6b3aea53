"""Ground-truth object boxes of a rendered site frame, by the evaluation's rule.

An object counts when at least ``MIN_PIXELS_AT_320`` of it are visible (scaled with the
resolution) and at least half of its projected 3D box lies inside the image; visible but
heavily truncated or tiny objects become *ignore* boxes (a detection on them is neither right
nor wrong).
"""
from __future__ import annotations

import numpy as np

from shared.camera import D435, Intrinsics
from shared.geometry import Pose2D
from simulator.rgbd import RGBDCamera

MIN_PIXELS_AT_320 = 30
IGNORE_PIXELS_AT_320 = 8
Box = tuple[float, float, float, float]


def site_camera(scale: float) -> RGBDCamera:
    """The robot's D435 at ``scale`` of its 640x480 resolution."""
    return RGBDCamera(intrinsics=D435.scaled(scale))


def _box_corners(o) -> np.ndarray:
    sx, sy, sz = o.size
    x, y, yaw = o.pose
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[x + c * dx - s * dy, y + s * dx + c * dy, o.z + dz]
                     for dx in (-sx / 2, sx / 2) for dy in (-sy / 2, sy / 2) for dz in (0.0, sz)])


def _inside_fraction(corners: np.ndarray, cam_from_world: np.ndarray, intr: Intrinsics) -> float:
    p = corners @ cam_from_world[:3, :3].T + cam_from_world[:3, 3]
    if np.any(p[:, 2] < 0.05):
        return 0.0
    u = intr.fx * p[:, 0] / p[:, 2] + intr.cx
    v = intr.fy * p[:, 1] / p[:, 2] + intr.cy
    x0, y0, x1, y1 = u.min(), v.min(), u.max(), v.max()
    area = max(x1 - x0, 1e-6) * max(y1 - y0, 1e-6)
    return max(min(x1, intr.width) - max(x0, 0), 0) * max(min(y1, intr.height) - max(y0, 0), 0) / area


def ground_truth_boxes(world, camera, pose: Pose2D, ids: np.ndarray) -> tuple[list, list]:
    intr = camera.intrinsics
    px_scale = (intr.width / 320.0) ** 2
    cam_from_world = np.linalg.inv(camera.world_from_camera(pose))
    boxes, ignore = [], []
    for i in np.unique(ids[ids >= 0]):
        ys, xs = np.nonzero(ids == i)
        o = world.site.objects[int(i)]
        box = (float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1))
        if len(xs) >= MIN_PIXELS_AT_320 * px_scale and _inside_fraction(_box_corners(o), cam_from_world, intr) >= 0.5:
            boxes.append((o.cls, box))
        elif len(xs) >= IGNORE_PIXELS_AT_320 * px_scale:
            ignore.append((o.cls, box))
    return boxes, ignore
