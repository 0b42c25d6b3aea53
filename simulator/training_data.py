"""Randomised scenes for training the object detector.

:func:`random_training_sample` draws a scene in front of a robot-height camera (a random
subset of the object classes with jittered colours, sizes and poses 0.5-6 m away, some on
tables, distractor boxes, random floor/wall colours and textures, indoor or outdoor, random
lighting and sensor noise), renders it at the given resolution with one ray cast, and
returns the colour image and the visible objects' ground truth taken from the per-pixel
object-id image: ``[(cls, (x0, y0, x1, y1)), ...]`` in pixels, ``x1``/``y1`` exclusive.
Objects with fewer than ``MIN_PIXELS`` visible pixels, or whose projected box lies mostly
outside the image (heavy truncation), are left out.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from shared.camera import D435, Intrinsics, camera_extrinsics
from shared.vocabulary import COLORS, OBJECT_CLASSES
from simulator.meshes import NATURAL_SIZE
from simulator.palette import instance_rgb
from simulator.rays import camera_rays
from simulator.scene import ASPHALT, GRAIN, PLAIN, PLANKS, PLASTER, TILES, SceneBuilder
from simulator.shading import Lighting, shade, to_uint8

MIN_PIXELS = 30
MIN_INSIDE_FRACTION = 0.5  # of the projected box that must lie inside the image
ON_TABLE = ("cup", "keyboard", "laptop", "monitor", "microwave", "ball", "potted_plant")
DISTANCE = {"car": (3.5, 10.0), "refrigerator": (1.5, 6.0), "bench": (1.5, 6.0), "umbrella": (1.0, 6.0)}
Box = tuple[float, float, float, float]


@dataclass
class TrainingSample:
    image: np.ndarray                      # (H, W, 3) uint8 RGB
    labels: list[tuple[str, Box]]          # visible objects
    ids: np.ndarray                        # (H, W) int: object index, -1 background
    depth: np.ndarray                      # (H, W) float32 z-depth in m (inf: no hit)
    classes: list[str]                     # class of each object index


def _rand_rgb(rng: np.random.Generator, lo: float = 0.15, hi: float = 0.9) -> np.ndarray:
    return rng.uniform(lo, hi, 3).astype(np.float32) * rng.uniform(0.6, 1.0)


def _add_table(b: SceneBuilder, rng: np.random.Generator, x: float, y: float
               ) -> tuple[np.ndarray, float, float, tuple[float, float]]:
    """A table (top + 4 legs) or counter; returns (centre xy, yaw, top height, top size)."""
    L, W, H = rng.uniform(0.8, 1.6), rng.uniform(0.55, 0.9), rng.uniform(0.68, 0.92)
    yaw = rng.uniform(-0.4, 0.4) + (np.pi / 2 if rng.random() < 0.5 else 0)
    col = _rand_rgb(rng, 0.2, 0.85)
    counter = rng.random() < 0.3
    if counter:  # a solid counter/cabinet
        b.add_box((x, y), yaw, (L, W, H), 0.0, col, PLANKS if rng.random() < 0.5 else GRAIN)
    else:
        b.add_box((x, y), yaw, (L, W, 0.04), H - 0.04, col, PLANKS if rng.random() < 0.5 else GRAIN)
        c, s = np.cos(yaw), np.sin(yaw)
        for dx in (-L / 2 + 0.05, L / 2 - 0.05):
            for dy in (-W / 2 + 0.05, W / 2 - 0.05):
                b.add_box((x + c * dx - s * dy, y + s * dx + c * dy), yaw, (0.05, 0.05, H - 0.04), 0.0, col * 0.7)
    return np.array([x, y]), yaw, H, (L, W)


def _project_box(corners: np.ndarray, cam_from_world: np.ndarray, intr: Intrinsics) -> Box | None:
    p = np.einsum("ij,kj->ik", corners, cam_from_world[:3, :3]) + cam_from_world[:3, 3]
    if np.any(p[:, 2] < 0.05):
        return None
    u = intr.fx * p[:, 0] / p[:, 2] + intr.cx
    v = intr.fy * p[:, 1] / p[:, 2] + intr.cy
    return float(u.min()), float(v.min()), float(u.max()), float(v.max())


def _inside_fraction(box: Box | None, intr: Intrinsics) -> float:
    if box is None:
        return 0.0
    x0, y0, x1, y1 = box
    area = max(x1 - x0, 1e-6) * max(y1 - y0, 1e-6)
    cx0, cy0, cx1, cy1 = max(x0, 0), max(y0, 0), min(x1, intr.width), min(y1, intr.height)
    return max(cx1 - cx0, 0) * max(cy1 - cy0, 0) / area


def _box_corners(xy, yaw: float, z: float, size) -> np.ndarray:
    sx, sy, sz = size
    c, s = np.cos(yaw), np.sin(yaw)
    out = []
    for dx in (-sx / 2, sx / 2):
        for dy in (-sy / 2, sy / 2):
            for dz in (0.0, sz):
                out.append([xy[0] + c * dx - s * dy, xy[1] + s * dx + c * dy, z + dz])
    return np.asarray(out)


def render_training_scene(rng: np.random.Generator, intrinsics: Intrinsics = D435.scaled(0.5)) -> TrainingSample:
    """Draw, render and label one randomised scene (see the module docstring)."""
    intr = intrinsics
    b = SceneBuilder()
    floor_tex = rng.choice([TILES, PLANKS, ASPHALT, PLAIN, PLASTER])
    b.add_polygon([[-3, -15], [25, -15], [25, 15], [-3, 15]], 0.0, _rand_rgb(rng, 0.1, 0.85), int(floor_tex),
                  float(rng.uniform(0.5, 1.8)))
    indoor = rng.random() < 0.7
    if indoor:
        back, side = rng.uniform(4.5, 12.0), rng.uniform(2.5, 6.5)
        wall_h = rng.uniform(2.4, 3.2)
        wall_col = _rand_rgb(rng, 0.35, 0.95)
        wtex = int(rng.choice([PLASTER, PLAIN, PLANKS, TILES]))
        b.add_slab((back, -side - 1), (back, side + 1), 0.1, 0, wall_h, wall_col, wtex)
        for sgn in (-1, 1):
            if rng.random() < 0.8:
                b.add_slab((-2, sgn * side), (back, sgn * side), 0.1, 0, wall_h,
                           wall_col * rng.uniform(0.8, 1.1), wtex)
        if rng.random() < 0.6:
            b.add_polygon([[-3, -side - 1], [back + 1, -side - 1], [back + 1, side + 1], [-3, side + 1]], wall_h,
                          _rand_rgb(rng, 0.6, 0.95), PLASTER, 2.0, kind="ceiling")
    else:
        for _ in range(rng.integers(0, 4)):  # distant buildings
            b.add_box((rng.uniform(12, 22), rng.uniform(-14, 14)), rng.uniform(0, np.pi), (rng.uniform(3, 8), rng.uniform(3, 8),
                      rng.uniform(3, 9)), 0.0, _rand_rgb(rng, 0.3, 0.9), PLASTER, 2.0, kind="building")

    height = rng.uniform(0.35, 0.6)
    pitch = rng.uniform(-0.06, 0.14)
    world_from_cam = camera_extrinsics(height=height, forward=0.0, pitch=pitch)
    tan_half = intr.width / 2 / intr.fx

    occupied: list[tuple[float, float, float]] = []  # (x, y, radius) footprints on the floor

    def free(x: float, y: float, r: float) -> bool:
        return all(np.hypot(x - ox, y - oy) > r + orr for ox, oy, orr in occupied)

    tables = []
    for _ in range(rng.choice([0, 1, 1, 2])):
        x = rng.uniform(1.3, 4.5)
        y = x * tan_half * rng.uniform(-0.9, 0.9)
        if free(x, y, 0.8):
            tables.append(_add_table(b, rng, x, y))
            occupied.append((x, y, 0.8))
    for _ in range(rng.integers(0, 5)):  # distractor boxes (not an object class)
        x = rng.uniform(1.5, 9.0)
        y = x * tan_half * rng.uniform(-1.2, 1.2)
        s = rng.uniform(0.15, 0.35 + 0.1 * x, 3) * np.array([1, 1, 1.3])
        if free(x, y, 0.5 * max(s[0], s[1])):
            b.add_box((x, y), rng.uniform(0, np.pi), s, 0.0, _rand_rgb(rng, 0.05, 0.95),
                      int(rng.choice([PLAIN, GRAIN, PLANKS])), kind="distractor")
            occupied.append((x, y, 0.5 * max(s[0], s[1])))

    n_obj = int(rng.integers(2, 8))
    classes = list(rng.choice(OBJECT_CLASSES, size=n_obj, replace=True))
    placed: list[tuple[str, np.ndarray, float, float, np.ndarray]] = []  # cls, xy, yaw, z, size
    table_slots: list[tuple[float, float, float]] = []
    for cls in classes:
        size = np.asarray(NATURAL_SIZE[cls]) * rng.uniform(0.85, 1.15) * rng.uniform(0.93, 1.07, 3)
        yaw = rng.uniform(-np.pi, np.pi)
        r = 0.5 * float(np.hypot(size[0], size[1]))
        if cls in ON_TABLE and tables and rng.random() < 0.65:
            (cxy, tyaw, th, (L, W)) = tables[rng.integers(len(tables))]
            c, s = np.cos(tyaw), np.sin(tyaw)
            for _ in range(6):
                dx, dy = rng.uniform(-L / 2 + r, L / 2 - r) if L > 2 * r else 0.0, \
                    rng.uniform(-W / 2 + r, W / 2 - r) if W > 2 * r else 0.0
                x, y = cxy[0] + c * dx - s * dy, cxy[1] + s * dx + c * dy
                if all(np.hypot(x - ox, y - oy) > r + orr for ox, oy, orr in table_slots):
                    table_slots.append((x, y, r))
                    placed.append((cls, np.array([x, y]), yaw, th, size))
                    break
            continue
        lo, hi = DISTANCE.get(cls, (0.5, 6.0))
        for _ in range(8):
            x = rng.uniform(lo, hi)
            y = x * tan_half * rng.uniform(-1.05, 1.05)
            if free(x, y, r):
                occupied.append((x, y, r))
                placed.append((cls, np.array([x, y]), yaw, 0.0, size))
                break

    for i, (cls, xy, yaw, z, size) in enumerate(placed):
        if cls == "fire_extinguisher" and rng.random() < 0.7:
            color = "red"
        else:
            color = str(rng.choice(COLORS))
        b.add_object(cls, size, yaw, (xy[0], xy[1], z), instance_rgb(color, rng), i)

    scene = b.build()
    rays = camera_rays(intr, world_from_cam)
    hits = scene.cast(rays, nthreads=1)
    light = Lighting.random(rng)
    if not indoor:
        light.sun = max(light.sun, 0.55)
    col = shade(scene, hits, rays[:, :3], rays[:, 3:], light, rng)
    image = to_uint8(col, intr.height, intr.width)
    if rng.random() < 0.3:
        image = cv2.GaussianBlur(image, (0, 0), rng.uniform(0.4, 0.9))
    ids = scene.object_ids(hits).reshape(intr.height, intr.width)

    cam_from_world = np.linalg.inv(world_from_cam)
    labels: list[tuple[str, Box]] = []
    present = np.unique(ids[ids >= 0])
    for i in present:
        ys, xs = np.nonzero(ids == i)
        if len(xs) < MIN_PIXELS:
            continue
        cls, xy, yaw, z, size = placed[int(i)]
        full = _project_box(_box_corners(xy, yaw, z, size), cam_from_world, intr)
        if _inside_fraction(full, intr) < MIN_INSIDE_FRACTION:
            continue
        labels.append((cls, (float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1))))
    return TrainingSample(image=image, labels=labels, ids=ids, depth=hits.t.reshape(intr.height, intr.width),
                          classes=[p[0] for p in placed])


def random_training_sample(rng: np.random.Generator, intrinsics: Intrinsics = D435.scaled(0.5)
                           ) -> tuple[np.ndarray, list[tuple[str, tuple[float, float, float, float]]]]:
    """An RGB uint8 image (H, W, 3) of a randomised scene and its visible objects
    ``[(cls, (x0, y0, x1, y1))]`` in pixels (``x1``, ``y1`` exclusive)."""
    s = render_training_scene(rng, intrinsics)
    return s.image, s.labels
