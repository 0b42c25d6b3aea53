"""Wheel odometry with realistic drift.

Each step the true motion in the robot frame (forward distance ``d``, sideways slip, turn
``dθ``) is corrupted the way wheel encoders are:

- a systematic error fixed per robot (drawn once from the seed): a scale error on distance
  (wheel radius) and a yaw bias per metre driven (wheel-base / unequal wheels), so the
  estimate bends slowly;
- random error whose *variance* grows with the motion, ``σ_d² = k_dd |d| + k_dθ |dθ|`` and
  ``σ_θ² = k_θθ |dθ| + k_θd |d|``, so the accumulated error's variance grows linearly with
  distance and rotation, independent of the step rate.

The odometry pose starts at the identity (the odometry frame is the robot's start pose) and
is deterministic for a given seed and motion sequence.
"""
from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, Field

from shared.geometry import Pose2D, wrap_angle


class OdometryConfig(BaseModel):
    k_dd: float = Field(2e-4, ge=0, description="distance variance per metre (m²/m)")
    k_dtheta: float = Field(1e-5, ge=0, description="distance variance per radian turned (m²/rad)")
    k_thetatheta: float = Field(4e-4, ge=0, description="heading variance per radian turned (rad²/rad)")
    k_thetad: float = Field(5e-5, ge=0, description="heading variance per metre (rad²/m)")
    k_slip: float = Field(2e-5, ge=0, description="sideways slip variance per metre (m²/m)")
    scale_std: float = Field(0.005, ge=0, description="std of the fixed distance scale error")
    yaw_bias_std: float = Field(0.003, ge=0, description="std of the fixed yaw bias (rad per metre)")


class WheelOdometry:
    def __init__(self, seed: int = 0, config: OdometryConfig | None = None):
        self.config = config or OdometryConfig()
        self.rng = np.random.default_rng(seed)
        c = self.config
        self.scale = 1.0 + float(self.rng.normal(0, c.scale_std))
        self.yaw_bias = float(self.rng.normal(0, c.yaw_bias_std))
        self.pose = Pose2D(0.0, 0.0, 0.0)
        self.distance = 0.0

    def measure(self, delta: Pose2D) -> Pose2D:
        """The odometry's (noisy) reading of a true relative motion ``delta`` (robot frame)."""
        c, rng = self.config, self.rng
        d = math.hypot(delta.x, delta.y) * (1.0 if delta.x >= 0 else -1.0)
        th = delta.yaw
        ad, at = abs(d), abs(th)
        d_m = d * self.scale + rng.normal(0, math.sqrt(c.k_dd * ad + c.k_dtheta * at))
        slip = rng.normal(0, math.sqrt(c.k_slip * ad))
        th_m = th + self.yaw_bias * ad + rng.normal(0, math.sqrt(c.k_thetatheta * at + c.k_thetad * ad))
        # motion along the chord of the arc: half the turn before moving, half after
        h = th_m / 2.0
        return Pose2D(d_m * math.cos(h) - slip * math.sin(h), d_m * math.sin(h) + slip * math.cos(h),
                      float(wrap_angle(th_m)))

    def update(self, delta: Pose2D) -> Pose2D:
        """Integrate one true relative motion; returns the new odometry pose."""
        self.pose = self.pose.compose(self.measure(delta))
        self.distance += math.hypot(delta.x, delta.y)
        return self.pose
