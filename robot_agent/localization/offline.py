"""Offline localisation of a recorded laser log: poses, TUM output, a scan map, consistency figures.

Used by ``robot-agent localize`` / ``robot-agent map`` and by the localisation benchmark.
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from robot_agent.localization.carmen import LaserRecord, read_scans
from robot_agent.localization.loop_closure import LoopCloser, LoopConfig
from robot_agent.localization.odometry import LocalizerConfig, PlanarLocalizer, is_large, scan_points
from shared.geometry import Pose2D, yaw_to_quaternion

# CARMEN logs (SICK LMS): no-return readings are written as ~81.9 m; real returns stay well below 50 m.
# Correspondences up to 0.9 m (3 x 0.3) absorb odometry errors; the kernel (k acts as a squared
# scale, ~10 cm) and the raw scan points keep the estimate from sliding (maps 14-18 % sharper by
# occupied cells than with kernel = threshold on kiss-icp's subsample; no more large corrections).
# The motion prior is half odometry, half the last estimated motion: both logs' odometry jumps
# (MIT CSAIL: heading increments of 30-50° where the scans turned 15-20°, steps with no odometry
# while the robot moved), and the blend made both maps sharper than odometry alone (occupied 5 cm
# cells, fewer = sharper; Intel 98 335 -> 87 575, MIT 59 758 -> 51 886; weight 0.3: 114 999 / 48 119,
# 0.7 on MIT: 52 407, constant velocity alone on MIT: 58 164).
# A laser with beams finer than 1° (MIT CSAIL's 361 over 180°) registers one point per 5 cm cell: its beams
# nearby land closer together than that and add ICP cost, not constraints. MIT CSAIL on a quiet machine, one process
# (bench_loops.py cost): 2.09-2.10 ms/scan against 2.64-3.55 with 2 cm cells and 3.99 with none; 48 945 occupied
# 5 cm cells against 47 993 (2 cm) and 51 009 (none), within the count's noise (4 cm cells: 52 719). A simulated
# CARMEN drive with a 0.5° laser (bench_loops.py sim --waypoints 7 --noise 3 --lidar 361,180,50 --carmen DIR):
# relation error 0.0338 / 0.0459 m (seeds 0, 1) against 0.0304 / 0.0429 with 2 cm cells. On Intel's 1° beams
# 2 cm cells made the map 1.5-3.7 % less sharp, so 1° lasers register every beam.
CARMEN_CONFIG = LocalizerConfig(max_range=50.0, voxel_size=0.2, fixed_threshold=0.3, kernel=0.01, register_raw=True,
                                odometry_weight=0.5, register_cell=0.05, register_cell_finer_than_deg=0.75)
# ... with loop closure and the pose graph behind it (robot_agent.localization.loop_closure), iSAM2 to the end: on the
# Intel and MIT logs it gave sharper maps than batch Levenberg-Marquardt (occupied 5 cm cells 54 075 vs
# 54 702 and 51 038 vs 51 120) at a fifth of the solve time (docs/results.md)
# The real logs keep issue 16's check (min score 0.45, distinct-peak limit 0.92, 60 % inliers to the nearest
# submap point, no corridor rule): the check of issue 31 (LoopConfig's defaults) accepted 1295 of Intel's 2098
# candidates against 932 and, judged against the final trajectory, missed 14 % of the loops against 37 %, but
# the map came out less sharp (55 849 occupied 5 cm cells against 54 431; on MIT CSAIL a little sharper,
# 50 500 against 51 035, with 181 closures against 104), and no relation file is here to decide.
CARMEN_LOOPS_CONFIG = CARMEN_CONFIG.model_copy(update={"loops": LoopConfig(
    final_solver="isam2", min_score=0.45, max_peak_ratio=0.92, min_inliers=0.6, inliers_to_lines=False, corridor=False,
    window_growth=0.0, window_growth_yaw_deg=0.0)})

log = logging.getLogger("cnlu.offline")


def has_odometry(scans: list[LaserRecord]) -> bool:
    """Whether the scans' odometry moves at all (a log without odometry repeats one pose, usually zeros)."""
    o = np.array([s.odom.as_tuple() for s in scans])
    return len(o) < 2 or bool(np.ptp(o, axis=0).max() > 1e-9)


