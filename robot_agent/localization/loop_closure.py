"""Loop closure behind the odometry: keyframes, candidates, geometric verification, the pose graph.

The pipeline for every new keyframe (:meth:`LoopCloser.add`):

1. **keyframe** every ``keyframe_distance`` / ``keyframe_angle_deg`` of the odometry's (kiss-icp's)
   motion, with the scan's points in the robot frame;
2. **candidates** by proximity on the *current* (corrected) estimate: earlier keyframes within
   ``search_radius`` that were left at least ``min_path_gap`` of travelled path ago, grouped into
   visits (runs of keyframes), one candidate — the nearest keyframe — per visit, oldest visits
   first: the nearest keyframes are always those of the latest revisit, so taking only the
   nearest would never try the return to the start;
3. **verification**: a correlative (brute-force) search of the scan against a local submap of
   the earlier visit (its neighbouring keyframes drawn at their estimated poses), coarse to fine,
   with a uniqueness test on the search's peaks (an ambiguity along one line, a corridor, is kept
   and weighted along it: ``corridor``); then point-to-line ICP (normals of the submap from a
   ``normal_radius`` neighbourhood: walls are thick on multi-scan submaps), whose inlier share
   (within 5 cm of the submap's lines) must pass ``min_inliers``;
4. the closure enters the :class:`~robot_agent.localization.pose_graph.PoseGraph` weighted by the ICP's
   information matrix (a corridor constrains little along itself: it is weighted, not rejected),
   under a Cauchy kernel; the graph is re-solved every ``optimize_every`` keyframes with new closures,
   incrementally with iSAM2 by default (``solver``; the cost of a solve follows what changed).

:meth:`LoopCloser.finish` runs a second search pass over every keyframe on the corrected trajectory
and solves once more (``final_solver``: batch Levenberg-Marquardt to convergence by default). Poses
between keyframes follow their keyframes: the correction ``corrected(k) ∘ odom(k)⁻¹`` of the keyframe
before, moved towards the next keyframe's by the frame's share of the frames between them
(``interpolate_corrections``; see :func:`corrected_poses`).
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from robot_agent.localization.pose_graph import PoseGraph
from shared.geometry import Pose2D, compose_rows, inverse_rows, wrap_angle

log = logging.getLogger("cnlu.loop_closure")


class LoopConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    keyframe_distance: float = Field(0.5, gt=0, description="a keyframe every this many metres of odometry ...")
    keyframe_angle_deg: float = Field(15.0, gt=0, description="... or degrees turned")
    max_range: float = Field(15.0, gt=0, description="scan points beyond this are left out of matching (m)")
    point_voxel: float = Field(0.05, gt=0, description="scan points are thinned to one per voxel this size (m)")
    search_radius: float = Field(3.0, gt=0, description="candidates: earlier keyframes this close on the current estimate (m)")
    min_path_gap: float = Field(10.0, gt=0, description="... left at least this much travelled path ago (m)")
    max_candidates: int = Field(3, ge=1, description="visits tried per keyframe (oldest first)")
    retry_keyframes: int = Field(4, ge=1, description="a visit that was tried is not tried again for this many keyframes")
    submap_keyframes: int = Field(6, ge=0, description="submap: the candidate keyframe and this many on each side")
    search_xy: float = Field(1.0, gt=0, description="correlative search window: ± this in x and y (m)")
    search_yaw_deg: float = Field(20.0, gt=0, description="... and ± this in heading (deg)")
    window_growth: float = Field(0.0, ge=0, description="the window and the candidate radius grow by this share of "
                                 "the path driven since the last accepted closure (m per m; 0 = fixed) ...")
    window_growth_yaw_deg: float = Field(0.0, ge=0, description="... and the heading window by this (deg per m) ...")
    max_search_xy: float = Field(3.0, gt=0, description="... up to ± this (m) ...")
    max_search_yaw_deg: float = Field(45.0, gt=0, description="... and ± this (deg)")
    coarse_step: float = Field(0.1, gt=0, description="coarse search grid (m)")
    coarse_yaw_step_deg: float = Field(2.0, gt=0)
    field_sigma: float = Field(0.07, gt=0, description="likelihood field: Gaussian of the distance to the submap (m)")
    min_score: float = Field(0.5, gt=0, le=1, description="mean likelihood of the scan at the best search pose")
    max_peak_ratio: float = Field(0.88, gt=0, le=1, description="uniqueness: the best distinct peak's score over the best's")
    corridor: bool = Field(True, description="an ambiguity whose near-best peaks lie on one line through the best "
                           "(a corridor) is accepted, its information along that line replaced by corridor_sigma's")
    corridor_width: float = Field(0.1, gt=0, description="... near-best peaks within this of the line (m, RMS) ...")
    corridor_ratio: float | None = Field(None, gt=0, le=1, description="... near-best: at least this share of the best "
                                         "score (default max_peak_ratio); below max_peak_ratio, a unique-enough "
                                         "match whose near-best poses still form a line is weighted along it too")
    corridor_sigma: float = Field(2.0, gt=0, description="... the closure's σ along the corridor (m)")
    peak_separation: float = Field(0.4, gt=0, description="peaks closer than this (m) and 8° count as one")
    normal_radius: float = Field(0.25, gt=0, description="submap normals from neighbours within this (m)")
    icp_max_distance: float = Field(0.2, gt=0, description="point-to-line ICP correspondence distance (m)")
    min_inliers: float = Field(0.45, gt=0, le=1, description="share of scan points within 5 cm of a submap line after ICP")
    inliers_to_lines: bool = Field(True, description="measure that 5 cm to the submap's line through the nearest "
                                   "point (its normal) where it has one, not to the point: a thinned submap's points "
                                   "lie up to a voxel apart along a wall")
    max_icp_shift: float = Field(0.3, gt=0, description="ICP may move the search's pose by at most this (m)")
    icp_sigma: float = Field(0.05, gt=0, description="point-to-line residual noise (m) for the closure's information")
    effective_points: int = Field(60, ge=1, description="the information counts at most this many independent points")
    optimize_every: int = Field(5, ge=1, description="solve the graph at most every this many keyframes (when closures are new)")
    cauchy: float = Field(1.0, gt=0, description="Cauchy kernel scale (whitened units)")
    odom_sigma_xy: float = Field(0.02, gt=0, description="odometry chain between keyframes: position noise (m) ...")
    odom_sigma_xy_per_m: float = Field(0.02, ge=0, description="... plus this per metre driven")
    odom_sigma_yaw_deg: float = Field(0.5, gt=0, description="... heading noise (deg) ...")
    odom_sigma_yaw_per_m_deg: float = Field(1.0, ge=0, description="... plus this per metre driven")
    second_pass: bool = Field(True, description="finish(): search again over every keyframe on the corrected trajectory")
    solver: Literal["isam2", "batch"] = Field("isam2", description="isam2: incremental (GTSAM's iSAM2, bounded cost per "
                                              "solve: online); batch: Levenberg-Marquardt over the whole graph each solve")
    final_solver: Literal["isam2", "batch"] = Field("batch", description="finish(): the last solve, after the second "
                                                    "pass (batch: Levenberg-Marquardt to convergence over the whole graph)")
    isam_iterations: int = Field(10, ge=0, description="isam2: at most this many more relinearisation steps after an "
                                 "update, while the error still falls")
    interpolate_corrections: bool = Field(True, description="poses between keyframes (trajectory, pose revisions): "
                                          "the correction moves from the keyframe before to the one after by the "
                                          "frame's share of the frames between them (False: the keyframe before's)")


@dataclass(slots=True)
class Keyframe:
    index: int  # frame index of the scan
    odom: Pose2D  # the odometry's (kiss-icp's) estimate
    points: np.ndarray  # Nx2, robot frame
    path: float  # travelled path at this keyframe (m)


@dataclass(slots=True)
class Closure:
    """One loop candidate and what the check made of it (accepted, or the reason it was rejected)."""
    i: int  # earlier keyframe
    j: int  # current keyframe
    z: Pose2D  # pose of j in the frame of i: accepted, ICP's; rejected, the search's best (the guess before it)
    score: float
    inliers: float
    accepted: bool
    reason: str = ""  # rejected: why; accepted: "" or "corridor" (weighted along the corridor)
    guess: Pose2D | None = None  # the prior: j in the frame of i on the estimate when it was tried
    ratio: float = 0.0  # the best distinct peak's score over the best's
    window: float = 0.0  # the search window used, ± (m) ...
    window_yaw_deg: float = 0.0  # ... and ± (deg)
    line: tuple[float, float] | None = None  # corridor: its direction in the earlier keyframe's frame
    second_pass: bool = False


@dataclass
class LoopStats:
    candidates: int = 0
    accepted: int = 0
    rejected: dict[str, int] = field(default_factory=dict)
    search_seconds: list[float] = field(default_factory=list)
    keyframes: int = 0

    def reject(self, why: str) -> None:
        self.rejected[why] = self.rejected.get(why, 0) + 1


def thin(points: np.ndarray, voxel: float) -> np.ndarray:
    """One point (the first) per ``voxel``-sized cell."""
    if len(points) == 0:
        return points
    ij = np.floor(points / voxel).astype(np.int64)
    _, first = np.unique(ij, axis=0, return_index=True)
    return points[np.sort(first)]


def rot(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s], [s, c]])


class Submap:
    """Points of a few keyframes in the frame of the centre keyframe, a likelihood field and normals."""

    def __init__(self, points: np.ndarray, cfg: LoopConfig, margin: float):
        from scipy.ndimage import distance_transform_edt
        from scipy.spatial import cKDTree

        self.points = points
        self.res = res = cfg.coarse_step / 2
        self.lo = points.min(0) - margin
        shape = np.ceil((points.max(0) + margin - self.lo) / res).astype(int) + 1
        occ = np.ones(shape, bool)
        ij = np.floor((points - self.lo) / res).astype(int)
        occ[ij[:, 0], ij[:, 1]] = False
        dist = distance_transform_edt(occ) * res
        self.field = np.exp(-0.5 * (dist / cfg.field_sigma) ** 2).astype(np.float32)
        self.tree = cKDTree(points)
        # normals: PCA of the neighbours within normal_radius (at most 16), vectorised
        d, idx = self.tree.query(points, k=min(16, len(points)), distance_upper_bound=cfg.normal_radius)
        ok_nb = np.isfinite(d)
        nb = points[np.where(ok_nb, idx, 0)]
        cnt = ok_nb.sum(1)
        mean = (nb * ok_nb[..., None]).sum(1) / np.maximum(cnt, 1)[:, None]
        q = (nb - mean[:, None, :]) * ok_nb[..., None]
        cov = np.einsum("nki,nkj->nij", q, q)
        w, v = np.linalg.eigh(cov)
        self.normals = v[:, :, 0]
        self.has_normal = (cnt >= 4) & (w[:, 0] < 0.3 * w[:, 1])  # line-like neighbourhoods only

    def cells(self, pts: np.ndarray) -> np.ndarray:
        """Integer grid cells of Nx2 points."""
        return np.floor((pts - self.lo) / self.res).astype(np.int64)

    def score_cells(self, base: np.ndarray, offsets: np.ndarray) -> np.ndarray:
        """Mean likelihood of the point cells ``base`` (Nx2) shifted by each of M integer ``offsets`` (Mx2);
        cells outside the field take its edge value (≈ 0: the field has a margin)."""
        h, w = self.field.shape
        i = np.clip(base[None, :, 0] + offsets[:, None, 0], 0, h - 1)
        j = np.clip(base[None, :, 1] + offsets[:, None, 1], 0, w - 1)
        return self.field.ravel()[i * w + j].mean(-1)

    def score(self, pts: np.ndarray) -> float:
        """Mean likelihood of Nx2 points in this submap's frame."""
        return float(self.score_cells(self.cells(pts), np.zeros((1, 2), np.int64))[0])


