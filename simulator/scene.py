"""A ray-castable scene: triangle geometry in an ``open3d.t.geometry.RaycastingScene`` plus
the per-triangle tables the shader needs (albedo, corner normals, texture, object index).

:class:`SceneBuilder` collects meshes (class templates, boxes, wall slabs, floor polygons);
:meth:`SceneBuilder.build` returns a :class:`RayScene`, which casts rays and looks up, for
every hit, its albedo, smooth normal, texture kind and the index of the object it belongs to
(``-1`` for walls, floors, furniture and distractors).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

from simulator.meshes import Template, class_template, triangle_albedo

# texture kinds (see simulator.shading)
PLAIN, TILES, PLANKS, PLASTER, ASPHALT, GRAIN = range(6)

# a unit cube as 12 outward-facing triangles
_CUBE_V = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (0.0, 1.0)], np.float64)
_CUBE_T = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                    [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]], np.int32)


def _face_normals(v: np.ndarray, t: np.ndarray) -> np.ndarray:
    fn = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])
    fn /= np.linalg.norm(fn, axis=1, keepdims=True) + 1e-12
    return np.repeat(fn[:, None, :], 3, axis=1)


def triangulate_polygon(poly: np.ndarray) -> np.ndarray:
    """Ear-clipping triangulation of a simple polygon (N,2) -> triangles (N-2,3)."""
    pts = np.asarray(poly, float)
    idx = list(range(len(pts)))
    area = 0.5 * np.sum(pts[:, 0] * np.roll(pts[:, 1], -1) - np.roll(pts[:, 0], -1) * pts[:, 1])
    if area < 0:
        idx.reverse()
    tris = []
    guard = 0
    while len(idx) > 3 and guard < 10000:
        guard += 1
        for k in range(len(idx)):
            i0, i1, i2 = idx[k - 1], idx[k], idx[(k + 1) % len(idx)]
            a, b, c = pts[i0], pts[i1], pts[i2]
            if (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]) <= 1e-12:
                continue  # reflex corner
            inside = False
            for j in idx:
                if j in (i0, i1, i2):
                    continue
                p = pts[j]
                d1 = (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])
                d2 = (c[0] - b[0]) * (p[1] - b[1]) - (c[1] - b[1]) * (p[0] - b[0])
                d3 = (a[0] - c[0]) * (p[1] - c[1]) - (a[1] - c[1]) * (p[0] - c[0])
                if d1 >= 0 and d2 >= 0 and d3 >= 0:
                    inside = True
                    break
            if not inside:
                tris.append((i0, i1, i2))
                idx.pop(k)
                break
        else:
            break  # degenerate polygon: give up on the rest
    if len(idx) == 3:
        tris.append(tuple(idx))
    return np.asarray(tris, np.int32)


@dataclass
class Hits:
    """Ray-cast results for an image (or scan) of rays, flattened to (N,)."""

    t: np.ndarray            # hit distance in units of the ray direction's length (inf: no hit)
    hit: np.ndarray          # bool mask
    tri: np.ndarray          # global triangle index (0 where no hit)
    uv: np.ndarray           # barycentric (N,2)
    geometry: np.ndarray     # geometry id (-1 where no hit)


class RayScene:
    """A built scene: ray casting plus per-triangle look-ups."""

    def __init__(self, scene: o3d.t.geometry.RaycastingScene, tri_offset: np.ndarray, albedo: np.ndarray,
                 normals: np.ndarray, texture: np.ndarray, tex_scale: np.ndarray, obj_index: np.ndarray,
                 kinds: list[str], corners: np.ndarray | None = None):
        self.scene = scene
        self.tri_offset = tri_offset  # (G,) first global triangle of each geometry
        self.albedo = albedo          # (T,3)
        self.normals = normals        # (T,3,3) corner normals
        self.texture = texture        # (G,) texture kind per geometry
        self.tex_scale = tex_scale    # (G,)
        self.obj_index = obj_index    # (G,) object index or -1
        self.kinds = kinds            # (G,) what each geometry is: object/wall/floor/...
        self.corners = corners        # (T,3,3) corner positions (for the coarse-to-fine cast)
        self.dark = albedo.max(axis=1) < 0.12  # (T,) surfaces a stereo IR camera often misses
        self.face_normal = np.ascontiguousarray(normals[:, 0])           # (T,3)
        self.curved = np.any(np.abs(normals - normals[:, :1]) > 1e-6, axis=(1, 2))  # (T,) corner normals differ

    def _cast(self, rays: np.ndarray, nthreads: int) -> dict:
        # from_numpy shares the buffer (no copy of the 7 MB ray array)
        r = o3d.core.Tensor.from_numpy(np.ascontiguousarray(rays.reshape(-1, 6), np.float32))
        return self.scene.cast_rays(r, nthreads=nthreads)

    def cast(self, rays: np.ndarray, nthreads: int = 1) -> Hits:
        r = self._cast(rays, nthreads)
        t = r["t_hit"].numpy()
        hit = np.isfinite(t)
        # open3d's INVALID_ID (2**32 - 1) read as int32 is -1: no conversion pass needed
        gid = r["geometry_ids"].numpy().view(np.int32)
        tri = self.tri_offset[gid]
        tri += r["primitive_ids"].numpy().view(np.int32)
        tri[~hit] = 0
        return Hits(t=t, hit=hit, tri=tri, uv=r["primitive_uvs"].numpy(), geometry=gid)

    def cast_image(self, rays: np.ndarray, height: int, width: int, nthreads: int = 1) -> Hits:
        """:meth:`cast` for an image of rays (row-major, ``height`` x ``width``), coarse to fine:
        the even rows and columns are cast, the pixels between samples on one triangle are
        intersected with it directly, the rest are cast (see ``kernels.coarse_to_fine``)."""
        from simulator.kernels import coarse_to_fine  # simulator.kernels imports this module

        rays = np.ascontiguousarray(rays.reshape(-1, 6), np.float32)
        grid = rays.reshape(height, width, 6)
        coarse = self.cast(np.ascontiguousarray(grid[::2, ::2]).reshape(-1, 6), nthreads)
        hc, wc = (height + 1) // 2, (width + 1) // 2
        n = height * width
        t, tri = np.empty(n, np.float32), np.empty(n, np.int64)
        uv, geom, need = np.empty((n, 2), np.float32), np.empty(n, np.int32), np.empty(n, np.bool_)
        coarse_to_fine(rays, height, width, coarse.t.reshape(hc, wc), coarse.tri.reshape(hc, wc),
                       coarse.uv.reshape(hc, wc, 2), coarse.geometry.reshape(hc, wc), self.corners,
                       t, tri, uv, geom, need)
        rest = np.flatnonzero(need)
        if len(rest):
            fine = self.cast(rays[rest], nthreads)
            t[rest], tri[rest], uv[rest], geom[rest] = fine.t, fine.tri, fine.uv, fine.geometry
        return Hits(t=t, hit=np.isfinite(t), tri=tri, uv=uv, geometry=geom)

    def cast_depth(self, rays: np.ndarray, nthreads: int = 1) -> np.ndarray:
        """Only the hit distances (cheaper: for LIDAR scans)."""
        return self._cast(rays, nthreads)["t_hit"].numpy()

    def object_ids(self, hits: Hits) -> np.ndarray:
        """Object index of each hit (-1: no object)."""
        return np.where(hits.hit, self.obj_index[np.maximum(hits.geometry, 0)], -1)

    def smooth_normals(self, hits: Hits) -> np.ndarray:
        """Interpolated corner normals at each hit (N,3); zero where there is no hit.
        Flat triangles (walls, floors, boxes: most pixels) take their face normal directly;
        only curved ones gather and blend their three corner normals."""
        n = self.face_normal[hits.tri]  # (N,3)
        curved = np.flatnonzero(self.curved[hits.tri] & hits.hit)
        if len(curved):
            w = np.empty((len(curved), 3), np.float32)
            w[:, 1:] = hits.uv[curved]
            w[:, 0] = 1 - w[:, 1] - w[:, 2]
            n[curved] = np.einsum("nk,nkj->nj", w, self.normals[hits.tri[curved]])
        miss = np.flatnonzero(~hits.hit)
        if len(miss):
            n[miss] = 0
        return n


class SceneBuilder:
    """Collects triangle meshes and their shading tables, then builds a :class:`RayScene`."""

    def __init__(self):
        self._geoms: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int, float, int, str]] = []

    def add_mesh(self, vertices: np.ndarray, triangles: np.ndarray, albedo: np.ndarray, normals: np.ndarray | None = None,
                 texture: int = PLAIN, tex_scale: float = 1.0, obj_index: int = -1, kind: str = "static") -> int:
        """Add a mesh; ``albedo`` is (3,) or per-triangle (M,3). Returns its geometry index."""
        v = np.asarray(vertices, np.float32)
        t = np.asarray(triangles, np.int32)
        a = np.broadcast_to(np.asarray(albedo, np.float32), (len(t), 3))
        n = _face_normals(v.astype(np.float64), t).astype(np.float32) if normals is None else np.asarray(normals, np.float32)
        self._geoms.append((v, t, a, n, texture, tex_scale, obj_index, kind))
        return len(self._geoms) - 1

    def add_object(self, cls: str, size, yaw: float, xyz, rgb, obj_index: int, texture: int = GRAIN) -> int:
        """Add an instance of a class template (base centre at ``xyz``)."""
        tpl: Template = class_template(cls)
        v, n = tpl.placed(size, yaw, xyz)
        return self.add_mesh(v, tpl.triangles, triangle_albedo(tpl, rgb), n, texture, 1.0, obj_index, "object")

    def add_box(self, center_xy, yaw: float, size, z: float, rgb, texture: int = GRAIN, tex_scale: float = 1.0,
                kind: str = "furniture", obj_index: int = -1) -> int:
        """An oriented box with its base at height ``z``."""
        s = np.asarray(size, np.float64)
        c, sn = np.cos(yaw), np.sin(yaw)
        r = np.array([[c, -sn, 0], [sn, c, 0], [0, 0, 1.0]])
        v = np.einsum("ij,kj->ik", _CUBE_V * s, r) + np.array([center_xy[0], center_xy[1], z])
        return self.add_mesh(v, _CUBE_T, rgb, None, texture, tex_scale, obj_index, kind)

    def add_slab(self, a, b, thickness: float, z0: float, z1: float, rgb, texture: int = PLASTER,
                 kind: str = "wall") -> int:
        """A wall piece from ``a`` to ``b`` (2D), ``thickness`` wide, between heights z0 and z1."""
        a, b = np.asarray(a, float), np.asarray(b, float)
        d = b - a
        length = float(np.hypot(*d))
        mid = (a + b) / 2
        return self.add_box(mid, float(np.arctan2(d[1], d[0])), (length, thickness, z1 - z0), z0, rgb, texture, 1.0, kind)

    def add_polygon(self, polygon, z: float, rgb, texture: int = TILES, tex_scale: float = 1.0,
                    kind: str = "floor") -> int:
        """A horizontal polygon (floor or ceiling) at height ``z``."""
        p = np.asarray(polygon, float)
        t = triangulate_polygon(p)
        v = np.column_stack([p, np.full(len(p), z)])
        return self.add_mesh(v, t, rgb, None, texture, tex_scale, -1, kind)

    def build(self) -> RayScene:
        scene = o3d.t.geometry.RaycastingScene()
        offsets, albedo, normals, corners = [], [], [], []
        tex, scale, obj, kinds = [], [], [], []
        total = 0
        for v, t, a, n, tx, ts, oi, kind in self._geoms:
            gid = scene.add_triangles(o3d.core.Tensor(v), o3d.core.Tensor(t.astype(np.uint32)))
            assert gid == len(offsets), "open3d geometry ids are expected to be sequential"
            offsets.append(total)
            total += len(t)
            albedo.append(a)
            normals.append(n)
            corners.append(np.asarray(v, np.float32)[t])
            tex.append(tx)
            scale.append(ts)
            obj.append(oi)
            kinds.append(kind)
        return RayScene(scene, np.asarray(offsets, np.int64), np.concatenate(albedo), np.concatenate(normals),
                        np.asarray(tex, np.int64), np.asarray(scale, np.float32), np.asarray(obj, np.int64), kinds,
                        np.concatenate(corners))
