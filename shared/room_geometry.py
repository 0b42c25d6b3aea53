"""Are these the camera's intrinsics? :func:`check_intrinsics` from the room's planes in the first frames.

A focal length ``k`` times too large back-projects every point to ``(X / k, Y / k, Z)``: a linear map,
so planes stay planes, but the angles between them change (two walls meeting at 90° seen across the
corner meet at about 101° when ``fx`` is 1.2 times too large). Rooms are mostly built of surfaces at
right angles (walls, floor, cabinet fronts, table tops: the "Manhattan world"), so the focal scale
that the frames' planes ask for is the one that turns the most nearly perpendicular pairs into
exactly perpendicular ones.

The method, per frame: the largest planes of the depth (RANSAC, each refined on its inliers and
kept only when thin and wide: a wall, not a cloud), then for each pair of planes meeting at 65-115°
whose angle depends on the focal scale (not two planes both facing the camera, or a floor seen by a
level camera), the scale ``k`` that makes them perpendicular (a closed form: with normals ``a``,
``b``, ``k² = -(a_x b_x + a_y b_y) / (a_z b_z)``). Over all frames, the scale that the most pairs
agree on within a few degrees is compared with ``k = 1``: far from 1, clearly better than 1, and
supported by several pairs in more than one frame stops the run; weaker evidence warns; no pairs or
no agreement abstains ("cannot tell") rather than guessing.

Also: a principal point far from the image's centre (intrinsics given for another image size).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from shared.camera import Intrinsics

SCALES = np.exp(np.linspace(math.log(0.6), math.log(1.7), 105))  # focal scales searched
PERPENDICULAR_WINDOW_DEG = 25.0  # pairs meeting at 90 ± this at the given intrinsics are candidates
AGREE_DEG = 2.5  # a pair "is perpendicular" at a scale when within this of 90°
MIN_SENSITIVITY = 15.0  # degrees of angle per unit of log scale: below, a pair cannot tell scales apart
STOP_SCALE = 0.12  # |log k| beyond which the focal length is called wrong (k outside 0.89-1.13)
PRINCIPAL_OFF = 0.12  # the principal point farther than this share of the image size from its centre
INTRINSICS_SUSPECT = "intrinsics_suspect"  # the code of the warning when the evidence is too weak to stop
INTRINSICS_UNVERIFIED = "intrinsics_unverified"  # ... when the frames cannot tell


@dataclass(frozen=True, slots=True)
class Plane:
    normal: np.ndarray  # unit, in the camera's optical frame as back-projected with the given intrinsics
    share: float  # of the frame's points
    thickness: float  # rms distance of the inliers to the plane (m)
    extent: float  # the smaller in-plane spread (std, m)


@dataclass(frozen=True, slots=True)
class Pair:
    frame: int
    scale: float  # the focal scale that makes the two planes perpendicular
    angle: float  # degrees between them at the given intrinsics
    sensitivity: float  # degrees of angle per unit of log scale, at ``scale``
    weight: float


@dataclass(frozen=True, slots=True)
class IntrinsicsCheck:
    ok: bool  # False only when the run should stop
    cause: str  # "ok" | "cannot_tell" (warn) | "focal_scale" (stop) | "focal_scale_suspect" (warn) | "principal_point" (stop)
    line: str  # one sentence naming the likely cause and the fix ("" when ok)
    scale: float  # the focal scale the planes agree on (1.0: the given one); nan when cannot tell
    pairs: int  # informative plane pairs over all frames
    agreeing: int  # pairs perpendicular within AGREE_DEG at ``scale``
    agreeing_at_1: int
    frames: int  # frames with a pair agreeing at ``scale``
    planes: list[int] = field(default_factory=list)  # planes found per frame
    support: float = 0.0  # the agreeing pairs' weight (their planes' shares) at ``scale``
    support_at_1: float = 0.0


def back_project(depth: np.ndarray, intr: Intrinsics, metres_per_unit: float, step: int = 4,
                 max_range: float = 4.0) -> np.ndarray:
    d = depth[::step, ::step].astype(np.float64) * metres_per_unit
    v, u = np.mgrid[0:depth.shape[0]:step, 0:depth.shape[1]:step]
    ok = (d > 0.3) & (d <= max_range)
    z = d[ok]
    return np.stack([(u[ok] - intr.cx) * z / intr.fx, (v[ok] - intr.cy) * z / intr.fy, z], axis=1)


def find_planes(points: np.ndarray, max_planes: int = 8, min_share: float = 0.02, iterations: int = 250,
                seed: int = 0) -> list[Plane]:
    """The largest planes of ``points``, one after another (RANSAC with a depth-dependent tolerance: a
    depth camera's noise grows with the square of the distance), each refined by least squares on its
    inliers; a plane is kept when its inliers are thin and spread wide in both directions."""
    rng = np.random.default_rng(seed)
    pts = np.asarray(points, np.float64)
    n_all = len(pts)
    out: list[Plane] = []
    if n_all < 500:
        return out
    tol_all = 0.01 + 0.003 * pts[:, 2] ** 2
    alive = np.ones(n_all, bool)
    for _ in range(max_planes + 4):
        idx = np.nonzero(alive)[0]
        if len(idx) < min_share * n_all or len(out) >= max_planes:
            break
        sample = idx[rng.choice(len(idx), min(len(idx), 4000), replace=False)]
        tri = pts[idx[rng.integers(0, len(idx), (iterations, 3))]]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        norm = np.linalg.norm(n, axis=1)
        good = norm > 1e-9
        n, p0 = n[good] / norm[good, None], tri[good, 0]
        res = np.abs(pts[sample] @ n.T - np.sum(n * p0, axis=1))
        best = int(np.argmax((res < tol_all[sample, None]).sum(axis=0)))
        normal, offset = n[best], float(n[best] @ p0[best])
        for _refine in range(2):
            inl = idx[np.abs(pts[idx] @ normal - offset) < tol_all[idx]]
            if len(inl) < 50:
                break
            centre = pts[inl].mean(axis=0)
            _, sv, vt = np.linalg.svd(pts[inl] - centre, full_matrices=False)
            normal, offset = vt[2], float(vt[2] @ centre)
        inl = idx[np.abs(pts[idx] @ normal - offset) < tol_all[idx]]
        alive[inl] = False
        if len(inl) < min_share * n_all:
            continue
        centre = pts[inl].mean(axis=0)
        sv = np.linalg.svd(pts[inl] - centre, full_matrices=False)[1] / math.sqrt(len(inl))
        thickness, extent = float(sv[2]), float(sv[1])
        if extent < 0.12 or thickness > 0.75 * float(np.sqrt(np.mean(tol_all[inl] ** 2))):  # a band through clutter: ~0.58
            continue
        out.append(Plane(normal if normal[2] <= 0 else -normal, len(inl) / n_all, thickness, extent))
    return out


def _corrected(normals: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Normals (N x 3) as they would be with the focal length divided by each ``k`` (K): K x N x 3, unit."""
    n = np.broadcast_to(normals, (len(k), *normals.shape)).copy()
    n[..., :2] /= k[:, None, None]
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0)))


