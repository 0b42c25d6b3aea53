"""``bbox``: a gravity-aligned 3D box of a detection's points and the object's centre.

A depth camera sees only the near surface of an object, so the centroid of the points lies
in front of the object's centre. The box is therefore built in a frame whose x axis is the
bearing from the camera to the points: its near face is the points' near edge, its
across-width is measured, and its depth along the bearing is taken as at least the width
(objects here have roughly square footprints). The heading comes from a minimum-area
rectangle of the points' footprint, which never fails on flat or collinear clusters.
"""
from __future__ import annotations

import math

import cv2
import numpy as np


def center_of(points: np.ndarray) -> np.ndarray:
    """The centre estimate without the ``bbox`` stage: the per-axis median of the points."""
    return np.median(points, axis=0)


def box3d(points: np.ndarray, camera_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """``(centre, size, yaw)`` in the points' frame (z up). ``camera_xy`` is the camera's position in that frame."""
    xy = points[:, :2] - camera_xy
    bearing = math.atan2(float(np.median(xy[:, 1])), float(np.median(xy[:, 0])))
    c, s = math.cos(bearing), math.sin(bearing)
    along = xy @ np.array([c, s])
    across = xy @ np.array([-s, c])
    near = float(np.percentile(along, 5))
    a0, a1 = np.percentile(across, [3, 97])
    width = float(a1 - a0)
    seen_depth = float(np.percentile(along, 95) - near)
    depth = max(seen_depth, width)
    ca, cc = near + depth / 2, float(a0 + a1) / 2
    z0, z1 = np.percentile(points[:, 2], [2, 98])
    z0 = max(float(z0), 0.0) if z0 < 0.05 else float(z0)
    centre = np.array([camera_xy[0] + ca * c - cc * s, camera_xy[1] + ca * s + cc * c, (z0 + z1) / 2])
    # heading and footprint from a minimum-area rectangle (cv2 handles degenerate point sets)
    (_, _), (rw, rh), ang = cv2.minAreaRect(points[:, :2].astype(np.float32))
    yaw = math.radians(ang) if rw >= rh else math.radians(ang + 90.0)
    yaw = (yaw + math.pi / 2) % math.pi - math.pi / 2
    size = np.array([max(depth, 1e-3), max(width, 1e-3), max(float(z1 - z0), 1e-3)])
    return centre, size, float(yaw)
