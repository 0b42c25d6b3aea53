"""Do a dataset's camera poses move as its own depth does? :func:`check_poses` on pairs of early frames.

A pose file in another convention than the one read places every object wrong, silently: poses
world-to-camera instead of camera-to-world, OpenGL camera axes (y up, z back) instead of OpenCV's
(y down, z forward), ICL-NUIM's flipped y, quaternions written w first, or the poses of another
sequence. The depth tells: two frames a fraction of a second apart see the same surfaces, and the
dataset's relative pose of the two must bring one cloud onto the other.

For each pair (:func:`pick_pairs`: a few pairs spread over the first seconds, each far enough apart
for the motion to be measurable), point-to-plane ICP (Open3D, coarse to fine) registers the later
cloud onto the earlier, seeded with the identity and with the dataset's relative pose, and the better
fit is kept. Every candidate motion is scored by its **fit**: the share of the later cloud's points
that land within :data:`INLIER_M` of the earlier cloud. The dataset's pose is judged by its fit over
ICP's (the *ratio*) and by how far it is from ICP's motion (translation, rotation):

- a pair *tells* when the fits differ: identity's or the dataset's is clearly below ICP's (the camera
  moved, or the dataset says it did); a static camera with static poses tells nothing;
- the poses **disagree** (stop) when, over the pairs that tell (at least :data:`MIN_PAIRS`), the
  median ratio is below :data:`BAD_RATIO` and the median disagreement is over :data:`BAD_MOVE_M` or
  :data:`BAD_TURN_DEG`; the usual other conventions are scored on the same pairs and the one that
  fits (median ratio at least :data:`GOOD_RATIO`) is named, with the ``--pose-convention`` that reads the file
  so (:func:`parse_convention`), or a time offset (each frame's pose the one listed a few frames later or
  earlier: :data:`SHIFTS`);
- they **agree** when the median ratio is at least :data:`GOOD_RATIO`;
- anything else (too few pairs that tell, too few points, a ratio in between) is ``poses_unverified``:
  a warning, not a stop.
"""
from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from shared.geometry import matrix_quaternion, quaternion_matrix, rotation_angle_deg

POSES_UNVERIFIED = "poses_unverified"  # the coded warning when the depth cannot confirm the poses

PAIRS = 6  # frame pairs checked
WINDOW_S = 20.0  # ... spread over this many first seconds of the sequence
MAX_GAP_S = 1.0  # a pair's frames at most this far apart (ICP from the identity must still converge)
MIN_MOVE_M, MIN_TURN_DEG = 0.05, 3.0  # a pair's frames as close as the dataset's motion allows past these
VOXEL_M = 0.03  # clouds thinned to one point per voxel
INLIER_M = 0.03  # a point fits when the other cloud has a point this near
MIN_POINTS = 500  # per thinned cloud
MAX_SOURCE_POINTS = 5000  # the registered cloud thinned further to this many (ICP's cost)
MIN_OVERLAP = 0.25  # ICP's fit below this: the two views share too little to tell
TELLS = 0.8  # a pair tells when identity's or the dataset's fit is below this share of ICP's
GOOD_RATIO, BAD_RATIO = 0.8, 0.6  # the dataset's fit over ICP's: agree at or above / disagree below
BAD_MOVE_M, BAD_TURN_DEG = 0.05, 3.0  # ... and disagree only when the motions differ this much
MIN_PAIRS = 2  # pairs that tell needed to decide either way

OPENGL = np.diag([1.0, -1.0, -1.0, 1.0])  # OpenGL camera axes <-> OpenCV's (a half turn about x)
FLIP_Y = np.diag([1.0, -1.0, 1.0, 1.0])  # ICL-NUIM: the renderer's y axis flipped


def _wxyz(m: np.ndarray) -> np.ndarray:
    """The pose whose quaternion, read as ``qx qy qz qw``, was written as ``qw qx qy qz``."""
    a, b, c, d = matrix_quaternion(m)  # the four numbers as read (up to a common sign)
    out = m.copy()
    out[:3, :3] = quaternion_matrix(b, c, d, a)
    return out


