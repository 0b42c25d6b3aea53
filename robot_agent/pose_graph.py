"""A planar pose graph (x, y, yaw) optimised with GTSAM: odometry chain + robust loop closures.

Nodes are keyframes. Consecutive keyframes are joined by the odometry's (kiss-icp's) relative
motion with a fixed, distance-scaled noise; loop closures carry the information matrix of the
scan match that verified them, in GTSAM's convention (the error of ``BetweenFactorPose2`` is
``Logmap(z⁻¹ · xᵢ⁻¹ · xⱼ)``, a perturbation on the right, in the frame of ``j``), under a
Cauchy kernel so that a false closure that got through verification is down-weighted instead
of bending the map. The graph is solved with Levenberg-Marquardt from the current estimate;
a solve that fails, produces non-finite poses or does not lower the error is refused and the
previous estimate (at first: the odometry) is kept, with a logged warning.
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np

from shared.geometry import Pose2D

log = logging.getLogger("cnlu.pose_graph")


class PoseGraphError(RuntimeError):
    """The optimiser failed; the estimate was left as it was."""


@dataclass(slots=True)
class Edge:
    i: int
    j: int
    z: Pose2D  # pose of j in the frame of i
    information: np.ndarray  # 3x3, (x, y, yaw) on the right of j
    loop: bool


def _gtsam():
    import gtsam

    return gtsam


class PoseGraph:
    """Keyframe poses and the factors between them; ``optimize`` updates ``poses`` in place."""

    def __init__(self, odom_sigma_xy: float = 0.02, odom_sigma_xy_per_m: float = 0.02,
                 odom_sigma_yaw_deg: float = 0.5, odom_sigma_yaw_per_m_deg: float = 1.0, cauchy: float = 1.0,
                 max_iterations: int = 100):
        self.poses: list[Pose2D] = []
        self.edges: list[Edge] = []
        self.sig = (odom_sigma_xy, odom_sigma_xy_per_m, math.radians(odom_sigma_yaw_deg),
                    math.radians(odom_sigma_yaw_per_m_deg))
        self.cauchy = cauchy
        self.max_iterations = max_iterations
        self.solves = 0
        self.failures = 0
        self.solve_seconds: list[float] = []  # CPU seconds (process time, gtsam may use threads) per solve
        self.last_error: tuple[float, float] | None = None  # (before, after) of the last solve

    def __len__(self) -> int:
        return len(self.poses)

    @property
    def loops(self) -> list[Edge]:
        return [e for e in self.edges if e.loop]

    def add_node(self, pose: Pose2D, odometry: Pose2D | None = None) -> int:
        """Append a keyframe at ``pose`` (current estimate); ``odometry``: its motion from the previous keyframe."""
        k = len(self.poses)
        if k > 0:
            z = odometry if odometry is not None else self.poses[-1].between(pose)
            d = math.hypot(z.x, z.y)
            sx = self.sig[0] + self.sig[1] * d
            sy = sx
            st = self.sig[2] + self.sig[3] * d + 0.05 * abs(z.yaw)
            self.edges.append(Edge(k - 1, k, z, np.diag([1 / sx**2, 1 / sy**2, 1 / st**2]), False))
            pose = self.poses[-1].compose(z)
        self.poses.append(pose)
        return k

    def add_loop(self, i: int, j: int, z: Pose2D, information: np.ndarray) -> None:
        """A verified closure: keyframe ``j`` seen at ``z`` in the frame of keyframe ``i``."""
        if not (0 <= i < len(self.poses) and 0 <= j < len(self.poses)) or i == j:
            raise ValueError(f"loop closure between unknown keyframes {i} and {j} ({len(self.poses)} known)")
        info = np.asarray(information, float)
        if info.shape != (3, 3) or not np.all(np.isfinite(info)):
            raise ValueError("loop closure information must be a finite 3x3 matrix")
        self.edges.append(Edge(i, j, z, 0.5 * (info + info.T), True))

    def _graph(self):
        gtsam = _gtsam()
        graph = gtsam.NonlinearFactorGraph()
        graph.add(gtsam.PriorFactorPose2(0, gtsam.Pose2(*self.poses[0].as_tuple()),
                                         gtsam.noiseModel.Diagonal.Sigmas(np.array([1e-4, 1e-4, 1e-5]))))
        robust = gtsam.noiseModel.mEstimator.Cauchy.Create(self.cauchy)
        for e in self.edges:
            noise = gtsam.noiseModel.Gaussian.Information(e.information)
            if e.loop:
                noise = gtsam.noiseModel.Robust.Create(robust, noise)
            graph.add(gtsam.BetweenFactorPose2(e.i, e.j, gtsam.Pose2(*e.z.as_tuple()), noise))
        values = gtsam.Values()
        for k, p in enumerate(self.poses):
            values.insert(k, gtsam.Pose2(*p.as_tuple()))
        return graph, values

    def optimize(self) -> bool:
        """Solve; True when the estimate was updated. On failure the poses stay as they were."""
        if len(self.poses) < 2 or not any(e.loop for e in self.edges):
            return False
        gtsam = _gtsam()
        t0 = time.process_time()
        graph, values = self._graph()
        before = graph.error(values)
        try:
            params = gtsam.LevenbergMarquardtParams()
            params.setMaxIterations(self.max_iterations)
            params.setRelativeErrorTol(1e-6)
            result = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
            after = graph.error(result)
            poses = [result.atPose2(k) for k in range(len(self.poses))]
            new = [Pose2D(p.x(), p.y(), p.theta()) for p in poses]
        except RuntimeError as e:  # gtsam's IndeterminantLinearSystemException & co
            return self._refuse(f"optimiser failed: {e}", t0)
        if not math.isfinite(after) or not all(math.isfinite(p.x + p.y + p.yaw) for p in new):
            return self._refuse("optimiser produced non-finite poses", t0)
        if after > before * (1 + 1e-9):
            return self._refuse(f"optimiser did not converge (error {before:.3g} -> {after:.3g})", t0)
        self.poses = new
        self.solves += 1
        self.last_error = (before, after)
        self.solve_seconds.append(time.process_time() - t0)
        return True

    def _refuse(self, why: str, t0: float) -> bool:
        self.failures += 1
        self.solve_seconds.append(time.process_time() - t0)
        log.warning("pose graph: %s; keeping the previous estimate (odometry where never solved)", why)
        return False

    def loop_weights(self) -> list[float]:
        """Cauchy weight of every loop edge at the current estimate (near 1: consistent, near 0: rejected)."""
        out = []
        for e in self.loops:
            r = self.poses[e.i].compose(e.z).between(self.poses[e.j])
            v = np.array([r.x, r.y, math.remainder(r.yaw, 2 * math.pi)])
            m2 = float(v @ e.information @ v)
            out.append(1.0 / (1.0 + m2 / self.cauchy**2))
        return out