@dataclass
class LogResult:
    scans: list[LaserRecord]
    poses: list[Pose2D]
    corrections: list[Pose2D]
    seconds: float
    config: LocalizerConfig
    large: int = field(default=0)  # corrections > 0.5 m / 10° relative to the log's odometry
    prior_corrections: list[Pose2D] = field(default_factory=list)
    large_vs_prior: int = field(default=0)  # ... relative to the motion prior (odometry blended with the last motion)
    odometry_poses: list[Pose2D] = field(default_factory=list)  # kiss-icp's poses before loop-closure correction
    loops: LoopCloser | None = None  # the loop closer (keyframes, closures, graph) when loop closure was on
    step_seconds: list[float] = field(default_factory=list)  # per scan, CPU: odometry + graph upkeep (+ search, solves)

    @property
    def ms_per_scan(self) -> float:
        return 1000.0 * self.seconds / max(1, len(self.scans))

    @property
    def median_ms_per_scan(self) -> float:
        return 1000.0 * float(np.median(self.step_seconds)) if self.step_seconds else float("nan")


def localize_scans(scans: list[LaserRecord], config: LocalizerConfig = CARMEN_CONFIG,
                   start_pose: Pose2D | None = None, progress=None) -> LogResult:
    """Run the localiser over the scans; the map frame starts at the first scan's odometry
    pose unless ``start_pose`` is given."""
    if not scans:
        raise ValueError("no scans to localise")
    if config.odometry_weight > 0 and not has_odometry(scans):
        log.warning("the log has no odometry (every scan's odometry pose is %s): localising from the scans alone, "
                    "with a constant-velocity motion prior", scans[0].odom)
        config = config.model_copy(update={"odometry_weight": 0.0})
    start = start_pose if start_pose is not None else scans[0].odom
    loc = PlanarLocalizer(config, start)
    poses, corr, prior, raw, times = [], [], [], [], []
    t0 = time.perf_counter()
    for i, s in enumerate(scans):
        ts = time.thread_time()  # CPU time: wall-clock per scan is meaningless on a shared machine
        step = loc.update(s.ranges, s.angle_min, s.angle_increment, s.odom, Pose2D(0.0, 0.0, s.mount_yaw))
        times.append(time.thread_time() - ts)
        poses.append(step.pose)
        raw.append(step.odometry_pose)
        corr.append(step.correction)
        prior.append(step.prior_correction)
        if progress is not None:
            progress(i)
    if loc.loops is not None:  # second search pass on the corrected trajectory, then every scan follows its keyframe
        loc.loops.finish()
        poses = loc.loops.trajectory(list(enumerate(raw)))
    dt = time.perf_counter() - t0
    res = LogResult(scans, poses, corr, dt, config, prior_corrections=prior, odometry_poses=raw, loops=loc.loops,
                    step_seconds=times)
    res.large = sum(is_large(c) for c in corr[1:])
    res.large_vs_prior = sum(is_large(c) for c in prior[1:])
    return res


def localize_log(path: str | Path, config: LocalizerConfig = CARMEN_LOOPS_CONFIG, progress=None) -> LogResult:
    return localize_scans(read_scans(path), config, progress=progress)


def tum_lines(result: LogResult) -> list[str]:
    """``timestamp x y z qx qy qz qw``; the timestamp is the scan's ipc_timestamp as written in the log."""
    out = []
    for s, p in zip(result.scans, result.poses):
        qx, qy, qz, qw = yaw_to_quaternion(p.yaw)
        out.append(f"{s.stamp_text} {p.x:.6f} {p.y:.6f} 0.000000 {qx:.9f} {qy:.9f} {qz:.9f} {qw:.9f}")
    return out


