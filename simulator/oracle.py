"""TEST AND EVALUATION ONLY — never used for a reported figure.

An oracle detector built from the simulator's ground truth (per-pixel object ids), and a
small renderer of known objects from known robot poses, so the stages, fusion and the
service can be tested before (and independently of) the trained detector. The oracle
knows the boxes of an image by the digest of its decoded pixels; its labels can be saved
to a JSON file so a worker process can load them (``--detector oracle:<file>``).
"""
from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shared.camera import D435, DEFAULT_EXTRINSICS, Intrinsics
from shared.detection import Detection
from shared.geometry import Pose2D
from shared.vocabulary import OBJECT_CLASSES
from simulator.meshes import NATURAL_SIZE
from simulator.palette import instance_rgb
from simulator.rays import camera_rays
from simulator.scene import PLASTER, TILES, SceneBuilder
from simulator.shading import Lighting, shade, to_uint8


def image_digest(rgb: np.ndarray) -> str:
    return hashlib.blake2b(np.ascontiguousarray(rgb).tobytes(), digest_size=12).hexdigest()


class OracleDetector:
    """Ground-truth boxes looked up by image digest (unknown images: no detections)."""

    classes: tuple[str, ...] = OBJECT_CLASSES

    def __init__(self, labels: dict[str, list[tuple[str, tuple[float, float, float, float]]]] | None = None):
        self.labels = dict(labels or {})

    def register(self, rgb: np.ndarray, labels: Iterable[tuple[str, Sequence[float]]]) -> None:
        self.labels[image_digest(rgb)] = [(c, tuple(float(v) for v in b)) for c, b in labels]

    def detect(self, image: np.ndarray, classes: Iterable[str] | None = None) -> list[Detection]:
        wanted = None if classes is None else set(classes)
        return [Detection(c, 1.0, b) for c, b in self.labels.get(image_digest(image), [])
                if wanted is None or c in wanted]

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps({k: [[c, list(b)] for c, b in v] for k, v in self.labels.items()}))

    @staticmethod
    def load(path: str | Path) -> "OracleDetector":
        data = json.loads(Path(path).read_text())
        return OracleDetector({k: [(c, tuple(b)) for c, b in v] for k, v in data.items()})


def boxes_from_ids(ids: np.ndarray, classes: Sequence[str], min_pixels: int = 30) -> list[tuple[str, tuple]]:
    out = []
    for i in np.unique(ids[ids >= 0]):
        ys, xs = np.nonzero(ids == i)
        if len(xs) >= min_pixels:
            out.append((classes[int(i)], (float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1))))
    return out


@dataclass(frozen=True)
class TestObject:
    cls: str
    color: str
    x: float
    y: float
    yaw: float = 0.0
    z: float = 0.0
    size: tuple[float, float, float] | None = None

    def true_size(self) -> tuple[float, float, float]:
        return self.size or NATURAL_SIZE[self.cls]

    def center(self) -> np.ndarray:
        return np.array([self.x, self.y, self.z + self.true_size()[2] / 2])


@dataclass
class RenderedView:
    rgb: np.ndarray
    depth: np.ndarray  # metres, 0 = no return
    labels: list[tuple[str, tuple]]
    pose: Pose2D


def render_views(objects: Sequence[TestObject], poses: Sequence[Pose2D], intrinsics: Intrinsics = D435,
                 extrinsics: np.ndarray = DEFAULT_EXTRINSICS, room: float = 8.0, seed: int = 0) -> list[RenderedView]:
    """Render ``objects`` on a floor inside a square room of side ``room`` from each robot pose."""

    rng = np.random.default_rng(seed)
    b = SceneBuilder()
    h = room / 2
    b.add_polygon([[-h, -h], [h, -h], [h, h], [-h, h]], 0.0, np.array([0.55, 0.52, 0.5], np.float32), TILES)
    for a, c in (((-h, -h), (h, -h)), ((h, -h), (h, h)), ((h, h), (-h, h)), ((-h, h), (-h, -h))):
        b.add_slab(a, c, 0.1, 0.0, 2.5, np.array([0.8, 0.8, 0.76], np.float32), PLASTER)
    for i, o in enumerate(objects):
        b.add_object(o.cls, o.true_size(), o.yaw, (o.x, o.y, o.z), instance_rgb(o.color, rng), i)
    scene = b.build()
    classes = [o.cls for o in objects]
    out = []
    for p in poses:
        world_from_cam = p.matrix4() @ extrinsics
        rays = camera_rays(intrinsics, world_from_cam)
        hits = scene.cast(rays, nthreads=1)
        rgb = to_uint8(shade(scene, hits, rays[:, :3], rays[:, 3:], Lighting(), rng), intrinsics.height, intrinsics.width)
        depth = np.where(hits.hit, hits.t, 0.0).reshape(intrinsics.height, intrinsics.width).astype(np.float32)
        ids = scene.object_ids(hits).reshape(intrinsics.height, intrinsics.width)
        out.append(RenderedView(rgb, depth, boxes_from_ids(ids, classes), p))
    return out
