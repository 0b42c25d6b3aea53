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
    cause: str  # "ok" | "sparse" | "disparity" | "bit_shift" | "scale" | "range"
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
        return result("disparity", "depth looks like disparity (all values below 1100 and a spread far narrower "
                                   "than a room's depth): convert it to depth before replaying, or pass "
                                   "--no-depth-check for a close-up of one surface")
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