@dataclass(slots=True)
class Search:
    """The correlative search's answer: the best pose, its score, the best distinct peak's score over
    it, and where the ambiguity lies when the near-best peaks form one line (a corridor)."""
    pose: Pose2D
    score: float
    ratio: float
    line: np.ndarray | None = None  # unit direction (submap frame) of the near-best peaks' line, if they form one
    spread: float = 0.0  # their RMS distance across that line (m)


def correlative_search(sub: Submap, pts: np.ndarray, guess: Pose2D, cfg: LoopConfig,
                       window: float | None = None, window_yaw_deg: float | None = None) -> Search:
    """Brute-force search of ``pts`` (scan frame) around ``guess`` (scan in submap frame) within
    ± ``window`` (default ``search_xy``) and ± ``window_yaw_deg``: coarse grid over the whole window,
    then a fine one around the best. Uniqueness: the best *distinct* peak (further than
    ``peak_separation`` / 8°) over the best; the near-best poses (≥ ``max_peak_ratio`` of the best)
    at the best's heading tell whether the ambiguity is a line (a corridor) or not."""
    step, ystep = cfg.coarse_step, math.radians(cfg.coarse_yaw_step_deg)
    cstep = max(1, round(step / sub.res))  # coarse step in field cells
    nxy = round((cfg.search_xy if window is None else window) / step)
    ny = round(math.radians(cfg.search_yaw_deg if window_yaw_deg is None else window_yaw_deg) / ystep)
    offs = np.arange(-nxy, nxy + 1) * cstep
    oxy = np.stack(np.meshgrid(offs, offs, indexing="ij"), -1).reshape(-1, 2)
    yaws = guess.yaw + np.arange(-ny, ny + 1) * ystep
    sample = pts if len(pts) <= 120 else pts[np.linspace(0, len(pts) - 1, 120).astype(int)]
    centre = np.array([guess.x, guess.y])
    scores = np.empty((len(yaws), len(oxy)), np.float32)
    for a, yaw in enumerate(yaws):
        scores[a] = sub.score_cells(sub.cells(sample @ rot(yaw).T + centre), oxy)
    a, t = np.unravel_index(int(np.argmax(scores)), scores.shape)
    best = float(scores[a, t])
    # uniqueness: the best score among poses far from the best one
    txy = oxy * sub.res
    far = (np.linalg.norm(txy - txy[t], axis=1)[None, :] > cfg.peak_separation) | \
          (np.abs(yaws - yaws[a])[:, None] > math.radians(8.0))
    second = float(scores[far].max()) if far.any() else 0.0
    line, spread = _peak_line(scores, a, txy, best, cfg)
    # fine search around the best: every field cell, half the yaw step, all points
    fine = np.arange(-(cstep // 2), cstep // 2 + 1)
    fxy = np.stack(np.meshgrid(fine, fine, indexing="ij"), -1).reshape(-1, 2) + oxy[t]
    fb, fbest = (yaws[a], oxy[t]), -1.0
    for yaw in yaws[a] + np.arange(-2, 3) * ystep / 2:
        s = sub.score_cells(sub.cells(pts @ rot(yaw).T + centre), fxy)
        k = int(np.argmax(s))
        if s[k] > fbest:
            fbest, fb = float(s[k]), (yaw, fxy[k])
    dxy = fb[1] * sub.res
    pose = Pose2D(guess.x + float(dxy[0]), guess.y + float(dxy[1]), float(wrap_angle(fb[0])))
    return Search(pose, max(best, fbest), second / max(best, 1e-9), line, spread)


def _peak_line(scores: np.ndarray, a: int, txy: np.ndarray, best: float, cfg: LoopConfig
               ) -> tuple[np.ndarray | None, float]:
    """The line the near-best poses (≥ ``max_peak_ratio`` of the best) lie on, when they do: all of
    them within one coarse heading step of the best's, spread along one direction and within
    ``corridor_width`` (RMS) across it. Returns (unit direction, RMS spread across) or (None, spread)."""
    near = scores >= (cfg.corridor_ratio or cfg.max_peak_ratio) * best
    if near[: max(0, a - 1)].any() or near[a + 2:].any():  # near-best at other headings: not a corridor
        return None, float("inf")
    xy = txy[near[max(0, a - 1): a + 2].any(0)]
    if len(xy) < 2:
        return None, 0.0
    q = xy - xy.mean(0)
    w, v = np.linalg.eigh(q.T @ q / len(q))
    spread = float(math.sqrt(max(w[0], 0.0)))
    long = float(math.sqrt(max(w[1], 0.0)))
    if spread > cfg.corridor_width or long < 2 * max(spread, cfg.coarse_step / 2):
        return None, spread
    return v[:, 1], spread


def along_line_information(info: np.ndarray, line: np.ndarray, yaw: float, sigma: float) -> np.ndarray:
    """``info`` (3x3, scan frame, x y yaw) with what it says along ``line`` (a unit direction in the
    submap frame, the scan at heading ``yaw`` in it) replaced by ``1/sigma²``: a corridor constrains
    the closure across and in heading, not along."""
    u = rot(-yaw) @ np.asarray(line, float)  # the line in the scan's frame
    basis = np.array([[u[0], -u[1], 0.0], [u[1], u[0], 0.0], [0.0, 0.0, 1.0]])  # columns: along, across, yaw
    h = basis.T @ info @ basis
    h[0, :] = h[:, 0] = 0.0
    h[0, 0] = 1.0 / sigma**2
    return basis @ h @ basis.T


def point_to_line_icp(sub: Submap, pts: np.ndarray, init: Pose2D, cfg: LoopConfig, iterations: int = 20
                      ) -> tuple[Pose2D, np.ndarray, float]:
    """Point-to-line ICP of ``pts`` (scan frame) into the submap from ``init``. The update is
    a perturbation on the right, ``T ← T · Exp(δ)``, so the information ``JᵀJ / σ²`` is in the
    scan's frame, as GTSAM's BetweenFactorPose2 expects. Returns (pose, information, inlier share)."""
    t = np.array(init.as_tuple())
    good = np.zeros(0, bool)
    H = np.zeros((3, 3))
    for it in range(iterations):
        R = rot(t[2])
        w = pts @ R.T + t[:2]
        d, j = sub.tree.query(w, distance_upper_bound=cfg.icp_max_distance if it > 2 else 2 * cfg.icp_max_distance)
        good = np.isfinite(d)
        good[good] &= sub.has_normal[j[good]]
        if good.sum() < 10:
            return init, np.zeros((3, 3)), 0.0
        n = sub.normals[j[good]]
        q = sub.points[j[good]]
        p = pts[good]
        r = np.einsum("ij,ij->i", n, w[good] - q)
        # d(R (p + δt + δθ·perp(p)) + t)/dδ, projected on n
        nR = n @ R
        perp = np.stack([-p[:, 1], p[:, 0]], 1)
        J = np.column_stack([nR, np.einsum("ij,ij->i", nR, perp)])
        wgt = 1.0 / (1.0 + (r / 0.05) ** 2)  # Cauchy-weighted Gauss-Newton
        H = (J * wgt[:, None]).T @ J
        g = (J * wgt[:, None]).T @ r
        try:
            dx = -np.linalg.solve(H + 1e-6 * np.eye(3), g)
        except np.linalg.LinAlgError:
            return init, np.zeros((3, 3)), 0.0
        # T · Exp(δ) with the small-angle translation
        t = np.array([t[0] + R[0] @ dx[:2], t[1] + R[1] @ dx[:2], t[2] + dx[2]])
        if np.linalg.norm(dx[:2]) < 1e-5 and abs(dx[2]) < 1e-6:
            break
    pose = Pose2D(float(t[0]), float(t[1]), float(wrap_angle(t[2])))
    inl = inlier_share(sub, pose.transform_points(pts), 0.05, cfg.inliers_to_lines)
    scale = min(1.0, cfg.effective_points / max(1, int(good.sum())))
    return pose, H * scale / cfg.icp_sigma**2, inl


def inlier_share(sub: Submap, world: np.ndarray, within: float, to_lines: bool) -> float:
    """Share of the points (submap frame) within ``within`` of the submap: of its nearest point, or
    with ``to_lines`` of the line through it (along its normal) where it has one."""
    if not to_lines:
        d, _ = sub.tree.query(world, distance_upper_bound=within)
        return float(np.mean(np.isfinite(d)))
    d, j = sub.tree.query(world, distance_upper_bound=3 * within)
    ok = np.isfinite(d)
    jj = j[ok]
    line = sub.has_normal[jj]
    dist = d[ok].copy()
    dist[line] = np.abs(np.einsum("ij,ij->i", sub.normals[jj[line]], world[ok][line] - sub.points[jj[line]]))
    return float(np.count_nonzero(dist <= within)) / max(1, len(world))


class LoopCloser:
    """Keyframes, loop-closure search and the pose graph behind an odometry (kiss-icp) estimate."""

    def __init__(self, config: LoopConfig | None = None):
        self.config = config or LoopConfig()
        cfg = self.config
        self.graph = PoseGraph(cfg.odom_sigma_xy, cfg.odom_sigma_xy_per_m, cfg.odom_sigma_yaw_deg,
                               cfg.odom_sigma_yaw_per_m_deg, cauchy=cfg.cauchy, solver=cfg.solver,
                               isam_iterations=cfg.isam_iterations)
        self.keyframes: list[Keyframe] = []
        self.closures: list[Closure] = []
        self.stats = LoopStats()
        self._tried: dict[tuple[int, int], int] = {}  # (visit start keyframe, ...) -> keyframe last tried
        self._pending = 0
        self._since_solve = 0
        self._path = 0.0
        self._closed_at = 0.0  # path at the last accepted closure
        self._checked: set[tuple[int, int]] = set()
        self._xy_of: list[Pose2D] | None = None  # the graph's pose list that _xy holds the positions of
        self._xy = np.zeros((0, 2))
        self.update_seconds: list[float] = []  # CPU seconds (process time) per keyframe: search + solves

    # --- per frame -------------------------------------------------------------------------
    def wants_keyframe(self, odom: Pose2D) -> bool:
        if not self.keyframes:
            return True
        d = self.keyframes[-1].odom.between(odom)
        return (math.hypot(d.x, d.y) >= self.config.keyframe_distance
                or abs(math.degrees(wrap_angle(d.yaw))) >= self.config.keyframe_angle_deg)

    def add(self, index: int, odom: Pose2D, points: np.ndarray) -> bool:
        """Offer frame ``index`` (odometry estimate ``odom``, Nx2+ scan points in the robot frame).
        Returns True when it became a keyframe."""
        if not self.wants_keyframe(odom):
            return False
        t0 = time.process_time()
        cfg = self.config
        pts = np.asarray(points, float)[:, :2]
        pts = pts[np.einsum("ij,ij->i", pts, pts) < cfg.max_range**2]
        pts = thin(pts, cfg.point_voxel)
        if self.keyframes:
            z = self.keyframes[-1].odom.between(odom)
            self._path += math.hypot(z.x, z.y)
        else:
            z = None
        self.keyframes.append(Keyframe(index, odom, pts, self._path))
        self.graph.add_node(odom if z is None else self.graph.poses[-1].compose(z), z)
        self.stats.keyframes += 1
        k = len(self.keyframes) - 1
        self._search(k)
        self._since_solve += 1
        if self._pending and self._since_solve >= cfg.optimize_every:
            self.solve()
        self.update_seconds.append(time.process_time() - t0)
        return True

    def correction(self) -> Pose2D:
        """Map from the odometry's frame to the corrected one at the latest keyframe."""
        if not self.keyframes:
            return Pose2D(0.0, 0.0, 0.0)
        return self.graph.poses[-1].compose(self.keyframes[-1].odom.inverse())

    def corrected(self, odom: Pose2D) -> Pose2D:
        """A pose of the odometry corrected by the latest keyframe's correction."""
        return self.correction().compose(odom)

    def solve(self, solver: str | None = None) -> bool:
        self._pending = 0
        self._since_solve = 0
        return self.graph.optimize(solver)

    def finish(self) -> None:
        """Second pass on the corrected trajectory, then a last solve."""
        if self._pending:
            self.solve()
        if self.config.second_pass and self.stats.accepted:
            self._tried.clear()
            self._closed_at = self._path  # the trajectory is corrected: the nominal window again
            for k in range(len(self.keyframes)):
                self._search(k, second=True)
            self.solve(self.config.final_solver)

    def trajectory(self, frames: list[tuple[int, Pose2D]]) -> list[Pose2D]:
        """Corrected poses of ``(frame index, odometry pose)``: each follows the latest keyframe at or before it."""
        if not frames:
            return []
        idx = np.array([i for i, _ in frames])
        odom = np.array([p.as_tuple() for _, p in frames], float)
        return [Pose2D(float(x), float(y), float(t)) for x, y, t in corrected_poses(self, idx, odom)]

    # --- search ------------------------------------------------------------------------------
    def window(self) -> tuple[float, float, float]:
        """(± m, ± deg, candidate radius m) of the search now: grown with the path since the last closure."""
        cfg = self.config
        grow = max(0.0, self._path - self._closed_at)
        xy = min(cfg.max_search_xy, cfg.search_xy + cfg.window_growth * grow)
        yaw = min(cfg.max_search_yaw_deg, cfg.search_yaw_deg + cfg.window_growth_yaw_deg * grow)
        return xy, yaw, cfg.search_radius + (xy - cfg.search_xy)

    def _visits(self, k: int) -> list[list[int]]:
        """Runs of earlier keyframes near keyframe ``k`` (current estimate), left long enough ago."""
        cfg = self.config
        xy = self._positions()[:k]
        here = self._xy[k]
        paths = np.array([kf.path for kf in self.keyframes[:k]])
        radius = self.window()[2]
        near = np.flatnonzero((np.abs(self.keyframes[k].path - paths) >= cfg.min_path_gap)
                              & (np.hypot(xy[:, 0] - here[0], xy[:, 1] - here[1]) < radius))
        runs: list[list[int]] = []
        for i in near.tolist():
            if runs and i - runs[-1][-1] <= 3:
                runs[-1].append(i)
            else:
                runs.append([i])
        return runs

    def _positions(self) -> np.ndarray:
        """(K, 2) keyframe positions on the current estimate, kept as an array between solves (a solve
        replaces the graph's pose list: the array is rebuilt; new keyframes are appended)."""
        poses = self.graph.poses
        if self._xy_of is not poses:
            self._xy_of, self._xy = poses, np.array([[p.x, p.y] for p in poses], float).reshape(-1, 2)
        elif len(self._xy) < len(poses):
            self._xy = np.concatenate([self._xy, [[p.x, p.y] for p in poses[len(self._xy):]]])
        return self._xy

    def _search(self, k: int, second: bool = False) -> None:
        cfg = self.config
        runs = self._visits(k)
        tried = 0
        for run in runs:  # oldest visit first
            if tried >= cfg.max_candidates:
                break
            key = (run[0] // max(1, 2 * cfg.submap_keyframes), 0)
            last = self._tried.get(key)
            if last is not None and k - last < cfg.retry_keyframes:
                continue
            here = self.graph.poses[k]
            i = min(run, key=lambda i: math.hypot(self.graph.poses[i].x - here.x, self.graph.poses[i].y - here.y))
            if (i, k) in self._checked:
                continue
            self._tried[key] = k
            self._checked.add((i, k))
            tried += 1
            self._verify(i, k, second)

    def submap_points(self, i: int) -> np.ndarray:
        """Nx2 points of keyframe ``i``'s submap (it and its neighbours at their current estimates), in its frame."""
        return self._submap(i)

    def _submap(self, i: int) -> np.ndarray:
        cfg = self.config
        lo, hi = max(0, i - cfg.submap_keyframes), min(len(self.keyframes), i + cfg.submap_keyframes + 1)
        base = self.graph.poses[i]
        pts = [base.between(self.graph.poses[m]).transform_points(self.keyframes[m].points) for m in range(lo, hi)]
        return thin(np.concatenate(pts), cfg.point_voxel)

    def _verify(self, i: int, k: int, second: bool = False) -> None:
        cfg = self.config
        t0 = time.process_time()
        self.stats.candidates += 1
        guess = self.graph.poses[i].between(self.graph.poses[k])
        wxy, wyaw, _ = self.window()
        c = Closure(i, k, guess, 0.0, 0.0, False, guess=guess, window=wxy, window_yaw_deg=wyaw, second_pass=second)
        pts = self.keyframes[k].points
        if len(pts) < 20:
            return self._reject(c, "too few points", t0)
        sub_pts = self._submap(i)
        if len(sub_pts) < 30:
            return self._reject(c, "too few points", t0)
        sub = Submap(sub_pts, cfg, wxy + 0.5)
        found = correlative_search(sub, pts, guess, cfg, wxy, wyaw)
        c.z, c.score, c.ratio = found.pose, found.score, found.ratio
        if found.score < cfg.min_score:
            return self._reject(c, "weak match", t0)
        corridor = cfg.corridor and found.line is not None and (
            found.ratio > cfg.max_peak_ratio or cfg.corridor_ratio is not None)
        if found.ratio > cfg.max_peak_ratio and not corridor:
            return self._reject(c, "ambiguous", t0)
        fit, info, inl = point_to_line_icp(sub, pts, found.pose, cfg)
        shift = found.pose.between(fit)
        c.inliers = inl
        if inl < cfg.min_inliers:
            return self._reject(c, "few inliers after ICP", t0)
        moved = np.array([shift.x, shift.y])
        if corridor:  # along the corridor the search cannot tell: ICP's pose there is a guess, not a measurement
            info = along_line_information(info, found.line, fit.yaw, cfg.corridor_sigma)
            u = rot(-found.pose.yaw) @ found.line  # the corridor in the search pose's frame
            moved = moved - float(moved @ u) * u  # only the move across it counts
            c.reason, c.line = "corridor", (float(found.line[0]), float(found.line[1]))
        if float(np.linalg.norm(moved)) > cfg.max_icp_shift or np.linalg.matrix_rank(info) < 2:
            return self._reject(c, "ICP diverged", t0)
        self.graph.add_loop(i, k, fit, info)
        c.z, c.accepted = fit, True
        self.closures.append(c)
        self.stats.accepted += 1
        self._pending += 1
        self._closed_at = self._path
        self.stats.search_seconds.append(time.process_time() - t0)
        log.debug("closure %d -> %d accepted (score %.2f, inliers %.2f)", i, k, found.score, inl)

    def _reject(self, c: Closure, why: str, t0: float) -> None:
        c.reason = why
        self.closures.append(c)
        self.stats.reject(why)
        self.stats.search_seconds.append(time.process_time() - t0)

    def summary(self) -> dict:
        w = self.graph.loop_weights()
        st = self.stats
        return {"keyframes": st.keyframes, "candidates": st.candidates, "accepted": st.accepted,
                "rejected": dict(st.rejected), "rejected_total": sum(st.rejected.values()),
                "down_weighted_by_kernel": int(sum(x < 0.5 for x in w)),
                "solves": self.graph.solves, "solver_failures": self.graph.failures,
                "median_search_ms": round(1000 * float(np.median(st.search_seconds)), 2) if st.search_seconds else None,
                "median_solve_ms": round(1000 * float(np.median(self.graph.solve_seconds)), 2)
                if self.graph.solve_seconds else None,
                "max_solve_ms": round(1000 * float(np.max(self.graph.solve_seconds)), 2) if self.graph.solve_seconds else None}


def corrected_poses(loops: LoopCloser, frames: np.ndarray, odometry: np.ndarray) -> np.ndarray:
    """(N, 3) corrected poses of kiss-icp's ``odometry`` poses (N, 3) at localiser ``frames`` (N,):
    ``C ∘ odometry``, where ``C`` is the correction ``corrected(k) ∘ odom(k)⁻¹`` of the latest keyframe
    ``k`` at or before each frame (the first keyframe's for frames before it) or, with the loop
    closer's ``interpolate_corrections``, that correction moved towards the next keyframe's by the
    frame's share of the frames between the two (x, y and heading, linearly): a scan between two
    keyframes then no longer jumps by the graph's whole change of their relative pose at the next
    keyframe. Reads only ``loops.keyframes``, ``loops.graph.poses`` and (if it has one) ``loops.config``."""
    kf_frames = np.array([kf.index for kf in loops.keyframes])
    kf_odom = np.array([kf.odom.as_tuple() for kf in loops.keyframes], float)
    graph = np.array([p.as_tuple() for p in loops.graph.poses[:len(kf_frames)]], float)
    corr = compose_rows(graph, inverse_rows(kf_odom))  # per keyframe: odometry frame → corrected frame
    frames = np.asarray(frames)
    k = np.clip(np.searchsorted(kf_frames, frames, side="right") - 1, 0, len(kf_frames) - 1)
    if not getattr(getattr(loops, "config", None), "interpolate_corrections", True) or len(kf_frames) < 2:
        return compose_rows(corr[k], odometry)
    nxt = np.minimum(k + 1, len(kf_frames) - 1)
    span = (kf_frames[nxt] - kf_frames[k]).astype(float)
    share = np.where(span > 0, np.clip((frames - kf_frames[k]) / np.where(span > 0, span, 1.0), 0.0, 1.0), 0.0)
    step = corr[nxt] - corr[k]
    step[:, 2] = wrap_angle(step[:, 2])
    return compose_rows(corr[k] + share[:, None] * step, odometry)