def world_points(result: LogResult, every: int = 1, max_range: float | None = None) -> np.ndarray:
    """Nx2 scan points drawn at the estimated poses."""
    mr = max_range or result.config.max_range
    chunks = []
    for s, p in list(zip(result.scans, result.poses))[::every]:
        pts = scan_points(s.ranges, s.angle_min, s.angle_increment, mr, result.config.min_range,
                          Pose2D(0.0, 0.0, s.mount_yaw))
        chunks.append(p.transform_points(pts[:, :2]))
    return np.concatenate(chunks) if chunks else np.zeros((0, 2))


def occupied_cells(points: np.ndarray, cell: float = 0.05) -> int:
    """How many ``cell``-sized grid cells the points fall in: a sharper map covers fewer."""
    if len(points) == 0:
        return 0
    ij = np.floor(points / cell).astype(np.int64)
    return len(np.unique(ij, axis=0))


def log_summary(result: LogResult) -> dict:
    """Scans, timings, map sharpness and (with loop closure) closures found / accepted / rejected."""
    out = {"scans": len(result.scans), "seconds": round(result.seconds, 2), "ms_per_scan": round(result.ms_per_scan, 2),
           "median_ms_per_scan": round(result.median_ms_per_scan, 2), "large_corrections": result.large,
           "occupied_5cm_cells": occupied_cells(world_points(result))}
    if result.loops is not None:
        out["occupied_5cm_cells_before_loops"] = occupied_cells(world_points(before_loops(result)))
        out["loops"] = result.loops.summary()
    return out


def closure_segments(result: LogResult, poses: list[Pose2D] | None = None) -> list[tuple[Pose2D, Pose2D]]:
    """The accepted loop closures as (earlier, later) keyframe positions on ``poses`` (default: the result's)."""
    if result.loops is None:
        return []
    poses = poses if poses is not None else result.poses
    kf = result.loops.keyframes
    return [(poses[kf[c.i].index], poses[kf[c.j].index]) for c in result.loops.closures if c.accepted]


def render_map(result: LogResult, out: str | Path, resolution: float = 0.05, title: str = "",
               closures: list[tuple[Pose2D, Pose2D]] | None = None) -> Path:
    """Draw every scan at its estimated pose (log-density occupancy image) plus the trajectory, to PNG;
    ``closures``: pairs of positions to join (blue), e.g. :func:`closure_segments`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pts = world_points(result)
    traj = np.array([[p.x, p.y] for p in result.poses])
    lo = np.minimum(pts.min(0), traj.min(0)) - 1.0
    hi = np.maximum(pts.max(0), traj.max(0)) + 1.0
    nx, ny = np.ceil((hi - lo) / resolution).astype(int)
    ij = np.floor((pts - lo) / resolution).astype(int)
    grid = np.zeros((ny, nx))
    np.add.at(grid, (ij[:, 1], ij[:, 0]), 1.0)
    img = np.log1p(grid)
    fig_w = min(20.0, max(6.0, nx / 150))
    fig, ax = plt.subplots(figsize=(fig_w, fig_w * ny / nx + 0.6), dpi=150)
    ax.imshow(img, origin="lower", cmap="gray_r", extent=(lo[0], hi[0], lo[1], hi[1]),
              vmax=np.percentile(img[img > 0], 99) if np.any(img > 0) else 1, interpolation="nearest")
    ax.plot(traj[:, 0], traj[:, 1], "-", color="tab:red", lw=0.4, alpha=0.6)
    if closures:
        for a, b in closures:
            ax.plot([a.x, b.x], [a.y, b.y], "-", color="tab:blue", lw=0.5, alpha=0.7)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title or f"{len(result.scans)} scans, {result.large} large corrections, "
                          f"{result.ms_per_scan:.2f} ms/scan")
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out


def odometry_result(scans: list[LaserRecord], config: LocalizerConfig = CARMEN_CONFIG) -> LogResult:
    """Dead reckoning only (for comparison maps)."""
    start = scans[0].odom
    poses = [start.compose(start.between(s.odom)) for s in scans]
    return LogResult(scans, poses, [Pose2D(0, 0, 0)] * len(scans), 0.0, config)


def before_loops(result: LogResult) -> LogResult:
    """The same run at kiss-icp's poses, before loop-closure correction (for before/after maps)."""
    return LogResult(result.scans, list(result.odometry_poses or result.poses), result.corrections, result.seconds,
                     result.config, result.large, result.prior_corrections, result.large_vs_prior)


