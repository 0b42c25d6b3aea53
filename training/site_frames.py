"""Labelled frames rendered in the simulated sites (held apart from the random training scenes).

- :func:`route_frames`: the RGB-D camera frames of a drive along a site's route, with the
  true scene label of each frame (the robot's region) and its object boxes;
- :func:`random_pose_frames`: frames from random collision-free poses inside a site's
  regions (random heading), for learning the scene model without looking at the route.

Box ground truth follows :func:`simulator.ground_truth.ground_truth_boxes`.
"""
from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shared.geometry import Pose2D
from shared.site import load_site, site_path
from shared.vocabulary import OBJECT_CLASSES
from simulator.driver import route_trajectory
from simulator.ground_truth import Box, ground_truth_boxes, site_camera
from simulator.lidar import Lidar
from simulator.world import SimWorld


@dataclass
class SiteFrame:
    image: np.ndarray                 # (H, W, 3) uint8 RGB
    label: str | None                 # true scene label of the robot's position
    boxes: list[tuple[str, Box]]      # objects that count
    ignore: list[tuple[str, Box]]     # visible objects that neither count nor penalise
    pose: Pose2D
    seq: int = 0


def route_frames(site_name: str, scale: float = 0.5, every: int = 1, seed: int = 0, start: int = 0,
                 stop: int | None = None, limit: int | None = None, reverse: bool = False) -> Iterator[SiteFrame]:
    """Every ``every``-th camera frame (the robot's camera runs at 5 Hz: every 2nd 10 Hz drive step)
    of a drive along the site's route, camera frames ``start`` to ``stop``. ``reverse``: the
    route driven backwards (last pose first, facing the other way), a different drive for
    validation."""

    site = load_site(site_path(site_name))
    world = SimWorld.from_site(site)
    camera = site_camera(scale)
    rng = np.random.default_rng([seed, 3])
    camera_poses = route_trajectory(site)[::2]
    if reverse:
        camera_poses = [Pose2D(p.x, p.y, float(np.arctan2(np.sin(p.yaw + np.pi), np.cos(p.yaw + np.pi))))
                        for p in camera_poses[::-1]]
    for n, k in enumerate(range(start, len(camera_poses) if stop is None else stop, every)):
        if limit is not None and n >= limit:
            return
        pose = camera_poses[k]
        frame, truth = camera.render(world, pose, rng)
        boxes, ignore = ground_truth_boxes(world, camera, pose, truth.ids)
        yield SiteFrame(frame.color, truth.label, boxes, ignore, pose, 2 * k)


SCENE_POSES = Path(__file__).resolve().parents[1] / "corpus" / "scene_poses.json"


def scene_training_poses(site_name: str, path: Path = SCENE_POSES) -> list[Pose2D] | None:
    """The random poses the shipped scene model was learned from (``corpus/scene_poses.json``:
    ``{site: [[x, y, yaw], ...]}``), or None for a site it does not list."""
    if not path.exists():
        return None
    import json
    listed = json.loads(path.read_text()).get(site_name)
    return [Pose2D(*map(float, p)) for p in listed] if listed else None


def random_pose_frames(site_name: str, n: int, seed: int = 0, scale: float = 0.5,
                       clearance: float = 0.5, per_region: bool = False,
                       poses: list[Pose2D] | None = None) -> Iterator[SiteFrame]:
    """``n`` frames from random poses inside the site's regions, at least ``clearance`` m from any wall.

    Poses are uniform over the site's area, so a small room gets few frames (site 1's storage
    room: 13 of 300). ``per_region``: the same number of frames in every scene label instead
    (``n`` split evenly, remainder to the first labels), the balance the scene model's uniform
    prior assumes, so a small room's co-occurrence and appearance statistics are estimated
    from as many frames as a large one's. ``poses``: render these instead of drawing ``n``
    (:func:`scene_training_poses`). The poses are drawn from a random stream of their own, so
    a change in how frames are rendered does not move them."""

    site = load_site(site_path(site_name))
    world = SimWorld.from_site(site)
    camera = site_camera(scale)
    render_rng = np.random.default_rng([seed, 8])
    for k, pose in enumerate(poses if poses is not None else _random_poses(site, world, n, seed, clearance, per_region)):
        frame, truth = camera.render(world, pose, render_rng)
        boxes, ignore = ground_truth_boxes(world, camera, pose, truth.ids)
        yield SiteFrame(frame.color, truth.label, boxes, ignore, pose, k)


