"""Planar localisation: kiss-icp on 2D laser scans, seeded with wheel odometry.

Each scan is turned into points in the robot's base frame (no-return readings dropped),
lifted to z = 0 and registered by kiss-icp against its local voxel map. Before every frame
the odometry increment ``inv(odom[k-1]) @ odom[k]`` replaces kiss-icp's constant-velocity
prediction (``last_delta``), which is what keeps ICP from sliding along corridors on real
logs. Deskewing is off (scans are instantaneous), ``max_range`` is the sensor's, the voxel
size is explicit and the correspondence threshold fixed: kiss-icp's adaptive threshold
scales with ``max_range`` and grows to metres on real lasers. Poses are kept planar
(x, y, yaw): after each frame kiss-icp's 6-DoF pose is projected back onto the plane.

The map frame is the site frame: the first scan is taken at ``start_pose``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from robot_agent.localization.loop_closure import LoopCloser, LoopConfig
from shared.geometry import Pose2D, wrap_angle


class LocalizerConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    max_range: float = Field(30.0, gt=0, description="sensor's maximum range (m); readings at or beyond are no-returns")
    min_range: float = Field(0.05, ge=0, description="readings closer than this are dropped (m)")
    voxel_size: float = Field(0.1, gt=0, description="kiss-icp map voxel (m)")
    fixed_threshold: float | None = Field(0.3, gt=0, description="ICP kernel/correspondence scale (m); None = kiss-icp adaptive")
    max_points_per_voxel: int = Field(20, ge=1)
    max_num_iterations: int = Field(100, ge=1)
    convergence: float = Field(1e-4, gt=0, description="kiss-icp's ICP stops when its step is below this (m and rad, "
                               "norm of the 6-vector)")
    threads: int = Field(1, ge=0, description="kiss-icp threads (0 = all cores)")
    recheck_translation: float = Field(0.15, gt=0, description="a correction larger than this (m) triggers a multi-start re-check")
    recheck_rotation_deg: float = Field(3.0, gt=0, description="... or larger than this (deg)")
    recheck_yaw_offsets_deg: list[float] = Field([-25, -20, -15, -10, -5, 5, 10, 15, 20, 25],
                                                 description="yaw offsets of the extra ICP starts around the odometry prediction")
    inlier_distance: float = Field(0.1, gt=0, description="a registered point within this of the map counts as an inlier (m)")
    kernel: float | None = Field(None, gt=0, description="kiss-icp's robust kernel parameter (it weighs a residual r by "
                                 "k²/(k + r²)², so k acts like a squared scale); None = the threshold")
    register_raw: bool = Field(False, description="register the scan's points as they are instead of kiss-icp's "
                               "1.5-voxel subsample (planar scans are small; the subsample biases the estimate)")
    register_cell: float = Field(0.0, ge=0, description="register at most one point (the first in beam order) per "
                                 "square cell this wide (m; 0 = every point): beams closer together than the map's "
                                 "resolution add ICP cost but no constraint")
    register_cell_finer_than_deg: float = Field(0.0, ge=0, description="register_cell only for lasers whose beams are "
                                                "closer together than this (deg; 0 = every laser): a per-sensor "
                                                "rule, the 0.5° lasers' near beams share cells, 1° ones' hardly")
    densify_step: float = Field(0.0, ge=0, description="map side: fill the gaps between neighbouring beams on one "
                                "surface with points this far apart (m; 0 = off), so that point-to-point ICP sees "
                                "lines rather than sparse samples (sparse far walls bias it against the motion)")
    densify_max_gap: float = Field(0.5, gt=0, description="neighbouring beam end points further apart than this (m) "
                                   "are not joined (a depth edge)")
    odometry_weight: float = Field(1.0, ge=0, le=1, description="motion prior: this share of the odometry increment, "
                                   "the rest kiss-icp's constant-velocity prediction (1 = odometry only)")
    register_margin: float = Field(1.0, ge=0, description="register only points closer than max_range minus this (m), "
                                   "but map them all: the map then always reaches beyond what is registered, so new "
                                   "points at the range limit cannot pull the estimate back towards the map's edge")
    loops: LoopConfig | None = Field(None, description="loop closure and a pose graph behind kiss-icp (None = off: "
                                     "odometry only); see robot_agent.localization.loop_closure")


# The simulator's LIDAR (25 m, 1 cm noise) with wheel odometry: a tight kernel on the raw
# points and a densified map (see the fields); ATE ≈ 5 mm on the site routes.
SIM_CONFIG = LocalizerConfig(max_range=25.0, voxel_size=0.1, fixed_threshold=0.05, kernel=0.0009, register_raw=True,
                             densify_step=0.02)
# ... with loop closure behind it, for the agent online (AgentConfig(localizer=SIM_LOOPS_CONFIG)); not the
# default: in the simulator kiss-icp alone is at 7 mm ATE and the graph only pays off with noisier odometry
# (docs/results.md, "Loop closure and the pose graph").
SIM_LOOPS_CONFIG = SIM_CONFIG.model_copy(update={"loops": LoopConfig()})


def scan_points(ranges: np.ndarray, angle_min: float, angle_increment: float, max_range: float,
                min_range: float = 0.0, mount: Pose2D | None = None) -> np.ndarray:
    """Nx3 points (z = 0) in the base frame of the valid readings of a planar scan."""
    r = np.asarray(ranges, dtype=np.float64)
    ang = angle_min + angle_increment * np.arange(len(r))
    ok = np.isfinite(r) & (r > max(min_range, 0.0)) & (r < max_range)
    r, ang = r[ok], ang[ok]
    if mount is not None:
        ang = ang + mount.yaw
    pts = np.zeros((len(r), 3))
    pts[:, 0] = r * np.cos(ang)
    pts[:, 1] = r * np.sin(ang)
    if mount is not None:
        pts[:, 0] += mount.x
        pts[:, 1] += mount.y
    return pts


def densify(pts: np.ndarray, step: float, max_gap: float) -> np.ndarray:
    """The scan's points (in beam order) plus points every ``step`` on the segments joining
    neighbouring beams closer than ``max_gap``: the scan as polylines."""
    if len(pts) < 2:
        return pts
    a, b = pts[:-1], pts[1:]
    gap = np.linalg.norm(b[:, :2] - a[:, :2], axis=1)
    ok = (gap < max_gap) & (gap > step)
    n = np.ceil(gap[ok] / step).astype(int)
    if n.sum() == 0:
        return pts
    seg = np.repeat(np.arange(ok.sum()), n)
    start = np.concatenate([[0], np.cumsum(n)[:-1]])
    frac = (np.arange(n.sum()) - np.repeat(start, n)) / np.repeat(n, n)
    aa, bb = a[ok][seg], b[ok][seg]
    fill = aa + (bb - aa) * frac[:, None]
    return np.concatenate([pts, fill[frac > 0]])


def one_per_cell(pts: np.ndarray, cell: float) -> np.ndarray:
    """The first of ``pts`` (in their order) in each ``cell``-wide square of the plane."""
    if len(pts) < 2:
        return pts
    _, first = np.unique(np.floor(pts[:, :2] / cell).astype(np.int64), axis=0, return_index=True)
    return pts[np.sort(first)]


def planar(m: np.ndarray) -> np.ndarray:
    """The 4x4 transform projected onto the plane (z, roll, pitch dropped)."""
    return Pose2D.from_matrix(m).matrix4()


@dataclass(slots=True)
class Step:
    pose: Pose2D  # estimate, map frame
    correction: Pose2D  # ICP's change relative to the odometry prediction
    points: int
    prior_correction: Pose2D | None = None  # ... relative to the motion prior it started from (see odometry_weight)
    odometry_pose: Pose2D | None = None  # kiss-icp's own estimate before loop-closure correction (= pose without loops)
    keyframe: bool = False  # the scan became a loop-closure keyframe


class PlanarLocalizer:
    """kiss-icp on planar scans with an odometry prior; poses in the map (= site) frame."""

    def __init__(self, config: LocalizerConfig | None = None, start_pose: Pose2D | None = None):
        from kiss_icp.config import KISSConfig
        from kiss_icp.kiss_icp import KissICP

        self.config = cfg = config or LocalizerConfig()
        kc = KISSConfig()
        kc.data.deskew = False
        kc.data.max_range = cfg.max_range
        kc.data.min_range = cfg.min_range
        kc.mapping.voxel_size = cfg.voxel_size
        kc.mapping.max_points_per_voxel = cfg.max_points_per_voxel
        kc.registration.max_num_iterations = cfg.max_num_iterations
        kc.registration.convergence_criterion = cfg.convergence
        kc.registration.max_num_threads = cfg.threads
        kc.adaptive_threshold.fixed_threshold = cfg.fixed_threshold
        self._icp = KissICP(kc)
        self.start_pose = start_pose = start_pose if start_pose is not None else Pose2D(0.0, 0.0, 0.0)
        self._start = start_pose.matrix4()
        self._last_odom: np.ndarray | None = None
        self.frames = 0
        self.rechecks = 0
        self.loops: LoopCloser | None = LoopCloser(cfg.loops) if cfg.loops is not None else None

    @property
    def odometry_pose(self) -> Pose2D:
        """Latest kiss-icp estimate in the map frame (no loop-closure correction)."""
        return Pose2D.from_matrix(self._start @ self._icp.last_pose)

    @property
    def pose(self) -> Pose2D:
        """Latest estimate in the map frame (corrected by the pose graph when loop closure is on)."""
        p = self.odometry_pose
        return self.loops.corrected(p) if self.loops is not None else p

    def update(self, ranges: np.ndarray, angle_min: float, angle_increment: float, odom: Pose2D,
               mount: Pose2D | None = None) -> Step:
        """Register one scan taken at wheel-odometry pose ``odom``; return the new estimate."""
        cfg = self.config
        odom_m = odom.matrix4()
        delta = np.eye(4) if self._last_odom is None else np.linalg.inv(self._last_odom) @ odom_m
        self._last_odom = odom_m
        pts = scan_points(ranges, angle_min, angle_increment, cfg.max_range, cfg.min_range, mount)
        before = self._icp.last_pose.copy()
        by_odometry = planar(before @ delta)
        prior = self._prior(delta)
        predicted = by_odometry if prior is delta else planar(before @ prior)
        # odometry that disagrees with the last estimated motion is suspect (slip, glitch)
        surprise = Pose2D.from_matrix(np.linalg.inv(self._icp.last_delta) @ delta)
        suspect = self._exceeds(surprise, 2.0)
        cell = cfg.register_cell if (cfg.register_cell_finer_than_deg <= 0 or abs(math.degrees(angle_increment))
                                     < cfg.register_cell_finer_than_deg) else 0.0
        if len(pts) < 3:  # nothing to register: dead-reckon
            new_pose = predicted
        else:
            new_pose = self._register(pts, predicted, suspect, cell)
        icp = self._icp
        icp.last_delta = np.linalg.inv(before) @ new_pose
        icp.last_pose = new_pose
        self.frames += 1
        corr = Pose2D.from_matrix(np.linalg.inv(by_odometry) @ new_pose)
        raw = self.odometry_pose
        kf = self.loops.add(self.frames - 1, raw, pts) if self.loops is not None and len(pts) >= 3 else False
        return Step(self.pose, corr, len(pts), Pose2D.from_matrix(np.linalg.inv(predicted) @ new_pose), raw, kf)

    def _prior(self, odom_delta: np.ndarray) -> np.ndarray:
        """The motion prior: the odometry increment, blended (per x, y, yaw) with the last estimated motion."""
        w = self.config.odometry_weight
        if w >= 1.0 or self.frames < 2:
            return odom_delta
        o, v = Pose2D.from_matrix(odom_delta), Pose2D.from_matrix(self._icp.last_delta)
        return Pose2D(w * o.x + (1 - w) * v.x, w * o.y + (1 - w) * v.y,
                      w * o.yaw + (1 - w) * wrap_angle(v.yaw)).matrix4()

    def _exceeds(self, d: Pose2D, scale: float = 1.0) -> bool:
        cfg = self.config
        return (math.hypot(d.x, d.y) > scale * cfg.recheck_translation
                or abs(math.degrees(wrap_angle(d.yaw))) > scale * cfg.recheck_rotation_deg)

    def _register(self, pts: np.ndarray, predicted: np.ndarray, suspect: bool = False, cell: float = 0.0) -> np.ndarray:
        """kiss-icp's register step (voxelise, align to the local map, update the map), seeded
        with the odometry prediction. When the result moves far from the prediction, the
        odometry was probably wrong (wheel slip, a glitch): ICP is re-started from several
        headings around the prediction and the start whose result fits the map best wins. The
        same happens when the odometry step itself disagrees with the last estimated motion."""
        icp, cfg = self._icp, self.config
        if cfg.densify_step > 0:
            frame_down = densify(pts, cfg.densify_step, cfg.densify_max_gap)
        else:
            frame_down = icp.voxelize(pts)[1]
        near = np.einsum("ij,ij->i", pts[:, :2], pts[:, :2]) < max(cfg.max_range - cfg.register_margin, 0.0) ** 2
        reg = pts[near] if near.sum() >= 3 else pts
        source = reg if cfg.register_raw else icp.voxelize(reg)[0]
        if cell > 0:
            source = one_per_cell(source, cell)
        if icp.local_map.empty():
            new_pose = predicted
        else:
            sigma = icp.adaptive_threshold.get_threshold()

            def align(guess: np.ndarray) -> np.ndarray:
                return planar(icp.registration.align_points_to_map(
                    points=source, voxel_map=icp.local_map, initial_guess=guess,
                    max_correspondance_distance=3 * sigma, kernel=self.config.kernel or sigma))

            new_pose = align(predicted)
            dev = Pose2D.from_matrix(np.linalg.inv(predicted) @ new_pose)
            if suspect or self._exceeds(dev):
                new_pose = self._multi_start(source, predicted, new_pose, align)
            icp.adaptive_threshold.update_model_deviation(np.linalg.inv(predicted) @ new_pose)
        icp.local_map.update(frame_down, new_pose)
        return new_pose

    def _multi_start(self, source: np.ndarray, predicted: np.ndarray, first: np.ndarray, align) -> np.ndarray:
        from scipy.spatial import cKDTree

        self.rechecks += 1
        tree = cKDTree(self._icp.local_map.point_cloud()[:, :2])
        src = source[:, :2]

        def fit(pose: np.ndarray) -> float:
            p = Pose2D.from_matrix(pose).transform_points(src)
            d, _ = tree.query(p, distance_upper_bound=self.config.inlier_distance)
            return float(np.mean(np.isfinite(d)))

        best, best_fit = first, fit(first)
        for off in self.config.recheck_yaw_offsets_deg:
            guess = predicted @ Pose2D(0.0, 0.0, math.radians(off)).matrix4()
            cand = align(guess)
            f = fit(cand)
            if f > best_fit + 0.02:
                best, best_fit = cand, f
        return best


def is_large(correction: Pose2D, max_translation: float = 0.5, max_rotation_deg: float = 10.0) -> bool:
    """Whether an ICP correction relative to odometry exceeds the given bounds."""
    return (math.hypot(correction.x, correction.y) > max_translation
            or abs(math.degrees(wrap_angle(correction.yaw))) > max_rotation_deg)


def absolute_trajectory_error(estimate: np.ndarray, truth: np.ndarray) -> float:
    """RMS position error (m) between Nx2+ estimated and true positions, same frame, no alignment."""
    e, t = np.asarray(estimate, float)[:, :2], np.asarray(truth, float)[:, :2]
    if e.shape != t.shape or len(e) == 0:
        raise ValueError(f"trajectories differ in shape: {e.shape} vs {t.shape}")
    return float(np.sqrt(np.mean(np.sum((e - t) ** 2, axis=1))))
