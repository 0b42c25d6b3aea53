"""Compiled per-pixel kernels of the camera: shading and the depth sensor model, one pass each.

The numpy versions (:func:`simulator.shading.shade`, the reference, and
``RGBDCamera._depth_reference``) spell the model out array by array; at 640x480 they make
a dozen full-image temporaries and cost about twice the ray cast. These kernels compute the
same model per pixel in one loop (numba, compiled once and cached on disk), which is what
brings a 640x480 RGB-D frame within the simulator's speed target.

One difference: sensor noise. The reference draws it from ``numpy.random.Generator``; the
kernels draw it from a hash of (pixel, channel, frame seed) into a fixed table of standard
normal values, so noise costs a few integer operations per pixel. Each frame takes its seed
from the caller's generator, so renders stay reproducible from the generator's seed.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from simulator.scene import ASPHALT, GRAIN, PLAIN, PLANKS, PLASTER, TILES

TABLE_BITS = 16
# compile options of the per-image kernels: no Python division-by-zero checks, and the float
# relaxations that keep infinities and NaN meaningful (misses are t = inf)
FAST = {"cache": True, "error_model": "numpy", "fastmath": {"nsz", "arcp", "contract", "afn", "reassoc"}}
NORMALS = np.random.default_rng(2024).standard_normal(1 << TABLE_BITS).astype(np.float32)


def tone_curve(gamma: float, steps: int = 1 << 16) -> np.ndarray:
    """uint8 of x ** (1 / gamma) for x = 0, 1/steps, ..., 1 (a look-up table: no power per pixel)."""
    x = np.linspace(0.0, 1.0, steps + 1)
    return (x ** (1.0 / gamma) * 255.0 + 0.5).astype(np.uint8)


@njit(cache=True, inline="always")
def _mix(x: int) -> int:
    """A 32-bit integer hash (good avalanche, cheap)."""
    x &= 0xFFFFFFFF
    x ^= x >> 16
    x = (x * 0x7FEB352D) & 0xFFFFFFFF
    x ^= x >> 15
    x = (x * 0x846CA68B) & 0xFFFFFFFF
    x ^= x >> 16
    return x


@njit(cache=True, inline="always")
def _normal(table: np.ndarray, key: int, seed: int) -> float:
    return table[_mix(key * 0x9E3779B1 + seed) & ((1 << TABLE_BITS) - 1)]


@njit(cache=True, inline="always")
def _uniform(key: int, seed: int) -> float:
    return (_mix(key * 0x85EBCA77 + seed * 0xC2B2AE3D + 0x27D4EB2F) >> 8) * (1.0 / 16777216.0)


@njit(cache=True, inline="always")
def _tile_noise(tile: np.ndarray, u: float, v: float) -> float:
    """The wrapped 256x256 noise tile at integer cell (u, v), values truncated toward zero."""
    return tile[((int(u) & 255) << 8) | (int(v) & 255)]


@njit(cache=True, inline="always")
def _cell(cells: np.ndarray, u: float, v: float) -> float:
    return cells[((np.int64(u) * 73856093) ^ (np.int64(v) * 19349663)) & 4095]


@njit(cache=True, inline="always")
def _texture(kind: int, s: float, u: float, v: float, tile: np.ndarray, cells: np.ndarray) -> float:
    if kind == PLAIN:
        return 1.0 + 0.03 * _tile_noise(tile, u * 30.0, v * 30.0)
    if kind == GRAIN:
        return 1.0 + 0.05 * _tile_noise(tile, u * 60.0, v * 60.0)
    if kind == TILES:
        t = 0.5 * s
        a, b = u / t, v / t
        fu, fv = a % 1.0, b % 1.0
        grout = min(fu, 1.0 - fu) < 0.03 or min(fv, 1.0 - fv) < 0.03
        checker = ((np.floor(a) + np.floor(b)) % 2.0) * 2.0 - 1.0
        m = 1.0 + 0.05 * checker + 0.04 * _tile_noise(tile, u * 25.0, v * 25.0)
        return m * 0.7 if grout else m
    if kind == PLANKS:
        q = v / (0.16 * s)
        r = q % 1.0
        m = 1.0 + 0.12 * _cell(cells, np.floor(q), np.floor(u / 1.2)) + 0.07 * _tile_noise(tile, u * 4.0, v * 90.0)
        return m * 0.75 if min(r, 1.0 - r) < 0.04 else m
    if kind == PLASTER:
        return 1.0 + 0.05 * _tile_noise(tile, u * 6.0 * s, v * 6.0 * s) + 0.025 * _tile_noise(tile, u * 50.0, v * 50.0)
    if kind == ASPHALT:
        return 1.0 + 0.14 * _tile_noise(tile, u * 70.0, v * 70.0) + 0.06 * _tile_noise(tile, u * 3.0, v * 3.0)
    return 1.0


@njit(**FAST)
def shade_pixels(origins, dirs, t_hit, tri, uv, geometry,
                 face_normal, corner_normals, curved, albedo, texture, tex_scale, obj_index,
                 tile, cells, table,
                 ambient, sun_dir, sun, fill, specular, tint, exposure, noise,
                 sky_horizon, sky_zenith, seed, tone, out):
    """Colour of every ray into ``out`` (N, 3) uint8; the model of ``shading.shade``. ``tone`` maps
    a clipped value x in [0, 1], quantised to len(tone) - 1 steps, to the uint8 of x ** (1 / gamma)."""
    n_rays = dirs.shape[0]
    steps = tone.shape[0] - 1
    gain0, gain1, gain2 = tint[0] * exposure, tint[1] * exposure, tint[2] * exposure
    col = np.empty(3, np.float64)
    for i in range(n_rays):
        dx, dy, dz = dirs[i, 0], dirs[i, 1], dirs[i, 2]
        inv_d = 1.0 / np.sqrt(dx * dx + dy * dy + dz * dz + 1e-12)
        t = t_hit[i]
        if np.isfinite(t):
            k = tri[i]
            g = geometry[i]
            if curved[k]:
                b1, b2 = uv[i, 0], uv[i, 1]
                b0 = 1.0 - b1 - b2
                nx = b0 * corner_normals[k, 0, 0] + b1 * corner_normals[k, 1, 0] + b2 * corner_normals[k, 2, 0]
                ny = b0 * corner_normals[k, 0, 1] + b1 * corner_normals[k, 1, 1] + b2 * corner_normals[k, 2, 1]
                nz = b0 * corner_normals[k, 0, 2] + b1 * corner_normals[k, 1, 2] + b2 * corner_normals[k, 2, 2]
            else:
                nx, ny, nz = face_normal[k, 0], face_normal[k, 1], face_normal[k, 2]
            inv_n = 1.0 / np.sqrt(nx * nx + ny * ny + nz * nz + 1e-12)
            facing = (nx * dx + ny * dy + nz * dz) * inv_n * inv_d
            s = -inv_n if facing > 0 else inv_n   # the normal facing the camera
            nx, ny, nz = nx * s, ny * s, nz * s
            px, py, pz = origins[i, 0] + dx * t, origins[i, 1] + dy * t, origins[i, 2] + dz * t
            if abs(nz) > 0.7:
                u, v = px, py
            else:
                u, v = px + py, pz
            m = _texture(texture[g], tex_scale[g], u, v, tile, cells)
            irr = ambient + sun * max(nx * sun_dir[0] + ny * sun_dir[1] + nz * sun_dir[2], 0.0) + fill * abs(facing)
            col[0] = albedo[k, 0] * m * irr
            col[1] = albedo[k, 1] * m * irr
            col[2] = albedo[k, 2] * m * irr
            if specular > 0 and obj_index[g] >= 0:   # a small highlight on objects only
                hx, hy, hz = sun_dir[0] - dx * inv_d, sun_dir[1] - dy * inv_d, sun_dir[2] - dz * inv_d
                inv_h = 1.0 / np.sqrt(hx * hx + hy * hy + hz * hz + 1e-12)
                c = max((nx * hx + ny * hy + nz * hz) * inv_h, 0.0)
                spec = specular * c ** 24
                col[0] += spec
                col[1] += spec
                col[2] += spec
        else:
            sky_t = min(max(dz * inv_d * 2.5 + 0.2, 0.0), 1.0)
            for c in range(3):
                col[c] = sky_horizon[c] * (1.0 - sky_t) + sky_zenith[c] * sky_t
        col[0] *= gain0
        col[1] *= gain1
        col[2] *= gain2
        for c in range(3):
            x = col[c]
            if noise > 0:
                x += _normal(table, 3 * i + c, seed) * noise
            x = min(max(x, 0.0), 1.0)
            out[i, c] = tone[int(x * steps + 0.5)]


@njit(**FAST)
def depth_pixels(z, hit_dark, depth_min, depth_max, depth_noise, edge_dropout, dark_dropout, speckle_dropout,
                 table, seed, out):
    """The stereo depth model of ``RGBDCamera`` into ``out`` (H, W) uint16 millimetres (0: no return)."""
    h, w = z.shape
    edge_p = max(edge_dropout, speckle_dropout)
    for r in range(h):
        for c in range(w):
            zz = z[r, c]
            key = r * w + c
            if not (np.isfinite(zz) and depth_min <= zz <= depth_max):
                zz = 0.0
            if depth_noise > 0:
                zz += _normal(table, key, seed) * depth_noise * zz * zz
                if zz < depth_min or zz > depth_max:
                    zz = 0.0   # the sensor gates what it reports
            p = speckle_dropout
            if edge_dropout > 0:
                here = z[r, c] if np.isfinite(z[r, c]) else 1e3
                jump = False
                for dr, dc in ((0, -1), (0, 1), (-1, 0), (1, 0)):
                    rr, cc = r + dr, c + dc
                    if 0 <= rr < h and 0 <= cc < w:
                        there = z[rr, cc] if np.isfinite(z[rr, cc]) else 1e3
                        if abs(here - there) > 0.04 * min(here, there):
                            jump = True
                            break
                if jump:
                    p = edge_p
            if dark_dropout > 0 and hit_dark[key]:
                p = max(p, dark_dropout)
            if _uniform(key, seed) < p:
                zz = 0.0
            mm = np.rint(np.float32(zz) * np.float32(1000.0))   # float32, as the sensor model
            out[r, c] = np.uint16(min(max(mm, 0.0), 65535.0))


@njit(**FAST)
def coarse_to_fine(rays, height, width, c_t, c_tri, c_uv, c_geom, corners,
                   t, tri, uv, geom, need):
    """Fill full-resolution hits from hits cast at the even rows and columns.

    A pixel between coarse samples that all hit the same triangle lies on that triangle too
    (a triangle's image is convex): its hit is the exact ray/triangle intersection, computed
    here. Every other pixel (the samples disagree or miss, or the image border) is marked in
    ``need`` to be cast. Coarse samples are copied. Detail narrower than the sample spacing
    (two pixels) that falls entirely between samples on one triangle is not seen."""
    hc, wc = c_t.shape
    for r in range(height):
        for c in range(width):
            i = r * width + c
            need[i] = False
            if r % 2 == 0 and c % 2 == 0:
                rr, cc = r // 2, c // 2
                t[i] = c_t[rr, cc]
                tri[i] = c_tri[rr, cc]
                uv[i, 0] = c_uv[rr, cc, 0]
                uv[i, 1] = c_uv[rr, cc, 1]
                geom[i] = c_geom[rr, cc]
                continue
            r0, r1 = r // 2, (r + 1) // 2
            c0, c1 = c // 2, (c + 1) // 2
            if r1 >= hc or c1 >= wc:
                need[i] = True
                continue
            k = c_tri[r0, c0]
            same = np.isfinite(c_t[r0, c0])
            for rr in (r0, r1):
                for cc in (c0, c1):
                    if not np.isfinite(c_t[rr, cc]) or c_tri[rr, cc] != k:
                        same = False
            if not same:
                need[i] = True
                continue
            # Moller-Trumbore against triangle k (direction not normalised: t in its units)
            ox, oy, oz = rays[i, 0], rays[i, 1], rays[i, 2]
            dx, dy, dz = rays[i, 3], rays[i, 4], rays[i, 5]
            ax, ay, az = corners[k, 0, 0], corners[k, 0, 1], corners[k, 0, 2]
            e1x, e1y, e1z = corners[k, 1, 0] - ax, corners[k, 1, 1] - ay, corners[k, 1, 2] - az
            e2x, e2y, e2z = corners[k, 2, 0] - ax, corners[k, 2, 1] - ay, corners[k, 2, 2] - az
            px, py, pz = dy * e2z - dz * e2y, dz * e2x - dx * e2z, dx * e2y - dy * e2x
            det = e1x * px + e1y * py + e1z * pz
            if abs(det) < 1e-12:
                need[i] = True
                continue
            inv = 1.0 / det
            sx, sy, sz = ox - ax, oy - ay, oz - az
            u = (sx * px + sy * py + sz * pz) * inv
            qx, qy, qz = sy * e1z - sz * e1y, sz * e1x - sx * e1z, sx * e1y - sy * e1x
            v = (dx * qx + dy * qy + dz * qz) * inv
            t[i] = (e2x * qx + e2y * qy + e2z * qz) * inv
            tri[i] = k
            uv[i, 0] = u
            uv[i, 1] = v
            geom[i] = c_geom[r0, c0]


@njit(**FAST)
def transform_rays(directions, rotation, origin, out):
    """``out[i] = [origin, rotation @ directions[i]]`` (N, 6) float32: camera rays in the world frame."""
    r = rotation
    for i in range(directions.shape[0]):
        x, y, z = directions[i, 0], directions[i, 1], directions[i, 2]
        out[i, 0], out[i, 1], out[i, 2] = origin[0], origin[1], origin[2]
        out[i, 3] = r[0, 0] * x + r[0, 1] * y + r[0, 2] * z
        out[i, 4] = r[1, 0] * x + r[1, 1] * y + r[1, 2] * z
        out[i, 5] = r[2, 0] * x + r[2, 1] * y + r[2, 2] * z
