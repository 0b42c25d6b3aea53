"""``denoise``: a detection's depth crop → 3D points (camera-to-base frame) above the floor →
the object's depth cluster → its points within range of the camera → statistical outlier removal.

Everything works on the crop of one detection: full-frame outlier removal costs
150–270 ms a frame (docs/results.md, "Stage refinements"); a crop of ≤ 1 500 pixels costs about a millisecond.

A frame from a real depth camera names it (``RGBD.depth_sensor``), and its depth is not taken as
exact: readings nearer than the sensor's ``min_range`` are dropped, the range limit is no
farther than its ``max_range``, and, where it has flying pixels (a structured-light Kinect mixes the near and
the far surface along a depth edge, so a chain of readings bridges the gap that separates an
object from its background), every reading at a depth edge is dropped before the clusters are
found: one whose neighbours within ``edge_radius`` pixels span more than ``edge_margin +
edge_rel`` x its depth (:func:`trusted_depth`). Holes (no reading) are never points; the crop is
sampled so that about ``max_points`` readings remain however many holes it has. Simulated frames
carry no sensor and take none of these steps.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from perception_worker.config import DenoiseConfig
from shared.camera import Intrinsics
from shared.messages import DepthSensor


@dataclass(slots=True)
class Crop:
    """The 3D points of one detection in the robot's base frame and the pixels (row, col) they came from."""

    points: np.ndarray  # (N, 3) base frame
    pixels: np.ndarray  # (N, 2) int (v, u)
    cam_range: np.ndarray  # (N,) distance to the camera


def _box_bounds(box, shape) -> tuple[int, int, int, int]:
    """(u0, v0, u1, v1): the pixel range of ``box`` inside an image of ``shape``."""
    x0, y0, x1, y1 = box
    u0, u1 = int(np.floor(x0)), int(np.ceil(x1))
    v0, v1 = int(np.floor(y0)), int(np.ceil(y1))
    return max(u0, 0), max(v0, 0), min(u1, shape[1]), min(v1, shape[0])


def _grid(u0: int, v0: int, u1: int, v1: int, n: int, max_points: int) -> tuple[np.ndarray, np.ndarray]:
    """(row, col) samples of the pixel range on a grid that keeps about ``max_points`` of ``n`` readings."""
    step = max(1, int(np.ceil(np.sqrt(max(n, 1) / max_points))))
    vv, uu = np.mgrid[v0:v1:step, u0:u1:step]
    return vv.ravel(), uu.ravel()


