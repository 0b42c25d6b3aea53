"""TUM-layout RGB-D folders as other cameras would write them, rendered by the simulator with
known intrinsics and true object positions (for ``tests/test_other_cameras.py`` and the figures in
the issue-28 check). Nothing here is committed as images: folders are written at test time."""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from shared.camera import Intrinsics
from shared.geometry import Pose2D
from shared.site import load_site, site_path
from simulator.rgbd import CameraConfig, RGBDCamera
from simulator.world import SimWorld


@dataclass(frozen=True)
class Camera:
    name: str
    width: int
    height: int
    fx: float
    depth_scale: float  # units per metre written into the PNGs

    @property
    def intrinsics(self) -> Intrinsics:
        return Intrinsics(self.width, self.height, self.fx, self.fx, self.width / 2 - 0.5, self.height / 2 - 0.5)


CAMERAS = (Camera("kinect-like", 640, 480, 525.0, 5000.0),
           Camera("d415-like", 848, 480, 420.0, 1000.0),
           Camera("azure-like", 1280, 720, 910.0, 1000.0))

_WORLDS: dict[str, SimWorld] = {}


def world(site: str = "site1") -> SimWorld:
    if site not in _WORLDS:
        _WORLDS[site] = SimWorld.from_site(load_site(site_path(site)))
    return _WORLDS[site]


def object_views(w: SimWorld, distance: float = 2.0, k: int = 3, probe: Intrinsics | None = None) -> list[Pose2D]:
    """``k`` robot poses, each ``distance`` from one object and facing it, that see the most objects
    (probed at low resolution: an object counts from 40 probe pixels); objects already seen are skipped."""
    probe = probe or Intrinsics(160, 120, 131.0, 131.0, 80.0, 60.0)
    cam = RGBDCamera(probe, config=CameraConfig.ideal())
    poses: list[Pose2D] = []
    seen: set[int] = set()
    for i, o in enumerate(w.site.objects):
        if i in seen:
            continue
        x, y, _ = o.pose
        best = None
        for a in np.linspace(0, 2 * np.pi, 8, endpoint=False):
            p = Pose2D(x + distance * np.cos(a), y + distance * np.sin(a), float(a + np.pi))
            if w.label_at((p.x, p.y)) is None:
                continue
            _, gt = cam.render(w, p, color=False)
            idx, n = np.unique(gt.ids[gt.ids >= 0], return_counts=True)
            vis = {int(j) for j, c in zip(idx, n) if c >= 40}
            if i in vis and (best is None or len(vis) > len(best[0])):
                best = (vis, p)
        if best and len(best[0]) >= 2:
            poses.append(best[1])
            seen |= best[0]
        if len(poses) == k:
            break
    return poses


def true_centres(w: SimWorld, cam: RGBDCamera, pose: Pose2D, ids: np.ndarray, min_px: int) -> dict[int, tuple[str, np.ndarray]]:
    """The visible objects' true box centres in the camera's optical frame (x right, y down, z forward)."""
    cam_from_world = np.linalg.inv(cam.world_from_camera(pose))
    out = {}
    for i, n in zip(*np.unique(ids[ids >= 0], return_counts=True)):
        if n < min_px:
            continue
        o = w.site.objects[int(i)]
        c = np.array([o.pose[0], o.pose[1], o.z + o.size[2] / 2, 1.0])
        out[int(i)] = (o.cls, (cam_from_world @ c)[:3])
    return out


def write_folder(root: Path, camera: Camera, poses: list[Pose2D], *, groundtruth: bool = True,
                 camera_file: dict | None = None, depth_of=None, seed: int = 0) -> dict:
    """A TUM-layout folder (rgb.txt, depth.txt, rgb/, depth/, optional groundtruth.txt and camera.json)
    of the views ``poses``; returns ``{"frames": [(colour, depth, {index: (class, centre)}, true id image)], ...}``.
    ``depth_of`` maps the true depth (metres, float; 0 = none) to the stored uint16 image."""
    w = world()
    cam = RGBDCamera(camera.intrinsics)
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    rng = np.random.default_rng(seed)
    rgb_lines, depth_lines, gt_lines, frames = [], [], [], []
    for j, pose in enumerate(poses):
        f, gt = cam.render(w, pose, rng)
        metres = f.depth.astype(np.float64) * f.depth_scale
        stored = depth_of(metres) if depth_of else np.clip(np.rint(metres * camera.depth_scale), 0, 65535).astype(np.uint16)
        t = f"{1.0 + j / 30:.6f}"
        cv2.imwrite(str(root / "rgb" / f"{t}.png"), cv2.cvtColor(f.color, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(root / "depth" / f"{t}.png"), stored)
        rgb_lines.append(f"{t} rgb/{t}.png")
        depth_lines.append(f"{t} depth/{t}.png")
        wc = cam.world_from_camera(pose)
        qx, qy, qz, qw = _quaternion(wc[:3, :3])
        gt_lines.append(f"{t} {wc[0, 3]:.4f} {wc[1, 3]:.4f} {wc[2, 3]:.4f} {qx:.6f} {qy:.6f} {qz:.6f} {qw:.6f}")
        frames.append((root / "rgb" / f"{t}.png", root / "depth" / f"{t}.png",
                       true_centres(w, cam, pose, gt.ids, 20), gt.ids))
    (root / "rgb.txt").write_text("# timestamp filename\n" + "\n".join(rgb_lines) + "\n")
    (root / "depth.txt").write_text("# timestamp filename\n" + "\n".join(depth_lines) + "\n")
    if groundtruth:
        (root / "groundtruth.txt").write_text("# timestamp tx ty tz qx qy qz qw\n" + "\n".join(gt_lines) + "\n")
    if camera_file is None:
        k = camera.intrinsics
        camera_file = {"name": camera.name, "intrinsics": {"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy},
                       "depth_scale": camera.depth_scale, "depth_range": {"min": 0.2, "max": 8.0}}
    if camera_file:
        (root / "camera.json").write_text(json.dumps(camera_file))
    return {"frames": frames, "camera": camera}


def placement_errors(objects: list[dict], truth: dict, ids: np.ndarray) -> tuple[list[float], int]:
    """(the distance from each placed object's ``camera_xyz`` to the true centre of the object that
    covers most of its box, same class; the number of placed objects whose box covers no object of
    their class: false detections, no position to compare)."""
    errs, false = [], 0
    for o in objects:
        x0, y0, x1, y1 = (round(v) for v in o["box"])
        inside = ids[max(y0, 0):y1, max(x0, 0):x1]
        same = [(int((inside == i).sum()), i) for i, (cls, _) in truth.items() if cls == o["class"]]
        same = [s for s in same if s[0] > 0]
        if not same:
            false += 1
            continue
        errs.append(float(np.linalg.norm(np.asarray(o["camera_xyz"]) - truth[max(same)[1]][1])))
    return errs, false


def object_under(box, ids: np.ndarray, site):
    """The site object that covers most of a detection's box in the true id image."""
    x0, y0, x1, y1 = (round(v) for v in box)
    inside = ids[y0:y1, x0:x1]
    idx, n = np.unique(inside[inside >= 0], return_counts=True)
    return site.objects[int(idx[np.argmax(n)])]


def _quaternion(r: np.ndarray) -> tuple[float, float, float, float]:
    from scipy.spatial.transform import Rotation
    return tuple(float(v) for v in Rotation.from_matrix(r).as_quat())