@dataclass(frozen=True)
class Convention:
    """A way the pose file may have been written, as the camera-to-world pose it means of the pose read."""

    name: str
    says: str  # "the poses look <says>"
    to_camera_to_world: Callable[[np.ndarray], np.ndarray]
    quaternions: bool = False  # only for poses read from quaternions


OFFSET = "offset"  # the candidate "offset+3": each frame's pose is the one listed 3 frames later
SHIFTS = (1, 2, 3, 5, 8, 12)  # frames, each way, tried as a time offset
CAMERA_TO_WORLD = "camera-to-world"  # the convention read: camera-to-world, OpenCV axes, quaternions x y z w


def _conventions() -> tuple[Convention, ...]:
    axes = (("", "", lambda m: m), ("opengl", "OpenGL-style (camera y up, z back)", lambda m: m @ OPENGL),
            ("flip-y", "y-flipped (ICL-NUIM's convention)", lambda m: FLIP_Y @ m @ FLIP_Y))
    order = (("", "", lambda m: m, False),
             ("wxyz", "quaternion w-first (qw qx qy qz)", _wxyz, True))
    out = []
    for inv in (False, True):
        for ax_name, ax_says, ax in axes:
            for q_name, q_says, q, quat in order:
                parts = (["world-to-camera"] if inv else []) + [n for n in (ax_name, q_name) if n]
                if not parts:
                    continue
                says = " and ".join(s for s in (["world-to-camera"] if inv else []) + [ax_says, q_says] if s)

                def fix(m, inv=inv, ax=ax, q=q):
                    m = q(m)
                    return ax(np.linalg.inv(m) if inv else m)
                out.append(Convention(",".join(parts), says, fix, quat))
    return tuple(out)


CONVENTIONS = _conventions()  # the usual alternatives, tried when the poses disagree


def parse_convention(spec: str | None) -> Convention | None:
    """``--pose-convention``: ``camera-to-world`` (None: as read) or any of ``world-to-camera``, ``opengl`` |
    ``flip-y``, ``wxyz``, comma-separated in any order; ValueError naming the choices."""
    parts = sorted({p.strip() for p in (spec or "").split(",") if p.strip()} - {CAMERA_TO_WORLD})
    if not parts:
        return None
    for c in CONVENTIONS:
        if sorted(c.name.split(",")) == parts:
            return c
    raise ValueError(f"--pose-convention {spec!r}: not {CAMERA_TO_WORLD} or a combination of world-to-camera, "
                     f"opengl | flip-y, wxyz")