def _random_poses(site, world, n: int, seed: int, clearance: float, per_region: bool) -> Iterator[Pose2D]:
    lidar = Lidar()
    rng = np.random.default_rng([seed, 7])
    x0, y0, x1, y1 = site.bounds
    quota = None
    if per_region:
        labels = sorted({r.label for r in site.regions})
        quota = {lab: n // len(labels) + (i < n % len(labels)) for i, lab in enumerate(labels)}
    made = 0
    for _ in range(1000 * n if per_region else 100 * n):
        if made >= n:
            return
        pose = Pose2D(float(rng.uniform(x0, x1)), float(rng.uniform(y0, y1)), float(rng.uniform(-np.pi, np.pi)))
        label = site.label_at((pose.x, pose.y))
        if label is None or (quota is not None and quota[label] <= 0):
            continue
        ranges = lidar.scan(world, pose, rng).ranges
        if np.nanmin(np.where(np.isfinite(ranges), ranges, np.inf)) < clearance:
            continue
        yield pose
        made += 1
        if quota is not None:
            quota[label] -= 1


def save_frames(path, frames: list[SiteFrame]) -> None:
    """Cache rendered site frames in one compressed npz."""
    def flat(key):
        counts = [len(getattr(f, key)) for f in frames]
        cls = [OBJECT_CLASSES.index(c) for f in frames for c, _ in getattr(f, key)]
        box = [b for f in frames for _, b in getattr(f, key)]
        return np.asarray(counts, np.int32), np.asarray(cls, np.int16), np.asarray(box, np.float32).reshape(-1, 4)
    bc, bl, bb = flat("boxes")
    ic, il, ib = flat("ignore")
    tmp = str(path) + ".tmp.npz"
    np.savez_compressed(tmp, images=np.stack([f.image for f in frames]),
                        labels=np.asarray([f.label or "" for f in frames]),
                        poses=np.asarray([[f.pose.x, f.pose.y, f.pose.yaw] for f in frames]),
                        seqs=np.asarray([f.seq for f in frames]), box_counts=bc, box_cls=bl, box_xyxy=bb,
                        ign_counts=ic, ign_cls=il, ign_xyxy=ib)
    import os
    os.replace(tmp, path)


def load_frames(path) -> list[SiteFrame]:
    with np.load(path) as z:
        d = {k: z[k] for k in z.files}
    def unflat(prefix):
        starts = np.concatenate([[0], np.cumsum(d[f"{prefix}_counts"])])
        return [[(OBJECT_CLASSES[c], tuple(float(v) for v in b)) for c, b in
                 zip(d[f"{prefix}_cls"][a:e], d[f"{prefix}_xyxy"][a:e])] for a, e in zip(starts[:-1], starts[1:])]
    boxes, ignore = unflat("box"), unflat("ign")
    return [SiteFrame(d["images"][i], str(d["labels"][i]) or None, boxes[i], ignore[i], Pose2D(*d["poses"][i]),
                      int(d["seqs"][i])) for i in range(len(d["images"]))]


def render_site_task(task: tuple) -> str:
    """(site, kind 'route'|'reverse'|'random', n_or_every, seed, out path, niceness[, scale[, per_region[, poses]]])
    → out path; run in a spawned worker. ``scale``: of 640x480 (default 0.5); ``per_region``, ``poses``
    ([[x, y, yaw], ...]): see :func:`random_pose_frames`."""
    import os
    site, kind, n, seed, out, niceness = task[:6]
    scale = task[6] if len(task) > 6 else 0.5
    per_region = bool(task[7]) if len(task) > 7 else False
    poses = [Pose2D(*p) for p in task[8]] if len(task) > 8 and task[8] is not None else None
    os.nice(niceness)
    if kind in ("route", "reverse"):
        frames = list(route_frames(site, scale=scale, every=n, seed=seed, reverse=kind == "reverse"))
    else:
        frames = list(random_pose_frames(site, n, seed=seed, scale=scale, per_region=per_region, poses=poses))
    save_frames(out, frames)
    return out