def plane_pairs(planes: list[Plane], frame: int = 0) -> list[Pair]:
    """The informative pairs of one frame's planes: near perpendicular, and their angle depends on the scale."""
    out = []
    for i in range(len(planes)):
        for j in range(i + 1, len(planes)):
            a, b = planes[i].normal, planes[j].normal
            angle = float(_angle(a, b))
            if abs(angle - 90.0) > PERPENDICULAR_WINDOW_DEG:
                continue
            num, den = -(a[0] * b[0] + a[1] * b[1]), a[2] * b[2]
            if abs(den) < 1e-6 or num / den <= 0:
                continue
            k = math.sqrt(num / den)
            if not SCALES[0] <= k <= SCALES[-1]:
                continue
            ks = np.array([k * 0.98, k * 1.02])
            ang = _angle(*_corrected(np.stack([a, b]), ks).transpose(1, 0, 2))
            sens = float(abs(ang[1] - ang[0]) / math.log(1.02 / 0.98))
            if sens < MIN_SENSITIVITY:
                continue
            w = math.sqrt(planes[i].share * planes[j].share)
            out.append(Pair(frame, k, angle, sens, w))
    return out


def check_principal_point(intr: Intrinsics) -> IntrinsicsCheck | None:
    """A principal point far from the image's centre: intrinsics written for another image size."""
    cx0, cy0 = (intr.width - 1) / 2, (intr.height - 1) / 2
    off_x, off_y = abs(intr.cx - cx0) / intr.width, abs(intr.cy - cy0) / intr.height
    if max(off_x, off_y) <= PRINCIPAL_OFF:
        return None
    line = (f"intrinsics check: the principal point ({intr.cx:g}, {intr.cy:g}) lies {100 * max(off_x, off_y):.0f} % "
            f"of the image from its centre ({cx0:g}, {cy0:g}) in a {intr.width}x{intr.height} image: the "
            f"intrinsics look like another camera's or another resolution's; check --intrinsics / the camera file")
    return IntrinsicsCheck(False, "principal_point", line, float("nan"), 0, 0, 0, 0)