def box_pixels(box, shape, max_points: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel grid inside ``box`` subsampled to about ``max_points`` (row, col) samples."""
    u0, v0, u1, v1 = _box_bounds(box, shape)
    return _grid(u0, v0, u1, v1, (u1 - u0) * (v1 - v0), max_points)


def back_project(depth: np.ndarray, vv: np.ndarray, uu: np.ndarray, k: Intrinsics,
                 cam_to_base: np.ndarray, origin: tuple[int, int] = (0, 0)) -> Crop:
    """The readings at pixels (vv, uu) in the base frame; ``depth`` may be a window of the image
    whose top-left pixel is ``origin`` (row, col)."""
    z = depth[vv - origin[0], uu - origin[1]].astype(float)
    ok = np.isfinite(z) & (z > 0)
    vv, uu, z = vv[ok], uu[ok], z[ok]
    pc = np.stack([(uu - k.cx) * z / k.fx, (vv - k.cy) * z / k.fy, z], axis=1)
    pb = pc @ cam_to_base[:3, :3].T + cam_to_base[:3, 3]
    return Crop(pb, np.stack([vv, uu], axis=1), np.linalg.norm(pc, axis=1))


def raw_points(depth: np.ndarray, box, k: Intrinsics, cam_to_base: np.ndarray, max_points: int,
               sensor: DepthSensor | None = None, cfg: DenoiseConfig | None = None) -> Crop:
    """Every valid depth pixel of the box (what the later stages see when ``denoise`` is off);
    with a real ``sensor``, its trusted readings only (:func:`sensor_points`)."""
    if sensor is not None:
        return sensor_points(depth, box, k, cam_to_base, max_points, sensor, cfg or DenoiseConfig())
    vv, uu = box_pixels(box, depth.shape, max_points)
    return back_project(depth, vv, uu, k, cam_to_base)


def max_range_for(cfg: DenoiseConfig, sensor: DepthSensor | None) -> float:
    """The range limit of a frame's points: the configured one, and no farther than the frame's sensor measures."""
    return cfg.max_range if sensor is None else min(cfg.max_range, float(sensor.max_range))


def trusted_depth(window: np.ndarray, sensor: DepthSensor, cfg: DenoiseConfig) -> np.ndarray:
    """``window`` (depth in metres, 0 = no reading) with the readings ``sensor`` does not measure
    reliably set to 0: nearer than its ``min_range`` and, when it has flying pixels, at a depth edge
    (the readings within ``cfg.edge_radius`` pixels span more than ``edge_margin + edge_rel`` x the
    depth). Holes take no part in the edge test."""
    w = np.where(window >= max(sensor.min_range, 1e-6), window, 0).astype(np.float32)
    r = cfg.edge_radius
    if sensor.flying_pixels and r > 0 and w.size:
        kernel = np.ones((2 * r + 1, 2 * r + 1), np.uint8)
        valid = w > 0
        hi = cv2.dilate(w, kernel)  # holes (0) never raise the maximum
        lo = cv2.erode(np.where(valid, w, np.float32(np.inf)), kernel)
        w[valid & (hi - lo > cfg.edge_margin + cfg.edge_rel * w)] = 0
    return w


def sensor_points(depth: np.ndarray, box, k: Intrinsics, cam_to_base: np.ndarray, max_points: int,
                  sensor: DepthSensor, cfg: DenoiseConfig) -> Crop:
    """The box's trusted readings (:func:`trusted_depth` on the box and a border of ``edge_radius``
    pixels), sampled on a grid fine enough to keep about ``max_points`` of them."""
    h, w = depth.shape
    u0, v0, u1, v1 = _box_bounds(box, depth.shape)
    r = cfg.edge_radius
    pu0, pv0 = max(u0 - r, 0), max(v0 - r, 0)
    win = trusted_depth(depth[pv0:min(v1 + r, h), pu0:min(u1 + r, w)], sensor, cfg)
    inner = win[v0 - pv0:v1 - pv0, u0 - pu0:u1 - pu0]
    vv, uu = _grid(u0, v0, u1, v1, int(np.count_nonzero(inner)), max_points)
    return back_project(win, vv, uu, k, cam_to_base, origin=(pv0, pu0))


def _select(crop: Crop, keep: np.ndarray) -> Crop:
    return Crop(crop.points[keep], crop.pixels[keep], crop.cam_range[keep])


def central_mask(vv: np.ndarray, uu: np.ndarray, box) -> np.ndarray:
    """Which (row, col) samples lie in the middle of ``box`` (the central half of each side)."""
    x0, y0, x1, y1 = box
    cu, cv, hw, hh = (x0 + x1) / 2, (y0 + y1) / 2, (x1 - x0) / 4, (y1 - y0) / 4
    return (np.abs(uu - cu) <= hw) & (np.abs(vv - cv) <= hh)


def _extent(pixels: np.ndarray, box) -> tuple[float, float]:
    """The share of the box's width and height that a pixel set spans (5th–95th percentile)."""
    x0, y0, x1, y1 = box
    v0, v1 = np.percentile(pixels[:, 0], [5, 95])
    u0, u1 = np.percentile(pixels[:, 1], [5, 95])
    return float(u1 - u0 + 1) / max(x1 - x0, 1.0), float(v1 - v0 + 1) / max(y1 - y0, 1.0)


def _range_labels(crop: Crop, gap: float) -> np.ndarray:
    """Range cluster of each point: clusters split where the sorted distances jump by more than ``gap``;
    labels increase with distance."""
    r = crop.cam_range
    order = np.argsort(r, kind="stable")
    labels = np.empty(len(r), int)
    labels[order] = np.concatenate([[0], np.cumsum(np.diff(r[order]) > gap)])
    return labels


