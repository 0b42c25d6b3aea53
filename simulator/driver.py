"""The route driver: drives a site's route and yields what the robot's sensors give.

The robot starts at the site's ``start_pose`` (the map frame's origin), drives to the first
waypoint and then through all of them at ``route.speed``. ``turn="in_place"`` stops at each
waypoint and turns at ``route.yaw_rate`` to face the next one; ``turn="smooth"`` steers
while driving (yaw rate bounded by ``route.yaw_rate``, slowing down for sharp turns).

Iterating a :class:`RouteDriver` yields one :class:`DriveStep` per control period
(``rate_hz``): stamp, true pose (site frame and map frame), wheel-odometry pose (odometry
frame = map frame at the start), a LIDAR scan, and every ``camera_every``-th step an RGB-D
frame with its ground truth. :func:`route_trajectory` gives the true poses alone (cheap; used
for statistics).
"""
from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import BaseModel, Field

from shared.geometry import Pose2D, wrap_angle
from shared.site import Site
from simulator.lidar import LaserScan, Lidar
from simulator.odometry import WheelOdometry
from simulator.rgbd import GroundTruth, RGBDCamera, RGBDFrame
from simulator.world import SimWorld


class DriveConfig(BaseModel):
    rate_hz: float = Field(10.0, gt=0, description="control / LIDAR / odometry rate")
    camera_every: int = Field(2, ge=1, description="an RGB-D frame every n-th step (10 Hz / 2 = 5 Hz)")
    turn: Literal["in_place", "smooth"] = "in_place"
    seed: int = 0
    max_steps: int = Field(100_000, gt=0, description="hard bound on the number of steps")
    render_color: bool = True


@dataclass
class DriveStep:
    seq: int
    stamp: float
    pose: Pose2D             # true pose, site frame (ground truth)
    pose_map: Pose2D         # true pose, map frame (ground truth)
    odom: Pose2D             # wheel-odometry pose (odometry frame = map frame at start)
    scan: LaserScan
    frame: RGBDFrame | None = None
    truth: GroundTruth | None = None
    label: str | None = None  # true scene label (ground truth)


def route_trajectory(site: Site, rate_hz: float = 10.0, turn: str = "in_place", max_steps: int = 100_000
                     ) -> list[Pose2D]:
    """True robot poses (site frame) at ``rate_hz`` along the site's route from its start pose."""
    dt = 1.0 / rate_hz
    v, w = site.route.speed, site.route.yaw_rate
    pose = site.start
    goals = [np.asarray(p, float) for p in site.route.waypoints]
    out = [pose]
    x, y, yaw = pose.x, pose.y, pose.yaw
    for g in goals:
        if len(out) >= max_steps:
            break
        while len(out) < max_steps:
            dx, dy = g[0] - x, g[1] - y
            dist = math.hypot(dx, dy)
            if dist < 1e-6:
                break
            err = float(wrap_angle(math.atan2(dy, dx) - yaw))
            if turn == "in_place":
                if abs(err) > 1e-6:
                    yaw += math.copysign(min(abs(err), w * dt), err)
                else:
                    step = min(dist, v * dt)
                    x, y = x + step * math.cos(yaw), y + step * math.sin(yaw)
            else:
                yaw += math.copysign(min(abs(err), w * dt), err)
                step = min(dist, v * dt * max(0.0, math.cos(err)) ** 2)
                x, y = x + step * math.cos(yaw), y + step * math.sin(yaw)
                if dist < v * dt and abs(err) > 0.5:  # cannot reach the waypoint by steering: snap
                    x, y = float(g[0]), float(g[1])
            out.append(Pose2D(x, y, float(wrap_angle(yaw))))
    return out


class RouteDriver:
    """Drives ``world.site.route`` with a camera, a LIDAR and wheel odometry."""

    def __init__(self, world: SimWorld, camera: RGBDCamera | None = None, lidar: Lidar | None = None,
                 odometry: WheelOdometry | None = None, config: DriveConfig | None = None):
        self.world = world
        self.config = config or DriveConfig()
        self.camera = camera or RGBDCamera()
        self.lidar = lidar or Lidar()
        self.odometry = odometry or WheelOdometry(seed=self.config.seed)
        self.trajectory = route_trajectory(world.site, self.config.rate_hz, self.config.turn, self.config.max_steps)

    def __len__(self) -> int:
        return len(self.trajectory)

    @property
    def duration(self) -> float:
        return (len(self.trajectory) - 1) / self.config.rate_hz

    def __iter__(self) -> Iterator[DriveStep]:
        cfg = self.config
        rng = np.random.default_rng(cfg.seed + 1)
        start = self.world.site.start
        prev = self.trajectory[0]
        for k, pose in enumerate(self.trajectory):
            odom = self.odometry.pose if k == 0 else self.odometry.update(prev.between(pose))
            prev = pose
            step = DriveStep(seq=k, stamp=k / cfg.rate_hz, pose=pose, pose_map=start.between(pose), odom=odom,
                             scan=self.lidar.scan(self.world, pose, rng), label=self.world.label_at((pose.x, pose.y)))
            if k % cfg.camera_every == 0:
                step.frame, step.truth = self.camera.render(self.world, pose, rng, color=cfg.render_color)
            yield step
