"""Site-layout training scenes: the sites' buildings with their objects shuffled.

Random scenes (:mod:`simulator.training_data`) teach the detector what the classes look
like, but the sites differ from them: long rooms, doors, counters and desks, site lighting,
objects small and far in a 320x240 image. These scenes close that gap without showing the
detector the arrangement it is measured on:

1. :func:`shuffled_site` keeps a site's walls, regions, floors and furniture and replaces its
   objects by new ones: random classes (cars only outdoors), random colours, jittered sizes,
   random places on the floor of a random region or on a furniture top, clear of walls,
   furniture and each other; sinks mostly set into a counter, front to the room, as the
   sites build them. None of the site's own objects (class, colour, place) is kept.
2. :func:`layout_views` renders camera views of that layout: most look at one of the new
   objects from 0.6-5 m (cars from further), the rest are random collision-free poses.
3. Boxes follow the evaluation's rule (``simulator.ground_truth``): an object
   counts when enough of it is visible and at least half of its projected box is in the image.
"""
from __future__ import annotations

import numpy as np

from shared.geometry import Pose2D
from shared.site import Site, SiteObject
from shared.vocabulary import COLORS, OBJECT_CLASSES
from simulator.ground_truth import ground_truth_boxes, site_camera
from simulator.meshes import NATURAL_SIZE
from simulator.shading import Lighting
from simulator.world import SimWorld

ON_TOP = ("cup", "keyboard", "laptop", "monitor", "microwave", "ball", "potted_plant")
OUTDOOR_ONLY = ("car",)
IN_COUNTER = ("sink",)
IN_COUNTER_SHARE = 0.7
Box = tuple[float, float, float, float]


def wall_segments(site: Site) -> np.ndarray:
    """The site's solid wall pieces as rows ``(ax, ay, bx, by, half thickness)``."""
    rows = [(*a, *b, w.thickness / 2) for w in site.walls for a, b in w.solid_segments()]
    return np.asarray(rows, float).reshape(-1, 5)


def _in_furniture(site: Site, xy: np.ndarray, margin: float) -> bool:
    for f in site.furniture:
        x, y, yaw = f.pose
        c, s = np.cos(yaw), np.sin(yaw)
        dx, dy = xy[0] - x, xy[1] - y
        u, v = c * dx + s * dy, -s * dx + c * dy
        if abs(u) < f.size[0] / 2 + margin and abs(v) < f.size[1] / 2 + margin:
            return True
    return False


def _wall_distance(walls: np.ndarray, xy: np.ndarray) -> float:
    """Distance from ``xy`` to the nearest wall surface (pieces of :func:`wall_segments`)."""
    a, d = walls[:, 0:2], walls[:, 2:4] - walls[:, 0:2]
    t = np.clip(np.einsum("ij,ij->i", xy - a, d) / np.maximum(np.einsum("ij,ij->i", d, d), 1e-9), 0.0, 1.0)
    return float(np.min(np.linalg.norm(xy - (a + t[:, None] * d), axis=1) - walls[:, 4]))


def _in_counter(counter, size: np.ndarray, walls: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, float] | None:
    """A place along ``counter``'s long side for a fixture of ``size`` (depth, width, height), front to the room."""
    L, W, _ = counter.size
    fx, fy, fyaw = counter.pose
    long_axis = 0 if L >= W else 1
    length = counter.size[long_axis]
    if length < size[1]:
        return None
    axis_yaw = fyaw + (0.0 if long_axis == 0 else np.pi / 2)
    u = rng.uniform(-length / 2 + size[1] / 2, length / 2 - size[1] / 2)
    xy = np.array([fx, fy]) + u * np.array([np.cos(axis_yaw), np.sin(axis_yaw)])
    normal = axis_yaw + np.pi / 2
    fronts = [normal, normal + np.pi]
    depth = min(L, W)
    reach = [_wall_distance(walls, xy + (depth / 2 + 0.3) * np.array([np.cos(a), np.sin(a)])) for a in fronts]
    yaw = fronts[int(np.argmax(reach))]
    return xy, float(np.arctan2(np.sin(yaw), np.cos(yaw)))


def _clear_of_walls(walls: np.ndarray, xy: np.ndarray, margin: float) -> bool:
    """Whether ``xy`` lies at least ``margin`` from every wall piece of :func:`wall_segments`."""
    return _wall_distance(walls, xy) >= margin


