"""``pose``: a detection's 3-DOF pose (x, y, yaw) in the map frame from the frame's robot pose."""
from __future__ import annotations

import numpy as np

from shared.geometry import Pose2D, wrap_angle


def to_map(robot: Pose2D, centre_base: np.ndarray, yaw_base: float | None) -> tuple[np.ndarray, float | None]:
    xy = robot.transform_points(np.asarray(centre_base[:2], float)[None, :])[0]
    yaw = None if yaw_base is None else float(wrap_angle(yaw_base + robot.yaw))
    return np.array([xy[0], xy[1], float(centre_base[2])]), yaw
