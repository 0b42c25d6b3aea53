"""Shading in numpy from ray-cast hits: per-triangle albedo x procedural texture x
(ambient + Lambert sun + camera fill light) + a small specular lobe on objects, a sky
gradient where nothing is hit, then sensor effects (exposure, white balance, noise, gamma).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import cv2
import numpy as np

from simulator import kernels
from simulator.kernels import tone_curve
from simulator.scene import ASPHALT, GRAIN, PLAIN, PLANKS, PLASTER, TILES, Hits, RayScene


def _make_noise(seed: int = 12345, size: int = 256) -> np.ndarray:
    rng = np.random.default_rng(seed)
    n = rng.normal(0, 1, (size, size)).astype(np.float32)
    # blur a tiled copy so the texture wraps seamlessly
    n = cv2.GaussianBlur(np.tile(n, (3, 3)), (0, 0), 1.5)[size:2 * size, size:2 * size]
    return (n / (np.abs(n).max() + 1e-9)).astype(np.float32)


_NOISE = _make_noise()
_HASH = np.random.default_rng(99).uniform(-1, 1, 4096).astype(np.float32)


_NOISE_FLAT = _NOISE.ravel()


def _noise(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The wrapped noise tile at integer cell (u, v) (values truncated toward zero, as ``astype``)."""
    k = u.astype(np.int32) & 255
    k <<= 8
    k |= v.astype(np.int32) & 255
    return _NOISE_FLAT[k]


def _cell(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """A random value in [-1, 1] per integer cell (u, v)."""
    k = (u.astype(np.int64) * 73856093) ^ (v.astype(np.int64) * 19349663)
    return _HASH[k & 4095]


@dataclass
class Lighting:
    """Light and sensor settings for one image."""

    ambient: float = 0.38
    sun_dir: np.ndarray = field(default_factory=lambda: np.array([0.4, 0.3, 0.87]))  # towards the light
    sun: float = 0.55
    fill: float = 0.22
    specular: float = 0.18
    tint: np.ndarray = field(default_factory=lambda: np.ones(3, np.float32))
    exposure: float = 1.0
    noise: float = 0.012
    gamma: float = 1.0
    sky_horizon: np.ndarray = field(default_factory=lambda: np.array([0.80, 0.85, 0.90], np.float32))
    sky_zenith: np.ndarray = field(default_factory=lambda: np.array([0.35, 0.55, 0.85], np.float32))

    @staticmethod
    def random(rng: np.random.Generator) -> "Lighting":
        az, el = rng.uniform(0, 2 * np.pi), rng.uniform(0.3, 1.4)
        return Lighting(ambient=rng.uniform(0.22, 0.5),
                        sun_dir=np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)]),
                        sun=rng.uniform(0.3, 0.8), fill=rng.uniform(0.08, 0.32), specular=rng.uniform(0.0, 0.3),
                        tint=rng.uniform(0.88, 1.12, 3).astype(np.float32), exposure=rng.uniform(0.8, 1.25),
                        noise=rng.uniform(0.005, 0.035), gamma=rng.uniform(0.8, 1.25),
                        sky_horizon=rng.uniform(0.6, 0.95, 3).astype(np.float32),
                        sky_zenith=rng.uniform(0.3, 0.8, 3).astype(np.float32))