def shuffled_site(site: Site, rng: np.random.Generator, n_objects: tuple[int, int] = (25, 45)) -> Site:
    """The site with new, randomly drawn and placed objects (see the module docstring)."""
    outdoor = [r for r in site.regions if r.label == "parking_lot"]
    classes = [c for c in OBJECT_CLASSES if c not in OUTDOOR_ONLY or outdoor]
    walls = wall_segments(site)
    furniture = list(site.furniture)
    counters = [f for f in furniture if f.kind == "counter"]

    def by_area(regions):
        w = np.array([max(_polygon_area(r.polygon), 1e-3) for r in regions])
        return regions, w / w.sum()

    pools = {"outdoor": by_area(outdoor) if outdoor else None, "any": by_area(list(site.regions))}
    placed: list[tuple[np.ndarray, float]] = []
    tops: list[tuple[np.ndarray, float]] = []
    objects: list[SiteObject] = []
    for k in range(int(rng.integers(*n_objects))):
        cls = str(rng.choice(classes))
        size = np.asarray(NATURAL_SIZE[cls]) * rng.uniform(0.85, 1.15) * rng.uniform(0.93, 1.07, 3)
        r = 0.5 * float(np.hypot(size[0], size[1]))
        yaw = float(rng.uniform(-np.pi, np.pi))
        pos, z = None, 0.0
        if cls in IN_COUNTER and counters and rng.random() < IN_COUNTER_SHARE:
            for _ in range(6):
                placed_in = _in_counter(counters[int(rng.integers(len(counters)))], size, walls, rng)
                if placed_in is not None and all(np.linalg.norm(placed_in[0] - q) > r + rq for q, rq in tops):
                    pos, yaw = placed_in
                    tops.append((pos, r))
                    break
        if pos is None and cls in ON_TOP and furniture and rng.random() < 0.5:
            f = furniture[int(rng.integers(len(furniture)))]
            L, W, H = f.size
            fx, fy, fyaw = f.pose
            c, s = np.cos(fyaw), np.sin(fyaw)
            for _ in range(6):
                du = rng.uniform(-L / 2 + r, L / 2 - r) if L > 2 * r else 0.0
                dv = rng.uniform(-W / 2 + r, W / 2 - r) if W > 2 * r else 0.0
                xy = np.array([fx + c * du - s * dv, fy + s * du + c * dv])
                if all(np.linalg.norm(xy - q) > r + rq for q, rq in tops):
                    pos, z = xy, f.z + H
                    tops.append((xy, r))
                    break
        if pos is None:
            pool, weights = pools["outdoor" if cls in OUTDOOR_ONLY else "any"]
            for _ in range(30):
                region = pool[int(rng.choice(len(pool), p=weights))]
                poly = np.asarray(region.polygon, float)
                xy = rng.uniform(poly.min(0), poly.max(0))
                if (site.region_at(xy) is region and _clear_of_walls(walls, xy, r + 0.1)
                        and not _in_furniture(site, xy, r + 0.05)
                        and all(np.linalg.norm(xy - q) > r + rq + 0.1 for q, rq in placed)):
                    pos = xy
                    placed.append((xy, r))
                    break
        if pos is None:
            continue
        color = "red" if cls == "fire_extinguisher" and rng.random() < 0.7 else str(rng.choice(COLORS))
        objects.append(SiteObject(id=f"layout_{cls}_{k:02d}", cls=cls, color=color, pose=[float(pos[0]), float(pos[1]), yaw],
                                  z=float(z), size=[float(v) for v in size]))
    return site.model_copy(update={"objects": objects})


def _polygon_area(poly) -> float:
    p = np.asarray(poly, float)
    return 0.5 * abs(float(np.dot(p[:, 0], np.roll(p[:, 1], 1)) - np.dot(p[:, 1], np.roll(p[:, 0], 1))))


def _view_pose(site: Site, walls: np.ndarray, rng: np.random.Generator, target: SiteObject | None) -> Pose2D | None:
    if target is None:
        x0, y0, x1, y1 = site.bounds
        xy = rng.uniform([x0, y0], [x1, y1])
        yaw = float(rng.uniform(-np.pi, np.pi))
    else:
        far = 9.0 if target.cls == "car" else 5.0
        d = float(rng.uniform(0.6 if target.cls != "car" else 3.0, far))
        a = float(rng.uniform(-np.pi, np.pi))
        xy = np.asarray(target.pose[:2]) - d * np.array([np.cos(a), np.sin(a)])
        yaw = a + float(rng.normal(0.0, 0.3))
    if site.region_at(xy) is None or not _clear_of_walls(walls, xy, 0.35) or _in_furniture(site, xy, 0.3):
        return None
    if any(np.linalg.norm(xy - np.asarray(o.pose[:2])) < 0.5 * float(np.hypot(*o.size[:2])) + 0.3
           for o in site.objects if o.z == 0.0):
        return None
    return Pose2D(float(xy[0]), float(xy[1]), float(np.arctan2(np.sin(yaw), np.cos(yaw))))


def layout_views(site: Site, rng: np.random.Generator, views: int, scale: float = 0.5,
                 aimed: float = 0.8) -> list[tuple[np.ndarray, list[tuple[str, Box]]]]:
    """Shuffle ``site`` once and render ``views`` colour images of it with their object boxes."""

    layout = shuffled_site(site, rng)
    world = SimWorld.from_site(layout)
    camera = site_camera(scale)
    if rng.random() < 0.5:
        camera.lighting = Lighting.random(rng)
    walls = wall_segments(layout)
    out = []
    for _ in range(50 * views):
        if len(out) >= views:
            break
        aim = layout.objects and rng.random() < aimed
        pose = _view_pose(layout, walls, rng, layout.objects[int(rng.integers(len(layout.objects)))] if aim else None)
        if pose is None:
            continue
        frame, truth = camera.render(world, pose, rng)
        boxes, _ = ground_truth_boxes(world, camera, pose, truth.ids)
        out.append((frame.color, boxes))
    return out