def relative(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Frame b's camera in frame a's camera frame (what registering b's cloud onto a's finds)."""
    return np.linalg.inv(a) @ b


def pick_pairs(stamps: Sequence[float], poses: Sequence[np.ndarray | None], k: int = PAIRS,
               window_s: float = WINDOW_S, max_gap_s: float = MAX_GAP_S) -> list[tuple[int, int]]:
    """Up to ``k`` frame pairs (i, j) starting at frames spread over the first ``window_s`` seconds: j the first
    frame after i whose dataset pose has moved :data:`MIN_MOVE_M` or turned :data:`MIN_TURN_DEG`, else the
    last within ``max_gap_s``; frames without a pose are passed over."""
    n = len(stamps)
    if n < 2:
        return []
    t0 = stamps[0]
    span = [i for i in range(n) if stamps[i] - t0 <= window_s] or [0]
    starts = sorted({round(float(x)) for x in np.linspace(span[0], span[-1], k)})
    pairs: list[tuple[int, int]] = []
    for i in starts:
        if poses[i] is None:
            continue
        best = None
        for j in range(i + 1, n):
            if stamps[j] - stamps[i] > max_gap_s and best is not None:
                break
            if poses[j] is None:
                continue
            best = j
            rel = relative(poses[i], poses[j])
            if np.linalg.norm(rel[:3, 3]) >= MIN_MOVE_M or rotation_angle_deg(rel) >= MIN_TURN_DEG:
                break
        if best is not None and (i, best) not in pairs:
            pairs.append((i, best))
    return pairs


@dataclass(frozen=True)
class PairFit:
    """One pair: the fits (share of points within :data:`INLIER_M`) of ICP's, identity's and the dataset's motion,
    of each other convention's, and how far the dataset's motion is from ICP's."""

    i: int
    j: int
    points: int  # the smaller thinned cloud
    icp: float
    identity: float
    dataset: float
    move_off_m: float  # |dataset translation - ICP translation|
    turn_off_deg: float  # angle of dataset rotation vs ICP's
    icp_move_m: float
    icp_turn_deg: float
    others: dict[str, float] = field(default_factory=dict)

    @property
    def usable(self) -> bool:
        return self.points >= MIN_POINTS and self.icp >= MIN_OVERLAP

    @property
    def tells(self) -> bool:
        return self.usable and min(self.identity, self.dataset) <= TELLS * self.icp

    @property
    def ratio(self) -> float:
        return self.dataset / self.icp if self.icp > 0 else 0.0


@dataclass(frozen=True)
class PoseCheck:
    ok: bool  # False: stop (the poses disagree with the depth)
    cause: str  # "ok" | "unverified" | "disagree" | a convention's name (the one that fits)
    line: str  # one sentence ("" when they agree)
    pairs: list[PairFit]
    seconds: float

    @property
    def code(self) -> str | None:
        """The coded warning a check that does not stop carries (None: nothing to say)."""
        return POSES_UNVERIFIED if self.cause == "unverified" else None


def _cloud(points: np.ndarray, normals: bool = True, most: int | None = None):
    """The points thinned to one per voxel (then to ``most`` at random, seeded), with normals when ``normals``."""
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
    pc = pc.voxel_down_sample(VOXEL_M)
    if most is not None and len(pc.points) > most:
        pc = pc.select_by_index(np.sort(np.random.default_rng(0).choice(len(pc.points), most, replace=False)).tolist())
    if normals and len(pc.points) >= 10:
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3.5 * VOXEL_M, max_nn=20))
    return pc


def _fit(src: np.ndarray, tree, m: np.ndarray) -> float:
    """The share of ``src``'s points that ``m`` brings within :data:`INLIER_M` of the cloud in ``tree``."""
    d, _ = tree.query(src @ m[:3, :3].T + m[:3, 3], distance_upper_bound=INLIER_M)
    return float(np.mean(np.isfinite(d)))


def _icp(src, tgt, init: np.ndarray) -> np.ndarray:
    import open3d as o3d

    reg = o3d.pipelines.registration
    m = init
    for dist in (8 * VOXEL_M, 3 * VOXEL_M, VOXEL_M):
        m = reg.registration_icp(src, tgt, dist, m, reg.TransformationEstimationPointToPlane(),
                                 reg.ICPConvergenceCriteria(max_iteration=15)).transformation
    return m


def fit_pair(i: int, j: int, points_i: np.ndarray, points_j: np.ndarray, pose_i: np.ndarray, pose_j: np.ndarray,
             quaternions: bool = False, shifted: dict[int, tuple[np.ndarray, np.ndarray]] | None = None) -> PairFit:
    """ICP of frame j's cloud onto frame i's (camera frames), compared with the dataset's relative pose, with the other
    conventions' and with the poses listed ``k`` frames later (``shifted``: k -> the poses of i + k and j + k)."""
    a, b = _cloud(points_i), _cloud(points_j, normals=False, most=MAX_SOURCE_POINTS)  # point-to-plane: a's normals
    n = min(len(a.points), len(b.points))
    d = relative(pose_i, pose_j)
    if n < MIN_POINTS:
        return PairFit(i, j, n, 0.0, 0.0, 0.0, math.nan, math.nan, math.nan, math.nan)
    from scipy.spatial import cKDTree

    src, tree = np.asarray(b.points), cKDTree(np.asarray(a.points))
    best, best_fit = None, -1.0
    for seed in (np.eye(4), d):
        m = _icp(b, a, seed)
        f = _fit(src, tree, m)
        if f > best_fit:
            best, best_fit = m, f
    others = {c.name: _fit(src, tree, relative(c.to_camera_to_world(pose_i), c.to_camera_to_world(pose_j)))
              for c in CONVENTIONS if quaternions or not c.quaternions}
    others.update({f"{OFFSET}{k:+d}": _fit(src, tree, relative(*ab)) for k, ab in (shifted or {}).items()})
    return PairFit(i, j, n, best_fit, _fit(src, tree, np.eye(4)), _fit(src, tree, d),
                   float(np.linalg.norm(d[:3, 3] - best[:3, 3])), rotation_angle_deg(d[:3, :3].T @ best[:3, :3]),
                   float(np.linalg.norm(best[:3, 3])), rotation_angle_deg(best), others)




