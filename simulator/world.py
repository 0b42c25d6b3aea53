"""SimWorld: a site turned into ray-castable geometry.

Walls are extruded to their height with door openings left open (a lintel above 2.1 m),
every region gets a textured floor (indoor regions a ceiling too; ``parking_lot`` is
outdoors), furniture becomes boxes (tables and desks get a top and legs), and each site
object becomes an instance of its class mesh, scaled to its size and coloured with its colour
name (a small, fixed per-object jitter). A ground plane around everything keeps the view out
of doors from showing a void.
"""
from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

from shared.site import Site
from simulator.palette import instance_rgb
from simulator.scene import ASPHALT, GRAIN, PLAIN, PLANKS, PLASTER, TILES, RayScene, SceneBuilder

DOOR_HEIGHT = 2.1
OUTDOOR_LABELS = ("parking_lot",)
FLOOR_TEXTURE = {"kitchen": (TILES, 0.6), "laboratory": (TILES, 1.2), "office": (PLANKS, 1.0),
                 "hallway": (TILES, 1.6), "parking_lot": (ASPHALT, 1.0), "lobby": (TILES, 2.0),
                 "conference_room": (PLANKS, 0.8), "storage": (PLAIN, 1.0)}
LEGGED = ("table", "desk", "workbench")


@dataclass
class SimWorld:
    """A site and the ray-cast scene built from it. ``object_ids[i]`` is the site id of
    object index ``i`` (the value in ground-truth id images)."""

    site: Site
    scene: RayScene
    object_ids: list[str]
    ceiling_height: float

    @staticmethod
    def from_site(site: Site) -> "SimWorld":
        b = SceneBuilder()
        x0, y0, x1, y1 = site.bounds
        pad = 40.0
        b.add_polygon([[x0 - pad, y0 - pad], [x1 + pad, y0 - pad], [x1 + pad, y1 + pad], [x0 - pad, y1 + pad]],
                      -0.005, [0.33, 0.42, 0.25], ASPHALT, 1.0, kind="ground")
        ceiling = max([w.height for w in site.walls], default=2.5)
        for r in site.regions:
            tex, scale = FLOOR_TEXTURE.get(r.label, (PLAIN, 1.0))
            b.add_polygon(r.polygon, 0.0, r.floor_color, tex, scale, kind="floor")
            if r.label not in OUTDOOR_LABELS:
                b.add_polygon(r.polygon, ceiling, [0.92, 0.92, 0.9], PLASTER, 2.0, kind="ceiling")
        for w in site.walls:
            for a, c in w.solid_segments():
                b.add_slab(a, c, w.thickness, 0.0, w.height, w.color, PLASTER)
            a = np.asarray(w.a, float)
            d = (np.asarray(w.b, float) - a) / w.length
            for s0, s1 in w.doors:
                if w.height > DOOR_HEIGHT:
                    b.add_slab(a + d * s0, a + d * s1, w.thickness, DOOR_HEIGHT, w.height, w.color, PLASTER)
        for f in site.furniture:
            x, y, yaw = f.pose
            L, W, H = f.size
            if f.kind in LEGGED:
                top = min(0.04, H / 4)
                b.add_box((x, y), yaw, (L, W, top), f.z + H - top, f.color, PLANKS)
                c, s = np.cos(yaw), np.sin(yaw)
                for dx in (-L / 2 + 0.04, L / 2 - 0.04):
                    for dy in (-W / 2 + 0.04, W / 2 - 0.04):
                        b.add_box((x + c * dx - s * dy, y + s * dx + c * dy), yaw, (0.05, 0.05, H - top), f.z,
                                  np.asarray(f.color) * 0.6)
            else:
                b.add_box((x, y), yaw, (L, W, H), f.z, f.color, GRAIN)
        ids = []
        for i, o in enumerate(site.objects):
            rng = np.random.default_rng(zlib.crc32(f"{site.name}/{o.id}".encode()))
            b.add_object(o.cls, o.size, o.pose[2], (o.pose[0], o.pose[1], o.z), instance_rgb(o.color, rng, 0.03), i)
            ids.append(o.id)
        return SimWorld(site=site, scene=b.build(), object_ids=ids, ceiling_height=ceiling)

    def label_at(self, xy) -> str | None:
        """True scene label at a site-frame point (None outside every region)."""
        return self.site.label_at(xy)

    def is_outdoor(self, xy) -> bool:
        return self.label_at(xy) in OUTDOOR_LABELS
