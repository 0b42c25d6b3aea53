"""Is this depth what the camera model says it is? :func:`check_depth` on a sequence's first frames.

A room seen by a depth camera has readings on most of the image, and its far surfaces (floor and
walls: the 90th percentile of the depth) lie between about a metre and several metres. Depth read
with the wrong unit, a disparity image, or values shifted by a few bits all break that, in ways
that tell them apart:

- **disparity** (Kinect v1 raw, 11 bits): every value below 2048, and no reading marked 2047, or
  values all below 1100 with a spread far narrower than a room's depth (disparity ∝ 1 / depth);
- **a bit shift**: (almost) every value a multiple of 8 (or of 4 when the depth is implausible), and
  the depth plausible once shifted back (millimetres shifted by 3 bits read as 1/5000 m look like a
  room 1.6 times too deep: plausible, wrong);
- **a wrong unit**: the depth plausible at another common scale (1000 per metre: millimetres;
  5000: the TUM format; 10000: 0.1 mm).

The first that fits is named in one line with the option that fixes it
(:attr:`DepthCheck.line`, e.g. "depth looks like millimetres: pass --depth-scale 1000").
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MIN_VALID_FRACTION = 0.2  # Kinect v1 in a kitchen: 75-96 % of a frame has a reading
FAR_RANGE_M = (0.8, 8.0)  # the 90th percentile of a room's depth (floor and walls); redkitchen: 2.1-3.5 m
MEDIAN_RANGE_M = (0.3, 6.0)
DISPARITY_INVALID = 2047
COMMON_SCALES = {1000.0: "millimetres", 5000.0: "1/5000 m (the TUM format)", 10000.0: "0.1 mm"}


@dataclass(frozen=True, slots=True)
class DepthCheck:
    ok: bool
    cause: str  # "ok" | "sparse" | "disparity" | "disparity_or_closeup" | "bit_shift" | "scale" | "range"
    line: str  # one sentence naming the likely cause and the option that fixes it ("" when ok)
    valid_fraction: float
    median_m: float
    far_m: float  # 90th percentile


def _stats(values: np.ndarray, metres_per_unit: float) -> tuple[float, float]:
    if not len(values):
        return 0.0, 0.0
    med, far = np.percentile(values.astype(np.float64), [50, 90]) * metres_per_unit
    return float(med), float(far)


def _plausible(median_m: float, far_m: float) -> bool:
    return MEDIAN_RANGE_M[0] <= median_m <= MEDIAN_RANGE_M[1] and FAR_RANGE_M[0] <= far_m <= FAR_RANGE_M[1]


def _shift_bits(values: np.ndarray) -> int:
    """The largest k <= 4 with (almost) every value a multiple of 2^k (0: none)."""
    k = 0
    for bits in (1, 2, 3, 4):
        if np.mean(values % (1 << bits) == 0) >= 0.95:
            k = bits
    return k


DISPARITY_CLEAR = 0.93  # one reading's plane support below this share of the other's: that reading it is
PLANE_TOLERANCE = 0.0025  # relative: Kinect disparity steps 1 in ~900, depth noise ~0.25 % at 1 m


def _affine_support(w: np.ndarray, u: np.ndarray, v: np.ndarray, planes: int = 4, iterations: int = 300,
                    seed: int = 0) -> int:
    """Points explained by up to ``planes`` affine functions ``w = a u + b v + c`` (sequential RANSAC, relative
    tolerance)."""
    rng = np.random.default_rng(seed)
    w = w / np.median(w)
    alive = np.ones(len(w), bool)
    total = 0
    for _ in range(planes):
        idx = np.nonzero(alive)[0]
        if len(idx) < 50:
            break
        s = idx[rng.integers(0, len(idx), (iterations, 3))]
        a = np.stack([u[s], v[s], np.ones(s.shape)], axis=-1)
        ok = np.abs(np.linalg.det(a)) > 1e-9
        coef = np.linalg.solve(a[ok], w[s][ok][..., None])[..., 0]
        sample = idx[rng.choice(len(idx), min(len(idx), 3000), replace=False)]
        basis = np.stack([u[sample], v[sample], np.ones(len(sample))])
        best = coef[np.argmax((np.abs(coef @ basis - w[sample]) < PLANE_TOLERANCE * w[sample]).sum(axis=1))]
        inl = idx[np.abs(best @ np.stack([u[idx], v[idx], np.ones(len(idx))]) - w[idx]) < PLANE_TOLERANCE * w[idx]]
        alive[inl] = False
        total += len(inl)
    return total


def _plane_support(frames: list[np.ndarray], depth_shift: int, step: int = 4) -> tuple[float, float]:
    """(share of the pixels on planes read as depth, read as disparity). A plane's depth z has 1/z affine in
    the pixel coordinates, its disparity (affine in 1/z) is itself affine: each reading fits the other only
    where the values vary little (a surface facing the camera)."""
    n = as_depth = as_disparity = 0
    for i, f in enumerate(frames):
        d = (np.asarray(f)[::step, ::step] >> depth_shift).astype(np.float64)
        v, u = np.mgrid[0:f.shape[0]:step, 0:f.shape[1]:step]
        ok = (d > 0) & (d < 65535)
        if ok.sum() < 200:
            continue
        r, uu, vv = d[ok], u[ok] / f.shape[1], v[ok] / f.shape[0]
        n += len(r)
        as_depth += _affine_support(1.0 / r, uu, vv, seed=i)
        as_disparity += _affine_support(r, uu, vv, seed=i)
    return as_depth / max(n, 1), as_disparity / max(n, 1)


def check_depth(frames: list[np.ndarray], depth_scale: float, depth_shift: int = 0) -> DepthCheck:
    """Check raw 16-bit depth frames (as stored, 0 / 65535 = no reading) against the scale (units
    per metre) and shift the camera model gives them."""
    raw = np.concatenate([np.asarray(f).ravel() for f in frames]) if frames else np.zeros(0, np.uint16)
    valid = raw[(raw > 0) & (raw < 65535)]
    values = (valid >> depth_shift) if depth_shift else valid
    frac = len(valid) / max(len(raw), 1)
    med, far = _stats(values, 1.0 / depth_scale)

    def result(cause: str, line: str) -> DepthCheck:
        head = (f"depth check over {len(frames)} frame(s): {100 * frac:.0f} % valid, median {med:.2f} m, "
                f"far surfaces {far:.2f} m at {depth_scale:g} units per metre")
        return DepthCheck(cause == "ok", cause, "" if cause == "ok" else f"{head} — {line}", frac, med, far)

    if frac < MIN_VALID_FRACTION:
        return result("sparse", f"only {100 * frac:.0f} % of the depth pixels have a reading: is the depth list "
                                f"pointing at depth images, and is the camera's depth stream on?")
    small = len(valid) and int(valid.max()) <= DISPARITY_INVALID
    marked = small and np.mean(raw == DISPARITY_INVALID) >= 0.005
    p5, p90 = np.percentile(valid.astype(np.float64), [5, 90]) if len(valid) else (1.0, 1.0)
    if marked:
        return result("disparity", "depth looks like raw Kinect disparity (11-bit values, no reading = 2047): "
                                   "convert it to depth (z = 1 / (3.3309 - 0.0030711 d) m) before replaying")
    if small and p90 < 1100 and p90 / max(p5, 1.0) < 1.6:  # Kinect disparity: 0.8 m -> 678, 4 m -> 1003
        # what a room's disparity gives, and what millimetres of a surface under a metre away give: the planes tell
        as_depth, as_disparity = _plane_support(frames, depth_shift)
        if as_depth < DISPARITY_CLEAR * as_disparity:
            return result("disparity", f"depth looks like disparity (all values below 1100, a spread far narrower "
                                       f"than a room's depth, and its surfaces are planes as disparity, not as depth: "
                                       f"{100 * as_disparity:.0f} % vs {100 * as_depth:.0f} % of the pixels): convert "
                                       f"it to depth before replaying")
        if as_disparity >= DISPARITY_CLEAR * as_depth:
            return result("disparity_or_closeup", f"cannot tell raw disparity from a close-up: values {p5:.0f}-{p90:.0f} "
                                                  f"are what a room's Kinect disparity gives and what millimetres of "
                                                  f"a surface {p90 / 1000:.2f} m away give, and the surfaces fit both "
                                                  f"(no tilted surface, such as a floor, to tell them apart): convert "
                                                  f"disparity to depth before replaying; for a close-up, check frames "
                                                  f"that show the room, or pass --no-depth-check")
    k = _shift_bits(values)
    plausible = _plausible(med, far)
    if k >= 3 or (k == 2 and not plausible):  # 7-Scenes' millimetres: 13-19 % of the values are multiples of 8
        for scale in [depth_scale, *(s for s in COMMON_SCALES if s != depth_scale)]:
            if _plausible(*_stats(values >> k, 1.0 / scale)):
                fix = f"--depth-shift {depth_shift + k}" + (f" --depth-scale {scale:g}" if scale != depth_scale else "")
                return result("bit_shift", f"depth looks bit-shifted (every value a multiple of {1 << k}): pass {fix}")
    if plausible:
        return DepthCheck(True, "ok", "", frac, med, far)
    for scale, unit in COMMON_SCALES.items():
        if scale != depth_scale and _plausible(*_stats(values, 1.0 / scale)):
            return result("scale", f"depth looks like {unit}: pass --depth-scale {scale:g}")
    return result("range", f"the depth does not look like a room at any common scale (expected far surfaces "
                           f"{FAR_RANGE_M[0]:g}-{FAR_RANGE_M[1]:g} m): check --depth-scale, or skip the check "
                           f"with --no-depth-check if the camera sees a scene that is not a room")


SIZE_RATIO_RANGE = (0.4, 2.5)  # a frame's median (detected box's larger side at its depth / its class's extent)
MIN_SIZED = 2  # detections of classes with a known extent needed to judge
DEPTH_SCALE_SUSPECT = "depth_scale_suspect"  # the code a world model carries when its objects' sizes fail the check


@dataclass(frozen=True, slots=True)
class SizeCheck:
    ok: bool
    line: str  # "" when ok or when too few detections to judge
    ratio: float  # the median size ratio (nan: too few detections)
    n: int


def object_size_ratios(boxes, depth: np.ndarray, fx: float, fy: float, metres_per_unit: float,
                       extents: dict[str, float]) -> list[float]:
    """Per detection ``(cls, (x0, y0, x1, y1))`` of a class in ``extents``: its box's larger side in metres at the
    median depth of the box's middle, over the class's largest dimension."""
    h, w = depth.shape
    out = []
    for cls, (x0, y0, x1, y1) in boxes:
        if cls not in extents:
            continue
        bw, bh = x1 - x0, y1 - y0
        mid = depth[int(max(y0 + bh / 4, 0)):int(min(y1 - bh / 4, h)), int(max(x0 + bw / 4, 0)):int(min(x1 - bw / 4, w))]
        mid = mid[(mid > 0) & (mid < 65535)]
        if len(mid) < 10:
            continue
        z = float(np.median(mid)) * metres_per_unit
        out.append(max(bw * z / fx, bh * z / fy) / extents[cls])
    return out


def check_sizes(ratios: list[float], depth_scale: float, min_sized: int = MIN_SIZED) -> SizeCheck:
    """Do the detected objects have their classes' sizes at this depth scale? Depth read at the wrong scale
    passes :func:`check_depth` when the room looks plausible at both (millimetres read as 1/5000 m: a room
    5 times smaller), but makes every object that many times smaller or larger than its class."""
    if len(ratios) < min_sized:
        return SizeCheck(True, "", float("nan"), len(ratios))
    r = float(np.median(ratios))
    if SIZE_RATIO_RANGE[0] <= r <= SIZE_RATIO_RANGE[1]:
        return SizeCheck(True, "", r, len(ratios))
    fits = [s for s in COMMON_SCALES if s != depth_scale
            and SIZE_RATIO_RANGE[0] <= r * depth_scale / s <= SIZE_RATIO_RANGE[1]]
    best = min(fits, key=lambda s: abs(np.log(r * depth_scale / s)), default=None)
    fix = (f"depth looks like {COMMON_SCALES[best]}: pass --depth-scale {best:g}" if best is not None
           else "check --depth-scale and --intrinsics")
    return SizeCheck(False, f"size check over {len(ratios)} detection(s): the objects measure {r:.2f} times their "
                            f"classes' size at {depth_scale:g} units per metre — {fix}", r, len(ratios))