def object_clusters(crop: Crop, box, gap: float, min_share: float, min_central: float, min_points: int,
                    middle_samples: int | None = None, min_extent: float = 0.0,
                    open_objects: bool = False) -> list[np.ndarray]:
    """Masks of the depth clusters that may be the detected object, the likeliest first (empty:
    none can be).

    Clusters split where the sorted distances jump by more than ``gap``. The object is the
    nearest cluster that holds at least ``min_share`` of the largest cluster's points and
    ``min_central`` of the depth returns in the middle of the box (of ``middle_samples``
    when given): what a box frames stands in front of its
    background, and thin or open objects (chairs) let much of the background through, so the
    largest cluster is not reliable; an occluder in front of the object (a chair leg before a
    distant plant) is skipped because it misses the box's middle, and so is a thin thing across
    it (a rail before a plant beyond the sensor's range) because a box is tight around its
    object: the object's cluster spans at least ``min_extent`` of the box's width and of its
    height. When no cluster fills the
    middle, the object has no depth of its own (beyond the sensor's range, or hidden): nothing
    in the box may stand in for it.

    ``open_objects``: an object whose middle is open (an umbrella's canopy over its thin pole, a
    chair seen through its back) leaves its middle to the background, so the cluster found is the
    wall behind it. The clusters in front of that one which pass every test but the middle's
    follow it, nearest first: the caller takes one of them only when the first cannot be the object
    (beyond the range, or of a size the class cannot have).
    """
    labels = _range_labels(crop, gap)
    counts = np.bincount(labels)
    central = central_mask(crop.pixels[:, 0], crop.pixels[:, 1], box)
    in_middle = np.bincount(labels[central], minlength=len(counts))
    total = max(int(central.sum()) if middle_samples is None else int(middle_samples), 1)
    need = max(min_points, min_share * counts.max())
    skipped: list[np.ndarray] = []  # nearer clusters that fail only the middle's test
    for lab in range(len(counts)):  # labels increase with distance
        if counts[lab] < need:
            continue
        mask = labels == lab
        if min(_extent(crop.pixels[mask], box)) < min_extent:
            continue
        if in_middle[lab] >= min_central * total:
            return [mask] + (skipped if open_objects else [])
        skipped.append(mask)
    return []


def object_cluster(crop: Crop, box, gap: float, min_share: float, min_central: float, min_points: int,
                   middle_samples: int | None = None, min_extent: float = 0.0) -> np.ndarray | None:
    """Mask of the detected object's depth cluster, or None when no cluster can be the object
    (the first of :func:`object_clusters`)."""
    found = object_clusters(crop, box, gap, min_share, min_central, min_points, middle_samples, min_extent)
    return found[0] if found else None


def densest_window(r: np.ndarray, width: float) -> tuple[float, float]:
    """The range interval ``width`` long that holds the most of the ranges ``r`` (the nearest such)."""
    s = np.sort(r)
    held = np.searchsorted(s, s + width, side="right") - np.arange(len(s))
    lo = float(s[int(np.argmax(held))])
    return lo, lo + width


def statistical_inliers(points: np.ndarray, k: int, std: float) -> np.ndarray:
    if len(points) <= k + 1:
        return np.ones(len(points), bool)
    d, _ = cKDTree(points).query(points, k=k + 1)
    mean_d = d[:, 1:].mean(axis=1)
    return mean_d <= mean_d.mean() + std * mean_d.std()


def cut_by_edge(box, k: Intrinsics, margin: float) -> tuple[bool, bool]:
    """Whether ``box`` is cut by the image's border (within ``margin`` pixels of it): (across, up
    and down). A cut side shows only part of its object: it bounds the object's apparent size
    from below, never from above."""
    x0, y0, x1, y1 = box
    return bool(x0 <= margin or x1 >= k.width - margin), bool(y0 <= margin or y1 >= k.height - margin)


def plausible_size(crop: Crop, box, k: Intrinsics, extent: float | None, ratio: tuple[float, float],
                   cut: tuple[bool, bool] = (False, False)) -> bool:
    """Whether the box, at the range of the points it was placed on, frames something of the
    class's size: a box around a distant object without depth returns of its own (beyond the
    sensor's range) that lands on a near occluder implies a tiny object, and one that lands on
    the far background a huge one. ``cut`` (:func:`cut_by_edge`): a box cut by the image's
    border shows a part of its object, which may be much larger than the part; only the test
    for too large an object applies to it."""
    if extent is None:
        return True
    x0, y0, x1, y1 = box
    z = float(np.median(crop.cam_range))
    implied = max((x1 - x0) / k.fx, (y1 - y0) / k.fy) * z
    return (any(cut) or ratio[0] * extent <= implied) and implied <= ratio[1] * extent