def check_intrinsics(depths: list[np.ndarray], intr: Intrinsics, metres_per_unit: float, *,
                     min_pairs: int = 3, min_frames: int = 2, max_range: float = 4.0) -> IntrinsicsCheck:
    """Check the focal length against the room's right angles over ``depths`` (uint16 depth in the units of
    ``metres_per_unit``, no reading = 0, as the depth intrinsics ``intr`` see them); see the module's docstring.
    Stops (``ok`` False) only on ``min_pairs`` agreeing pairs from ``min_frames`` frames: one frame only warns
    (single frames of the redkitchen with their right intrinsics would stop 2-3 times in 100)."""
    pp = check_principal_point(intr)
    if pp is not None:
        return pp
    pairs: list[Pair] = []
    counts = []
    for f, d in enumerate(depths):
        planes = find_planes(back_project(d, intr, metres_per_unit, max_range=max_range), seed=f)
        counts.append(len(planes))
        pairs += plane_pairs(planes, f)
    if not pairs:
        return IntrinsicsCheck(True, "cannot_tell", unverified_line(len(depths)), float("nan"), 0, 0, 0, 0, counts)
    log_k = np.log([p.scale for p in pairs])
    sens = np.array([p.sensitivity for p in pairs])
    w = np.array([p.weight for p in pairs])
    # a pair agrees with scale s when its angle at s is within AGREE_DEG of 90°: |log s - log k| * sens small
    dev = np.abs(np.log(SCALES)[:, None] - log_k[None, :]) * sens[None, :]
    agree = dev <= AGREE_DEG
    score = (agree * w).sum(axis=1)
    i1 = int(np.argmin(np.abs(np.log(SCALES))))
    best = int(np.argmax(score))
    # the scale the agreeing pairs ask for (the grid's best is the first of a plateau of equal scores)
    sel = agree[best]
    order = np.argsort(log_k[sel])
    cum = np.cumsum((w * sens)[sel][order])
    k = float(np.exp(log_k[sel][order][np.searchsorted(cum, cum[-1] / 2)]))
    agree_k = np.abs(math.log(k) - log_k) * sens <= AGREE_DEG
    frames = np.array([p.frame for p in pairs])
    n_best, n_one = int(agree_k.sum()), int(agree[i1].sum())
    n_frames = len(set(frames[agree_k]))
    score_k, score_1 = float(w[agree_k].sum()), float(score[i1])

    def result(cause: str, line: str, scale: float) -> IntrinsicsCheck:
        return IntrinsicsCheck(cause != "focal_scale", cause, line, scale, len(pairs), n_best, n_one, n_frames, counts,
                               score_k, score_1)

    if abs(math.log(k)) <= STOP_SCALE:  # the planes agree on a focal length within the check's resolution
        return result("ok", "", k)
    if score_k <= 1.5 * score_1 or n_best < 2:  # one pair is no evidence
        if n_one:
            return result("ok", "", k)
        return result("cannot_tell", unverified_line(len(depths)), float("nan"))
    angles = [p.angle for p, a in zip(pairs, agree_k) if a]
    off = max(angles, key=lambda a: abs(a - 90.0))
    head = (f"intrinsics check over {len(depths)} frame(s): {n_best} pair(s) of planes (walls, floor, box faces) in "
            f"{n_frames} frame(s) meet at up to {off:.0f}° instead of 90° with fx {intr.fx:g}, fy {intr.fy:g}, and at "
            f"90° with the focal length divided by {k:.2f} ({n_one} pair(s) at 90° as given)")
    fix = (f"the focal length looks about {k:.2f}x too {'large' if k > 1 else 'small'} "
           f"(fx ≈ {intr.fx / k:.0f}, fy ≈ {intr.fy / k:.0f}); check --intrinsics / the camera file")
    if n_best >= min_pairs and n_frames >= min_frames and score_k >= 2.5 * score_1:
        return result("focal_scale", f"{head} — {fix}", k)
    why = ("they come from one frame" if n_frames < min_frames else f"only {n_best} pair(s)" if n_best < min_pairs
           else "not clearly more than at the given focal length")
    return result("focal_scale_suspect", f"[{INTRINSICS_SUSPECT}] {head} — {fix} (not stopping: {why})", k)


def unverified_line(frames: int) -> str:
    return (f"[{INTRINSICS_UNVERIFIED}] the {'frame shows' if frames == 1 else f'{frames} frames show'} no pair of "
            f"perpendicular surfaces seen at an angle (a wall corner, a box): the focal length cannot be checked "
            f"and is taken as given")


def warning_code(res: IntrinsicsCheck) -> str | None:
    """The coded warning a check that does not stop carries (None: nothing to say)."""
    return {"focal_scale_suspect": INTRINSICS_SUSPECT, "cannot_tell": INTRINSICS_UNVERIFIED}.get(res.cause)