def decide(pairs: list[PairFit], seconds: float = 0.0, name: str = "") -> PoseCheck:
    """The verdict over the pairs (the rule of the module docstring)."""
    who = f"{name}: " if name else ""
    tell = [p for p in pairs if p.tells]
    if len(tell) < MIN_PAIRS:
        usable = sum(p.usable for p in pairs)
        why = (f"only {len(tell)} of {len(pairs)} frame pairs show measurable motion" if usable >= MIN_PAIRS
               else f"only {usable} of {len(pairs)} frame pairs have enough depth in common")
        return PoseCheck(True, "unverified", f"[{POSES_UNVERIFIED}] {who}the dataset's poses cannot be checked "
                         f"against the depth ({why}); if objects land wrong, pass --poses icp", pairs, seconds)
    ratio = float(np.median([p.ratio for p in tell]))
    move = float(np.median([p.move_off_m for p in tell]))
    turn = float(np.median([p.turn_off_deg for p in tell]))
    if ratio >= GOOD_RATIO:
        return PoseCheck(True, "ok", "", pairs, seconds)
    off = (f"as read they move the camera {100 * move:.0f} cm / {turn:.0f}° off what the depth shows over "
           f"{len(tell)} frame pairs (alignment {100 * ratio:.0f} % of ICP's")
    if ratio < BAD_RATIO and (move > BAD_MOVE_M or turn > BAD_TURN_DEG):
        names = {c for p in tell for c in p.others}
        scores = {c: float(np.median(r)) for c in names
                  if len(r := [p.others[c] / p.icp for p in tell if c in p.others]) >= MIN_PAIRS}
        best = max(scores, key=scores.get, default=None)
        if best is not None and best.startswith(OFFSET) and scores[best] >= GOOD_RATIO:
            k = int(best[len(OFFSET):])
            return PoseCheck(False, "time_offset", f"{who}the poses look out of step with the frames: each frame's "
                             f"pose is the one listed {abs(k)} frame{'s' * (abs(k) > 1)} {'later' if k > 0 else 'earlier'}"
                             f": {off}; read that way {100 * scores[best]:.0f} %); correct the pose stamps or pass "
                             f"--poses icp", pairs, seconds)
        if best is not None and scores[best] >= GOOD_RATIO:
            conv = next(c for c in CONVENTIONS if c.name == best)
            return PoseCheck(False, best, f"{who}the poses look {conv.says}: {off}; read that way "
                             f"{100 * scores[best]:.0f} %); pass --pose-convention {best} (or --poses icp)", pairs, seconds)
        return PoseCheck(False, "disagree", f"{who}the dataset's poses do not move as the depth does: {off}) and no "
                         f"usual convention fits (poses of another sequence, or out of step with the frames?); "
                         f"pass --poses icp", pairs, seconds)
    return PoseCheck(True, "unverified", f"[{POSES_UNVERIFIED}] {who}the dataset's poses agree with the depth only "
                     f"in part: {off}); if objects land wrong, pass --poses icp", pairs, seconds)


def check_poses(frames: Sequence[tuple[int, int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]],
                quaternions: bool = False, name: str = "",
                shifted: Sequence[dict[int, tuple[np.ndarray, np.ndarray]]] | None = None) -> PoseCheck:
    """The verdict on ``frames``: (i, j, points of i, points of j, camera-to-world of i, of j) per pair, points in
    each camera's optical frame (x right, y down, z forward, metres). ``quaternions``: the poses were read from
    quaternions (the w-first order is tried as well); ``shifted``, per pair: the poses listed k frames later (a time
    offset, tried as well)."""
    t = time.perf_counter()
    fits = [fit_pair(*f, quaternions=quaternions, shifted=shifted[n] if shifted else None) for n, f in enumerate(frames)]
    return decide(fits, time.perf_counter() - t, name)