def within_reach(box, k: Intrinsics, extent: float | None, max_range: float, ratio: float,
                 cut: tuple[bool, bool] = (False, False)) -> bool:
    """Whether an object of the class's ``extent`` framed by ``box`` can lie within ``max_range``
    (decided from the box alone, before the depth image is decoded): at ``max_range`` the box's
    larger side must span at least ``ratio`` of the extent. A box cut by the image's border
    (``cut``, :func:`cut_by_edge`) may frame a part of a large object, however small the part:
    the box alone cannot place it beyond the range."""
    if extent is None or ratio <= 0 or any(cut):
        return True
    x0, y0, x1, y1 = box
    return max((x1 - x0) / k.fx, (y1 - y0) / k.fy) * max_range >= ratio * extent


def denoise(depth: np.ndarray, box, k: Intrinsics, cam_to_base: np.ndarray, cfg: DenoiseConfig,
            cls: str | None = None, sensor: DepthSensor | None = None,
            cut: tuple[bool, bool] = (False, False)) -> Crop | None:
    """The detection's cleaned points, or None when too few survive, the object lies beyond
    range, or the points cannot be an object of class ``cls`` (see :func:`plausible_size`).
    ``sensor``: the real depth camera the frame came from (see the module's note); ``cut``: the
    box's sides cut by the image's border (:func:`cut_by_edge`)."""
    crop = raw_points(depth, box, k, cam_to_base, cfg.max_points, sensor, cfg)
    crop = _select(crop, crop.points[:, 2] >= cfg.floor_z)
    if len(crop.cam_range) < cfg.min_points:
        return None
    # find the object first, then apply the range limit: cutting at range first would leave
    # whatever stands in front of a distant object to be taken for it
    for mask in object_clusters(crop, box, cfg.depth_gap, cfg.min_share, cfg.min_central, cfg.min_points,
                                min_extent=cfg.min_extent, open_objects=cfg.open_objects):
        placed = _object_points(_select(crop, mask), box, k, cfg, cls, sensor, cut)
        if placed is not None:
            return placed
    return None


def _object_points(crop: Crop, box, k: Intrinsics, cfg: DenoiseConfig, cls: str | None,
                   sensor: DepthSensor | None, cut: tuple[bool, bool] = (False, False)) -> Crop | None:
    """One candidate cluster's points cut to the object's depth, checked against the class's size
    and the range, cleaned of outliers; None when it cannot be the object."""
    extent = cfg.class_extent.get(cls) if cls else None
    if extent is not None and cfg.depth_trim > 0:
        # an object reaches no deeper than its size: the rest of its range cluster is a surface
        # that runs on without a gap (a wall seen at a grazing angle). Behind the object, the slab
        # one extent deep behind the nearest points is the object; a wall along the box's edge can
        # also run toward the camera, in front of it: then the slab where the points crowd most
        # holds more of the box's middle, and is taken instead
        width = cfg.depth_trim * extent
        keep = crop.cam_range <= float(np.percentile(crop.cam_range, 5)) + width
        if cfg.trim_densest:
            lo, hi = densest_window(crop.cam_range, width)
            dense = (crop.cam_range >= lo) & (crop.cam_range <= hi)
            central = central_mask(crop.pixels[:, 0], crop.pixels[:, 1], box)
            # ... when it lies mostly behind the nearest slab (the wall reaches the object's face
            # from in front); a slab that shares most of its points with the nearest one is the
            # object's own depth and what stands right behind it (an open umbrella's canopy before
            # a wall: 61 % shared on site 1's hallway umbrella)
            behind = np.count_nonzero(dense & keep) <= 0.5 * np.count_nonzero(dense)
            if behind and np.count_nonzero(dense & central) > np.count_nonzero(keep & central):
                keep = dense
        crop = _select(crop, keep)
    if len(crop.cam_range) < cfg.min_points or not plausible_size(crop, box, k, extent, cfg.size_ratio, cut):
        return None
    inside = crop.cam_range <= max_range_for(cfg, sensor)
    if inside.mean() < cfg.min_in_range:
        return None  # mostly beyond the range: the sliver left in range would misplace it
    crop = _select(crop, inside)
    if len(crop.cam_range) < cfg.min_points:
        return None
    crop = _select(crop, statistical_inliers(crop.points, cfg.outlier_k, cfg.outlier_std))
    return crop if len(crop.cam_range) >= cfg.min_points else None