def texture_modulation(scene: RayScene, hits: Hits, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """A brightness factor per hit from the geometry's procedural texture."""
    g = np.maximum(hits.geometry, 0)
    kind = np.where(hits.hit, scene.texture[g], PLAIN)
    scale = scene.tex_scale[g]
    horizontal = np.abs(normals[:, 2]) > 0.7
    u = np.where(horizontal, points[:, 0], points[:, 0] + points[:, 1])
    v = np.where(horizontal, points[:, 1], points[:, 2])
    m = np.ones(len(u), np.float32)
    for k in np.flatnonzero(np.bincount(kind, minlength=1)):
        sel = kind == k
        uu, vv, s = u[sel], v[sel], scale[sel]
        if k == PLAIN:
            m[sel] = 1 + 0.03 * _noise(uu * 30, vv * 30)
        elif k == GRAIN:
            m[sel] = 1 + 0.05 * _noise(uu * 60, vv * 60)
        elif k == TILES:
            t = 0.5 * s
            a, b = uu / t, vv / t
            fu, fv = a % 1.0, b % 1.0
            grout = (np.minimum(fu, 1 - fu) < 0.03) | (np.minimum(fv, 1 - fv) < 0.03)
            checker = ((np.floor(a) + np.floor(b)) % 2) * 2 - 1
            m[sel] = (1 + 0.05 * checker + 0.04 * _noise(uu * 25, vv * 25)) * np.where(grout, 0.7, 1.0)
        elif k == PLANKS:
            w = 0.16 * s
            q = vv / w
            plank = np.floor(q)
            r = q % 1.0
            edge = np.minimum(r, 1 - r) < 0.04
            m[sel] = (1 + 0.12 * _cell(plank, np.floor(uu / 1.2)) + 0.07 * _noise(uu * 4, vv * 90)) * np.where(edge, 0.75, 1)
        elif k == PLASTER:
            m[sel] = 1 + 0.05 * _noise(uu * 6 * s, vv * 6 * s) + 0.025 * _noise(uu * 50, vv * 50)
        elif k == ASPHALT:
            m[sel] = 1 + 0.14 * _noise(uu * 70, vv * 70) + 0.06 * _noise(uu * 3, vv * 3)
    return m


def _inv_norm(x: np.ndarray) -> np.ndarray:
    """1 / |x| per row of (N,3) (0 rows stay finite)."""
    return np.float32(1.0) / np.sqrt(np.einsum("ij,ij->i", x, x) + np.float32(1e-12))


def _unit(x: np.ndarray) -> np.ndarray:
    return x * _inv_norm(x)[:, None]


def shade(scene: RayScene, hits: Hits, origins: np.ndarray, dirs: np.ndarray, light: Lighting,
          rng: np.random.Generator | None) -> np.ndarray:
    """Colour (N,3) float32 in [0, 1] for a flat array of rays and their hits."""
    # unit vectors are formed only where needed: per-pixel scale factors on the raw vectors
    inv_d = _inv_norm(dirs)
    n_raw = scene.smooth_normals(hits)
    inv_n = _inv_norm(n_raw)
    facing = np.einsum("ij,ij->i", n_raw, dirs) * (inv_n * inv_d)  # cos(normal, view ray)
    n = n_raw * np.where(facing > 0, -inv_n, inv_n)[:, None]  # unit normal facing the camera
    facing = -np.abs(facing)
    t = np.where(hits.hit, hits.t, np.float32(0))
    points = origins + dirs * t[:, None]  # the direction's length is the unit of t
    albedo = scene.albedo[hits.tri] * texture_modulation(scene, hits, points, n)[:, None]
    sun_dir = np.asarray(light.sun_dir, np.float32)
    irr = light.ambient + light.sun * np.clip(np.einsum("ij,j->i", n, sun_dir), 0, None) + light.fill * (-facing)
    col = albedo * irr[:, None].astype(np.float32)
    if light.specular > 0:  # a small highlight on objects only
        obj = np.flatnonzero(scene.obj_index[np.maximum(hits.geometry, 0)] >= 0)
        h = _unit(sun_dir[None, :] - dirs[obj] * inv_d[obj, None])
        spec = light.specular * np.clip(np.einsum("ij,ij->i", n[obj], h), 0, None) ** 24
        col[obj] += spec[:, None].astype(np.float32)
    miss = np.flatnonzero(~hits.hit)
    if len(miss):
        sky_t = np.clip(dirs[miss, 2] * inv_d[miss] * 2.5 + 0.2, 0, 1)[:, None]
        col[miss] = light.sky_horizon * (1 - sky_t) + light.sky_zenith * sky_t
    col *= (np.asarray(light.tint, np.float32) * np.float32(light.exposure))
    if rng is not None and light.noise > 0:
        col += rng.standard_normal(col.shape, dtype=np.float32) * np.float32(light.noise)
    np.clip(col, 0, 1, out=col)
    if light.gamma != 1.0:
        col **= np.float32(1.0 / light.gamma)
    return col


@lru_cache(maxsize=64)
def _tone(gamma: float) -> np.ndarray:
    return tone_curve(gamma)


def shade_image(scene: RayScene, hits: Hits, origins: np.ndarray, dirs: np.ndarray, light: Lighting,
                rng: np.random.Generator | None, height: int, width: int) -> np.ndarray:
    """The colour image (height, width, 3) uint8 of :func:`shade`'s model, by the compiled kernel
    (:mod:`simulator.kernels`); its sensor noise is seeded from ``rng``."""
    out = np.empty((len(dirs), 3), np.uint8)
    noise = float(light.noise) if rng is not None else 0.0
    seed = int(rng.integers(1 << 30)) if rng is not None else 0
    f32 = lambda a: np.asarray(a, np.float32)  # noqa: E731  (strided views are read in place)
    kernels.shade_pixels(f32(origins), f32(dirs), f32(hits.t), hits.tri, f32(hits.uv), hits.geometry,
                         scene.face_normal, scene.normals, scene.curved, scene.albedo, scene.texture, scene.tex_scale,
                         scene.obj_index, _NOISE_FLAT, _HASH, kernels.NORMALS,
                         float(light.ambient), np.asarray(light.sun_dir, np.float64), float(light.sun), float(light.fill),
                         float(light.specular), np.asarray(light.tint, np.float64), float(light.exposure), noise,
                         np.asarray(light.sky_horizon, np.float64), np.asarray(light.sky_zenith, np.float64), seed,
                         _tone(float(light.gamma)), out)
    return out.reshape(height, width, 3)


def to_uint8(col: np.ndarray, height: int, width: int) -> np.ndarray:
    return (col.reshape(height, width, 3) * 255 + 0.5).astype(np.uint8)
