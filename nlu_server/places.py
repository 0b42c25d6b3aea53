"""Places as navigation goals: a reachable free point inside a labelled region of a site.

"go to the kitchen" grounds to ``goto(kitchen)``; the command needs a point to drive to. It is
found on an occupancy grid of the site (``step`` m cells): walls (their solid parts, doors
open), furniture boxes and objects are obstacles, inflated by the robot's ``clearance``; the
free cells connected to the robot's cell (4-neighbour flood fill, :func:`scipy.ndimage.label`)
are reachable; the goal is the reachable free cell inside the region with the most room around
it (distance to the nearest obstacle, capped at 1.5 m), ties broken towards the region's
centre. A region the robot cannot reach, or a place the site does not have, has no goal.
"""
from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

from shared.geometry import Pose2D
from shared.site import Site

ROBOT_CLEARANCE = 0.45  # m, the robot's radius plus a margin
MAX_ROOM = 1.5  # m: beyond this much room every free cell is as good


def occupancy(site: Site, step: float = 0.2, clearance: float = ROBOT_CLEARANCE
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(free mask [ny, nx], cell centres x [nx], y [ny]) of ``site`` inflated by ``clearance``."""
    x0, y0, x1, y1 = site.bounds
    xs = np.arange(x0 + step / 2, x1, step)
    ys = np.arange(y0 + step / 2, y1, step)
    X, Y = np.meshgrid(xs, ys)
    P = np.stack([X.ravel(), Y.ravel()], axis=1)
    blocked = np.zeros(len(P), bool)
    for w in site.walls:
        for a, b in w.solid_segments():
            a, b = np.asarray(a, float), np.asarray(b, float)
            d = b - a
            L2 = float(d @ d)
            t = np.clip(((P - a) @ d) / L2, 0.0, 1.0) if L2 > 0 else np.zeros(len(P))
            blocked |= np.hypot(*(P - (a + t[:, None] * d)).T) < clearance
    boxes = [(f.pose, f.size) for f in site.furniture] + [(o.pose, o.size) for o in site.objects]
    for (bx, by, byaw), size in boxes:
        c, s = math.cos(byaw), math.sin(byaw)
        rel = P - [bx, by]
        u = np.abs(rel @ [c, s]) - size[0] / 2
        v = np.abs(rel @ [-s, c]) - size[1] / 2
        blocked |= np.hypot(np.maximum(u, 0), np.maximum(v, 0)) < clearance
    return ~blocked.reshape(X.shape), xs, ys


def place_goal(site: Site, label: str, robot: Pose2D, step: float = 0.2,
               clearance: float = ROBOT_CLEARANCE) -> tuple[float, float] | None:
    """A reachable free point inside a region labelled ``label`` (site frame), or None."""
    regions = [r for r in site.regions if r.label == label]
    if not regions:
        return None
    free, xs, ys = occupancy(site, step, clearance)
    lab, _ = ndimage.label(free)
    ix = int(np.clip(round((robot.x - xs[0]) / step), 0, len(xs) - 1))
    iy = int(np.clip(round((robot.y - ys[0]) / step), 0, len(ys) - 1))
    if not free[iy, ix]:  # the robot's cell is inflated away (close to a wall): its nearest free cell
        fy, fx = np.nonzero(free)
        if len(fx) == 0:
            return None
        k = int(np.argmin((fx - ix) ** 2 + (fy - iy) ** 2))
        iy, ix = int(fy[k]), int(fx[k])
    reach = lab == lab[iy, ix]
    X, Y = np.meshgrid(xs, ys)
    pts = np.stack([X.ravel(), Y.ravel()], axis=1)
    inside = np.zeros(len(pts), bool)
    for r in regions:
        inside |= r.contains(pts)
    ok = inside & reach.ravel()
    if not ok.any():
        return None
    room = np.minimum(ndimage.distance_transform_edt(free) * step, MAX_ROOM).ravel()
    centre = pts[ok].mean(axis=0)
    score = room - 0.01 * np.hypot(*(pts - centre).T)
    k = int(np.flatnonzero(ok)[np.argmax(score[ok])])
    return float(pts[k, 0]), float(pts[k, 1])


class SitePlaces:
    """Place goals of one site, computed on first use and kept per label (from the site's start
    pose, where the robot's map frame begins)."""

    def __init__(self, site: Site):
        self.site = site
        self.where = "this site"
        self._cache: dict[str, tuple[float, float] | None] = {}

    @property
    def labels(self) -> list[str]:
        return self.site.labels

    def goal(self, label: str, robot: Pose2D | None = None) -> tuple[float, float] | None:
        if label not in self._cache:
            self._cache[label] = place_goal(self.site, label, robot or self.site.start)
        return self._cache[label]


class MapPlaces:
    """Place goals on the robot's own map of labelled places (:class:`shared.places.PlaceMap`,
    map frame), as the NLU service gets it from the robot's store: the same free point the robot
    would pick itself (:meth:`shared.places.PlaceMap.free_point`), sent with the command."""

    def __init__(self, place_map, robot: str = "the robot"):
        self.place_map = place_map
        self.where = f"the map of places of {robot}"

    @staticmethod
    def of(place_map, robot: str = "the robot") -> "MapPlaces | None":
        """None when there is no map or it names no place yet (the robot resolves the place then)."""
        return MapPlaces(place_map, robot) if place_map is not None and place_map.labels else None

    @property
    def labels(self) -> list[str]:
        return list(self.place_map.labels)

    def goal(self, label: str, robot: Pose2D | None = None) -> tuple[float, float] | None:
        return self.place_map.free_point(label)
