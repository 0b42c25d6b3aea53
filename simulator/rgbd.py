"""A RealSense-D435-style RGB-D camera rendered by ray casting a :class:`SimWorld`.

``RGBDCamera.render(world, pose, rng)`` returns ``(RGBDFrame, GroundTruth)``: the frame is
what a real sensor gives (colour uint8 RGB, depth uint16 millimetres with 0 = no return,
intrinsics, camera-to-base extrinsics); the ground truth (true pose, per-pixel object index,
true region label) is kept apart for tests, training and evaluation only.

Depth model: the z-depth of the first hit, Gaussian noise with standard deviation
``depth_noise * z**2`` (a stereo camera's error grows with the square of the distance),
quantised to millimetres, valid only within ``[depth_min, depth_max]``; returns are dropped
at depth discontinuities (edges), more often on dark surfaces, and at random (speckle).
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from pydantic import BaseModel, Field

from shared.camera import D435, DEFAULT_EXTRINSICS, Intrinsics
from shared.geometry import Pose2D
from shared.site import load_site, site_path
from simulator.kernels import NORMALS, depth_pixels
from simulator.rays import camera_rays
from simulator.shading import Lighting, shade_image
from simulator.world import OUTDOOR_LABELS, SimWorld


class CameraConfig(BaseModel):
    depth_min: float = Field(0.2, gt=0, description="nearest valid depth (m)")
    depth_max: float = Field(10.0, gt=0, description="farthest valid depth (m)")
    depth_noise: float = Field(0.0025, ge=0, description="depth std = depth_noise * z^2 (m)")
    edge_dropout: float = Field(0.5, ge=0, le=1, description="drop probability at depth discontinuities")
    dark_dropout: float = Field(0.3, ge=0, le=1, description="drop probability on dark surfaces (albedo < 0.12)")
    speckle_dropout: float = Field(0.003, ge=0, le=1, description="random drop probability")
    exposure_jitter: float = Field(0.04, ge=0, description="frame-to-frame auto-exposure variation")
    nthreads: int = Field(1, ge=0, description="ray-casting threads (0 = all cores)")
    coarse_to_fine: bool = Field(True, description="cast the even rows and columns, intersect the pixels between "
                                                   "samples on one triangle directly (about 2x faster; detail under "
                                                   "2 px between samples can be missed)")

    @staticmethod
    def ideal() -> "CameraConfig":
        """No noise and no dropouts (for geometry tests)."""
        return CameraConfig(depth_noise=0, edge_dropout=0, dark_dropout=0, speckle_dropout=0, exposure_jitter=0)


@dataclass
class RGBDFrame:
    color: np.ndarray        # (H, W, 3) uint8 RGB
    depth: np.ndarray        # (H, W) uint16 millimetres, 0 = no return
    intrinsics: Intrinsics
    extrinsics: np.ndarray   # 4x4 camera-to-base
    depth_scale: float = 0.001


@dataclass
class GroundTruth:
    pose: Pose2D             # true robot pose, site frame
    ids: np.ndarray          # (H, W) int16 object index (-1: no object); see SimWorld.object_ids
    label: str | None        # true scene label of the robot's position
    depth: np.ndarray | None = None  # (H, W) float32 noise-free z-depth (m), inf = no hit

    def object_pixels(self) -> dict[int, int]:
        """Visible pixel count per object index."""
        idx, counts = np.unique(self.ids[self.ids >= 0], return_counts=True)
        return {int(i): int(c) for i, c in zip(idx, counts)}


class RGBDCamera:
    def __init__(self, intrinsics: Intrinsics = D435, extrinsics: np.ndarray = DEFAULT_EXTRINSICS,
                 config: CameraConfig | None = None, lighting: Lighting | None = None):
        self.intrinsics = intrinsics
        self.extrinsics = np.asarray(extrinsics, float)
        self.config = config or CameraConfig()
        self.lighting = lighting or Lighting()

    def world_from_camera(self, pose: Pose2D) -> np.ndarray:
        return pose.matrix4() @ self.extrinsics

    def render(self, world: SimWorld, pose: Pose2D, rng: np.random.Generator | None = None,
               color: bool = True) -> tuple[RGBDFrame, GroundTruth]:
        """Render colour, depth and ground truth at robot pose ``pose`` (site frame).
        ``color=False`` skips shading (depth and ids only; the colour image is black)."""
        cfg, intr = self.config, self.intrinsics
        rng = rng if rng is not None else np.random.default_rng(0)
        rays = camera_rays(intr, self.world_from_camera(pose))
        h, w = intr.height, intr.width
        hits = (world.scene.cast_image(rays, h, w, nthreads=cfg.nthreads) if cfg.coarse_to_fine
                else world.scene.cast(rays, nthreads=cfg.nthreads))
        label = world.label_at((pose.x, pose.y))
        if color:
            light = self.lighting
            if cfg.exposure_jitter:
                light = replace(light, exposure=light.exposure * float(np.exp(rng.normal(0, cfg.exposure_jitter))))
            if label in OUTDOOR_LABELS:
                light = replace(light, sun=light.sun * 1.3, ambient=light.ambient * 1.15)
            img = shade_image(world.scene, hits, rays[:, :3], rays[:, 3:], light, rng, h, w)
        else:
            img = np.zeros((h, w, 3), np.uint8)
        z = hits.t.reshape(h, w)
        depth = self._depth(z, world, hits, rng)
        ids = world.scene.object_ids(hits).reshape(h, w).astype(np.int16)
        frame = RGBDFrame(color=img, depth=depth, intrinsics=intr, extrinsics=self.extrinsics.copy())
        return frame, GroundTruth(pose=pose, ids=ids, label=label, depth=z)

    def _depth(self, z: np.ndarray, world: SimWorld, hits, rng: np.random.Generator) -> np.ndarray:
        """The depth model (module docstring) by the compiled kernel; noise seeded from ``rng``."""

        cfg = self.config
        out = np.empty(z.shape, np.uint16)
        dark = (world.scene.dark[hits.tri] & hits.hit) if cfg.dark_dropout > 0 else np.zeros(z.size, bool)
        depth_pixels(np.ascontiguousarray(z, np.float32), dark, cfg.depth_min, cfg.depth_max, cfg.depth_noise,
                     cfg.edge_dropout, cfg.dark_dropout, cfg.speckle_dropout, NORMALS, int(rng.integers(1 << 30)), out)
        return out

    def _depth_reference(self, z: np.ndarray, world: SimWorld, hits, rng: np.random.Generator) -> np.ndarray:
        """The same depth model in numpy (the reference the kernel is tested against)."""
        cfg = self.config
        zn = z.astype(np.float32).copy()
        valid = np.isfinite(zn) & (zn >= cfg.depth_min) & (zn <= cfg.depth_max)
        zn[~valid] = 0
        if cfg.depth_noise > 0:
            zn += rng.standard_normal(zn.shape, dtype=np.float32) * np.float32(cfg.depth_noise) * zn * zn
            zn[(zn < cfg.depth_min) | (zn > cfg.depth_max)] = 0  # the sensor gates what it reports
        p_drop = np.full(z.shape, np.float32(cfg.speckle_dropout))
        if cfg.edge_dropout > 0:
            zf = np.where(np.isfinite(z), z, np.float32(1e3))
            jump = np.zeros(z.shape, bool)
            dx = np.abs(np.diff(zf, axis=1)) > 0.04 * np.minimum(zf[:, 1:], zf[:, :-1])
            dy = np.abs(np.diff(zf, axis=0)) > 0.04 * np.minimum(zf[1:, :], zf[:-1, :])
            jump[:, 1:] |= dx
            jump[:, :-1] |= dx
            jump[1:, :] |= dy
            jump[:-1, :] |= dy
            p_drop[jump] = max(cfg.edge_dropout, cfg.speckle_dropout)
        if cfg.dark_dropout > 0:
            dark = (world.scene.dark[hits.tri] & hits.hit).reshape(z.shape)
            p_drop[dark] = np.maximum(p_drop[dark], cfg.dark_dropout)
        drop = rng.random(z.shape, dtype=np.float32) < p_drop
        zn[drop] = 0
        mm = np.rint(zn * 1000.0)
        return np.clip(mm, 0, 65535).astype(np.uint16)


def warm_up() -> float:
    """Compile (or load from the on-disk cache) the camera's kernels by rendering one tiny frame of
    site 1 both ways; returns the seconds it took. ``scripts/setup.sh`` runs it, so that the first
    frame a process renders does not wait for the compiler."""
    import time

    t0 = time.perf_counter()
    site = load_site(site_path("site1"))
    world = SimWorld.from_site(site)
    for c2f in (True, False):
        cam = RGBDCamera(D435.scaled(0.05), config=CameraConfig(coarse_to_fine=c2f))
        cam.render(world, site.start, np.random.default_rng(0))
    return time.perf_counter() - t0


if __name__ == "__main__":
    print(f"camera kernels ready in {warm_up():.1f} s")
