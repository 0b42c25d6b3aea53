"""Object meshes of recognisable shape for every class in :data:`shared.vocabulary.OBJECT_CLASSES`.

Each class is assembled from open3d primitives (boxes, cylinders, cones, spheres, tori) in
its natural proportions, then normalised to a *unit template*: it fills the box
``[-0.5, 0.5] x [-0.5, 0.5] x [0, 1]`` (x = the object's front, z up). Placing an object
scales the template to the object's ``size`` (length x, width y, height z), turns it by its
yaw and moves it to its pose, so a site's ``size`` is exactly the object's bounding box.

Every triangle carries a *material*: :data:`BODY` takes the instance colour, the others are
fixed (dark rubber and screens, metal, white trim, foliage, ...), so a red car still has black
tyres and dark windows. Per-corner normals (smooth where the surface is curved, the face
normal at creases) give smooth shading of curved parts.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import open3d as o3d

from shared.vocabulary import OBJECT_CLASSES

# --- materials -----------------------------------------------------------------------------
BODY, DARK, METAL, LIGHT, SHADE, FOLIAGE, SOIL, SCREEN, GLASS = range(9)
#: fixed albedo of each non-body material (BODY and SHADE derive from the instance colour)
MATERIAL_RGB = np.array([
    [0.0, 0.0, 0.0],     # BODY (instance colour)
    [0.05, 0.05, 0.05],  # DARK: tyres, rubber, plastic feet
    [0.62, 0.63, 0.66],  # METAL: legs, handles, faucets
    [0.92, 0.92, 0.90],  # LIGHT: white trim, keycaps, reflective bands
    [0.0, 0.0, 0.0],     # SHADE: a darker tone of the instance colour
    [0.16, 0.45, 0.14],  # FOLIAGE
    [0.25, 0.16, 0.09],  # SOIL / wood
    [0.06, 0.08, 0.12],  # SCREEN
    [0.10, 0.14, 0.18],  # GLASS: car windows, microwave door
], np.float32)
SHADE_FACTOR = 0.55

#: natural size (length x, width y, height z) in metres of each class, used for random scenes
NATURAL_SIZE: dict[str, tuple[float, float, float]] = {
    "cup": (0.12, 0.09, 0.10),
    "ball": (0.22, 0.22, 0.22),
    "umbrella": (0.95, 0.95, 0.95),
    "suitcase": (0.26, 0.45, 0.68),
    "keyboard": (0.16, 0.45, 0.035),
    "chair": (0.52, 0.48, 0.90),
    "cone": (0.36, 0.36, 0.70),
    "microwave": (0.38, 0.50, 0.30),
    "refrigerator": (0.70, 0.75, 1.80),
    "sink": (0.60, 0.80, 1.05),
    "laptop": (0.30, 0.34, 0.24),
    "monitor": (0.20, 0.55, 0.45),
    "car": (4.30, 1.80, 1.45),
    "bench": (0.55, 1.60, 0.85),
    "potted_plant": (0.45, 0.45, 0.85),
    "fire_extinguisher": (0.20, 0.18, 0.55),
}


@dataclass(frozen=True)
class Template:
    """A unit-box mesh: vertices (N,3), triangles (M,3), per-triangle material (M,) and
    per-corner normals (M,3,3)."""

    vertices: np.ndarray
    triangles: np.ndarray
    materials: np.ndarray
    corner_normals: np.ndarray

    def placed(self, size, yaw: float, xyz) -> tuple[np.ndarray, np.ndarray]:
        """Vertices and corner normals of this template scaled to ``size``, turned by ``yaw``
        about z and moved so its base centre is at ``xyz``."""
        s = np.asarray(size, np.float64)
        c, sn = np.cos(yaw), np.sin(yaw)
        r = np.array([[c, -sn, 0], [sn, c, 0], [0, 0, 1.0]])
        v = np.einsum("ij,kj->ik", self.vertices * s, r) + np.asarray(xyz, np.float64)
        n = np.einsum("mcj,kj->mck", self.corner_normals / s, r)  # normals: inverse transpose
        n /= np.linalg.norm(n, axis=-1, keepdims=True) + 1e-12
        return v.astype(np.float32), n.astype(np.float32)


# --- primitive helpers (all in metres, z up) -----------------------------------------------
Part = tuple[o3d.geometry.TriangleMesh, int]


def _box(center, size, mat=BODY) -> Part:
    m = o3d.geometry.TriangleMesh.create_box(*size)
    m.translate(np.asarray(center) - np.asarray(size) / 2.0)
    return m, mat


def _cyl(center, radius, height, mat=BODY, axis="z", res=18) -> Part:
    m = o3d.geometry.TriangleMesh.create_cylinder(radius, height, res, 1)
    if axis == "x":
        m.rotate(o3d.geometry.get_rotation_matrix_from_xyz((0, np.pi / 2, 0)), center=(0, 0, 0))
    elif axis == "y":
        m.rotate(o3d.geometry.get_rotation_matrix_from_xyz((np.pi / 2, 0, 0)), center=(0, 0, 0))
    m.translate(center)
    return m, mat


def _cone(base_center, radius, height, mat=BODY, res=20) -> Part:
    m = o3d.geometry.TriangleMesh.create_cone(radius, height, res, 1)
    m.translate(base_center)
    return m, mat


def _frustum(z0, z1, r0, r1, mat=BODY, res=20) -> Part:
    """A truncated cone (open3d cylinder with its top ring scaled)."""
    m = o3d.geometry.TriangleMesh.create_cylinder(1.0, 1.0, res, 1)
    v = np.asarray(m.vertices)
    top = v[:, 2] > 0
    v[:, :2] *= np.where(top, r1, r0)[:, None]
    v[:, 2] = np.where(top, z1, z0)
    m.vertices = o3d.utility.Vector3dVector(v)
    return m, mat


def _sphere(center, radius, mat=BODY, res=12) -> Part:
    m = o3d.geometry.TriangleMesh.create_sphere(radius, res)
    m.translate(center)
    return m, mat


def _torus(center, radius, tube, mat=BODY, plane="xz", arc=None) -> Part:
    m = o3d.geometry.TriangleMesh.create_torus(radius, tube, 20, 8)
    if plane == "xz":
        m.rotate(o3d.geometry.get_rotation_matrix_from_xyz((np.pi / 2, 0, 0)), center=(0, 0, 0))
    elif plane == "yz":
        m.rotate(o3d.geometry.get_rotation_matrix_from_xyz((0, np.pi / 2, 0)), center=(0, 0, 0))
    m.translate(center)
    return m, mat


# --- the classes --------------------------------------------------------------------------
def _cup() -> list[Part]:
    r, h = 0.04, 0.10
    return [_frustum(0, h, r * 0.85, r, BODY), _cyl((0, 0, h - 0.004), r * 0.88, 0.01, DARK),
            _torus((r + 0.018, 0, h * 0.5), 0.025, 0.007, BODY, plane="xz")]


def _ball() -> list[Part]:
    return [_sphere((0, 0, 0.11), 0.11, BODY, res=14), _torus((0, 0, 0.11), 0.1085, 0.004, SHADE, plane="xz")]


def _umbrella() -> list[Part]:
    return [_cyl((0, 0, 0.42), 0.012, 0.84, METAL, res=8),
            _cone((0, 0, 0.68), 0.47, 0.27, BODY, res=10),
            _sphere((0, 0, 0.95), 0.015, DARK, res=5),
            _cyl((0, 0, 0.03), 0.025, 0.06, DARK, res=8)]


def _suitcase() -> list[Part]:
    d, w, h = 0.24, 0.42, 0.58
    parts = [_box((0, 0, 0.05 + h / 2), (d, w, h), BODY),
             _box((0, 0, 0.05 + h * 0.5), (d + 0.006, w + 0.006, 0.02), SHADE)]
    for y in (-0.12, 0.12):  # telescopic handle
        parts.append(_cyl((-d * 0.3, y, 0.05 + h + 0.025), 0.008, 0.05, METAL, res=6))
    parts.append(_box((-d * 0.3, 0, 0.05 + h + 0.05), (0.03, 0.28, 0.02), DARK))
    for x in (-d * 0.35, d * 0.35):
        for y in (-w * 0.4, w * 0.4):
            parts.append(_cyl((x, y, 0.025), 0.025, 0.02, DARK, axis="y", res=10))
    return parts


def _keyboard() -> list[Part]:
    d, w, h = 0.16, 0.45, 0.02
    parts = [_box((0, 0, h / 2), (d, w, h), BODY)]
    for row in range(4):
        x = -d / 2 + 0.025 + row * 0.035
        for col in range(12):
            y = -w / 2 + 0.035 + col * 0.0345
            parts.append(_box((x, y, h + 0.006), (0.026, 0.026, 0.012), LIGHT))
    parts.append(_box((-d / 2 + 0.025 + 4 * 0.035 - 0.01, 0, h + 0.006), (0.02, 0.2, 0.012), LIGHT))
    return parts


def _chair() -> list[Part]:
    parts = [_box((0, 0, 0.46), (0.46, 0.46, 0.05), BODY),
             _box((-0.22, 0, 0.70), (0.04, 0.44, 0.36), BODY)]
    for x in (-0.2, 0.2):
        for y in (-0.2, 0.2):
            parts.append(_cyl((x, y, 0.22), 0.015, 0.44, METAL, res=8))
    for y in (-0.2, 0.2):
        parts.append(_cyl((-0.22, y, 0.56), 0.012, 0.14, METAL, res=6))
    return parts


def _cone_class() -> list[Part]:
    z0, z1, r0, r1 = 0.03, 0.70, 0.15, 0.025

    def r(z: float) -> float:  # radius of the cone body at height z
        return r0 + (r1 - r0) * (z - z0) / (z1 - z0)

    pad = 0.004  # the reflective bands sit just outside the body
    return [_box((0, 0, 0.015), (0.36, 0.36, 0.03), DARK), _frustum(z0, z1, r0, r1, BODY),
            _frustum(0.34, 0.44, r(0.34) + pad, r(0.44) + pad, LIGHT),
            _frustum(0.52, 0.58, r(0.52) + pad, r(0.58) + pad, LIGHT)]


def _microwave() -> list[Part]:
    d, w, h = 0.36, 0.50, 0.29
    return [_box((0, 0, 0.01 + h / 2), (d, w, h), BODY),
            _box((d / 2 + 0.004, -0.06, 0.01 + h / 2), (0.01, 0.30, 0.20), GLASS),
            _box((d / 2 + 0.004, 0.175, 0.01 + h / 2), (0.01, 0.10, 0.23), LIGHT),
            _box((d / 2 + 0.01, 0.10, 0.01 + h / 2), (0.02, 0.02, 0.16), METAL)] + \
           [_box((x, y, 0.005), (0.03, 0.03, 0.01), DARK) for x in (-0.15, 0.15) for y in (-0.2, 0.2)]


def _refrigerator() -> list[Part]:
    d, w, h = 0.66, 0.75, 1.76
    return [_box((0, 0, 0.04 + h / 2), (d, w, h), BODY),
            _box((d / 2 + 0.003, 0, 1.22), (0.008, w + 0.002, 0.015), DARK),
            _cyl((d / 2 + 0.03, -0.30, 1.45), 0.012, 0.35, METAL, res=8),
            _cyl((d / 2 + 0.03, -0.30, 0.85), 0.012, 0.50, METAL, res=8),
            _box((d / 2 + 0.015, -0.30, 1.62), (0.03, 0.02, 0.02), METAL),
            _box((d / 2 + 0.015, -0.30, 1.28), (0.03, 0.02, 0.02), METAL),
            _box((d / 2 + 0.015, -0.30, 1.10), (0.03, 0.02, 0.02), METAL),
            _box((d / 2 + 0.015, -0.30, 0.60), (0.03, 0.02, 0.02), METAL),
            _box((0, 0, 0.02), (d - 0.06, w - 0.06, 0.04), DARK)]


def _sink() -> list[Part]:
    d, w = 0.60, 0.80
    parts = [_box((-0.02, 0, 0.45), (d - 0.04, w, 0.82), BODY),           # cabinet
             _box((d / 2 - 0.04 + 0.003, 0, 0.45), (0.006, 0.006, 0.76), DARK),  # door gap
             _box((0, 0, 0.89), (d, w + 0.02, 0.04), LIGHT),               # worktop
             _box((0.02, 0, 0.912), (0.38, 0.50, 0.006), METAL),           # basin
             _box((0.02, 0, 0.915), (0.32, 0.44, 0.004), DARK),            # basin hollow
             _cyl((-0.22, 0, 0.99), 0.015, 0.16, METAL, res=8),            # faucet
             _cyl((-0.14, 0, 1.065), 0.012, 0.17, METAL, axis="x", res=8),
             _box((d / 2 - 0.02, 0.2, 0.70), (0.02, 0.12, 0.015), METAL),  # cabinet handles
             _box((d / 2 - 0.02, -0.2, 0.70), (0.02, 0.12, 0.015), METAL),
             _box((-0.02, 0, 0.02), (d - 0.10, w - 0.04, 0.04), DARK)]
    return parts


def _laptop() -> list[Part]:
    d, w = 0.24, 0.34
    base = [_box((0.03, 0, 0.01), (d, w, 0.02), BODY), _box((0.07, 0, 0.022), (0.10, 0.28, 0.004), DARK)]
    screen = o3d.geometry.TriangleMesh.create_box(0.012, 0.33, 0.22)
    screen.translate((-0.006, -0.165, 0.0))
    face = o3d.geometry.TriangleMesh.create_box(0.004, 0.29, 0.18)
    face.translate((0.006, -0.145, 0.02))
    tilt = o3d.geometry.get_rotation_matrix_from_xyz((0, -0.28, 0))
    out = base
    for m, mat in ((screen, BODY), (face, SCREEN)):
        m.rotate(tilt, center=(0, 0, 0))
        m.translate((-d / 2 + 0.03, 0, 0.02))
        out.append((m, mat))
    return out


def _monitor() -> list[Part]:
    return [_box((0, 0, 0.01), (0.18, 0.24, 0.02), DARK),
            _box((-0.02, 0, 0.14), (0.03, 0.06, 0.24), SHADE),
            _box((0.0, 0, 0.29), (0.04, 0.55, 0.32), BODY),
            _box((0.022, 0, 0.295), (0.004, 0.51, 0.28), SCREEN)]


def _car() -> list[Part]:
    L, W = 4.3, 1.78
    parts = [_box((0, 0, 0.55), (L, W, 0.60), BODY),                      # lower body
             _box((-0.25, 0, 1.08), (2.2, W - 0.16, 0.50), BODY),          # cabin
             _box((0.87, 0, 1.06), (0.02, W - 0.26, 0.40), GLASS),          # windscreen
             _box((-1.37, 0, 1.08), (0.02, W - 0.26, 0.40), GLASS),         # rear window
             _box((-0.25, W / 2 - 0.075, 1.09), (2.0, 0.02, 0.36), GLASS),  # side windows
             _box((-0.25, -W / 2 + 0.075, 1.09), (2.0, 0.02, 0.36), GLASS),
             _box((L / 2 + 0.005, 0.6, 0.70), (0.02, 0.30, 0.12), LIGHT),  # headlights
             _box((L / 2 + 0.005, -0.6, 0.70), (0.02, 0.30, 0.12), LIGHT),
             _box((L / 2 + 0.01, 0, 0.35), (0.04, W - 0.1, 0.14), DARK),    # bumpers
             _box((-L / 2 - 0.01, 0, 0.35), (0.04, W - 0.1, 0.14), DARK)]
    for x in (-1.35, 1.35):
        for y in (-W / 2 + 0.1, W / 2 - 0.1):
            parts.append(_cyl((x, y, 0.33), 0.33, 0.24, DARK, axis="y", res=16))
            parts.append(_cyl((x, y + np.sign(y) * 0.125, 0.33), 0.18, 0.01, METAL, axis="y", res=12))
    return parts


def _bench() -> list[Part]:
    L = 1.6
    parts = []
    for i, x in enumerate((-0.18, -0.03, 0.12)):
        parts.append(_box((x + 0.05, 0, 0.44), (0.12, L, 0.04), BODY))
    for z in (0.60, 0.74):
        parts.append(_box((-0.22, 0, z), (0.04, L, 0.10), BODY))
    for y in (-0.7, 0.7):
        parts.append(_box((0.05, y, 0.21), (0.44, 0.05, 0.42), DARK))
        parts.append(_box((-0.22, y, 0.60), (0.05, 0.05, 0.40), DARK))
        parts.append(_box((0.0, y, 0.62), (0.40, 0.04, 0.04), DARK))
    return parts


def _potted_plant() -> list[Part]:
    parts = [_frustum(0.0, 0.32, 0.13, 0.18, BODY), _cyl((0, 0, 0.31), 0.165, 0.02, SOIL),
             _cyl((0, 0, 0.40), 0.02, 0.2, SOIL, res=6)]
    rng = np.random.default_rng(7)  # fixed foliage layout, same for every plant
    for _ in range(9):
        a = rng.uniform(0, 2 * np.pi)
        rr = rng.uniform(0.0, 0.11)
        parts.append(_sphere((rr * np.cos(a), rr * np.sin(a), rng.uniform(0.5, 0.7)), rng.uniform(0.09, 0.13),
                             FOLIAGE, res=6))
    return parts


def _fire_extinguisher() -> list[Part]:
    return [_cyl((0, 0, 0.21), 0.075, 0.40, BODY, res=16), _sphere((0, 0, 0.41), 0.075, BODY, res=10),
            _cyl((0, 0, 0.49), 0.02, 0.06, METAL, res=8),
            _box((0.04, 0, 0.53), (0.10, 0.025, 0.015), METAL),
            _cyl((-0.06, 0, 0.40), 0.01, 0.28, DARK, res=6),
            _box((-0.09, 0, 0.26), (0.03, 0.03, 0.05), DARK),
            _cyl((0, 0, 0.005), 0.078, 0.01, DARK, res=16)]


_BUILDERS = {
    "cup": _cup, "ball": _ball, "umbrella": _umbrella, "suitcase": _suitcase, "keyboard": _keyboard,
    "chair": _chair, "cone": _cone_class, "microwave": _microwave, "refrigerator": _refrigerator, "sink": _sink,
    "laptop": _laptop, "monitor": _monitor, "car": _car, "bench": _bench, "potted_plant": _potted_plant,
    "fire_extinguisher": _fire_extinguisher,
}
assert set(_BUILDERS) == set(OBJECT_CLASSES), "every object class needs a mesh"


def _corner_normals(v: np.ndarray, t: np.ndarray, crease_deg: float = 35.0) -> np.ndarray:
    """Smooth vertex normals where the surface is curved, the face normal across creases."""
    p0, p1, p2 = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    fn = np.cross(p1 - p0, p2 - p0)
    fn /= np.linalg.norm(fn, axis=1, keepdims=True) + 1e-12
    vn = np.zeros_like(v)
    for k in range(3):
        np.add.at(vn, t[:, k], fn)
    vn /= np.linalg.norm(vn, axis=1, keepdims=True) + 1e-12
    cn = vn[t]  # (M,3,3)
    smooth = np.einsum("mkj,mj->mk", cn, fn) > np.cos(np.radians(crease_deg))
    return np.where(smooth[..., None], cn, fn[:, None, :])


@lru_cache(maxsize=None)
def class_template(cls: str) -> Template:
    """The unit template of a class (cached)."""
    if cls not in _BUILDERS:
        raise KeyError(f"no mesh for class {cls!r}")
    verts, tris, mats, normals = [], [], [], []
    off = 0
    for mesh, mat in _BUILDERS[cls]():
        v = np.asarray(mesh.vertices, np.float64)
        t = np.asarray(mesh.triangles, np.int64)
        verts.append(v)
        tris.append(t + off)
        mats.append(np.full(len(t), mat, np.int8))
        normals.append(_corner_normals(v, t))  # per part: creases between parts stay sharp
        off += len(v)
    v = np.concatenate(verts)
    lo, hi = v.min(0), v.max(0)
    ext = hi - lo
    v = (v - np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])) / ext
    n = np.concatenate(normals) * ext  # un-scale normals (inverse transpose of 1/ext)
    n /= np.linalg.norm(n, axis=-1, keepdims=True) + 1e-12
    return Template(v, np.concatenate(tris).astype(np.int32), np.concatenate(mats), n)


def triangle_albedo(template: Template, rgb) -> np.ndarray:
    """Per-triangle albedo (M,3) of a template for an instance colour ``rgb``."""
    table = MATERIAL_RGB.copy()
    table[BODY] = rgb
    table[SHADE] = np.asarray(rgb, np.float32) * SHADE_FACTOR
    return table[template.materials.astype(np.int64)]