def segment_stats(result: LogResult) -> dict[str, float]:
    """Median / max translation and rotation of the corrections relative to odometry."""
    c = result.corrections[1:]
    t = np.array([math.hypot(x.x, x.y) for x in c])
    r = np.degrees(np.abs(np.array([x.yaw for x in c])))
    return {"median_m": float(np.median(t)), "max_m": float(t.max()), "median_deg": float(np.median(r)),
            "max_deg": float(r.max())}


def match_scans(prev: LaserRecord, cur: LaserRecord, init: Pose2D, max_range: float = 50.0,
                yaw_offsets_deg=range(-30, 31, 3), iterations: int = 40) -> tuple[Pose2D, float]:
    """Independent check of one step: 2D point-to-point ICP of ``cur`` against ``prev`` alone,
    multi-start over headings around ``init``; returns (relative pose, inlier share at 10 cm)."""
    from scipy.spatial import cKDTree

    a = scan_points(prev.ranges, prev.angle_min, prev.angle_increment, max_range, 0.05, Pose2D(0, 0, prev.mount_yaw))[:, :2]
    b = scan_points(cur.ranges, cur.angle_min, cur.angle_increment, max_range, 0.05, Pose2D(0, 0, cur.mount_yaw))[:, :2]
    if len(a) < 10 or len(b) < 10:
        return init, 0.0
    tree = cKDTree(a)
    best = (init, -1.0)
    for off in yaw_offsets_deg:
        t = Pose2D(init.x, init.y, init.yaw + math.radians(off))
        for _ in range(iterations):
            p = t.transform_points(b)
            d, j = tree.query(p)
            m = d < 0.5
            if m.sum() < 10:
                break
            ps, qs = p[m], a[j[m]]
            pc, qc = ps.mean(0), qs.mean(0)
            u, _, vt = np.linalg.svd((ps - pc).T @ (qs - qc))
            r = vt.T @ u.T
            if np.linalg.det(r) < 0:
                vt[1] *= -1
                r = vt.T @ u.T
            tr = qc - r @ pc
            t = Pose2D(float(tr[0]), float(tr[1]), math.atan2(r[1, 0], r[0, 0])).compose(t)
        d, _ = tree.query(t.transform_points(b))
        share = float(np.mean(d < 0.1))
        if share > best[1]:
            best = (t, share)
    return best


def confirmed_corrections(result: LogResult, tol_m: float = 0.25, tol_deg: float = 5.0) -> tuple[int, int]:
    """For every large correction: is it the odometry that was wrong? Independent scan-to-scan
    matching (the scan against the previous one alone, no map, no odometry beyond the start
    guess) must disagree with the odometry step by more than the large-correction bounds and
    agree with the estimate within ``tol``. Returns (large, confirmed)."""
    large = confirmed = 0
    for i in range(1, len(result.scans)):
        if not is_large(result.corrections[i]):
            continue
        large += 1
        est = result.poses[i - 1].between(result.poses[i])
        odo = result.scans[i - 1].odom.between(result.scans[i].odom)
        ref, _ = match_scans(result.scans[i - 1], result.scans[i], odo)
        de = ref.between(est)
        if is_large(ref.between(odo)) and math.hypot(de.x, de.y) <= tol_m and abs(math.degrees(de.yaw)) <= tol_deg:
            confirmed += 1
    return large, confirmed
