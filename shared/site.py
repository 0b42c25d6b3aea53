"""Site files: the simulated worlds the robot drives through (``corpus/sites/*.json``).

A site holds walls (with door openings), labelled region polygons, objects and a drive
route. The format is documented in ``corpus/README.md``; :func:`load_site` validates a file
and raises :class:`SiteError` with a message naming the problem.
"""
from __future__ import annotations

import json
from functools import cached_property
from pathlib import Path
from typing import Annotated

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from shared.geometry import Pose2D
from shared.vocabulary import COLORS, OBJECT_CLASSES, SCENE_LABELS

Point = Annotated[list[float], Field(min_length=2, max_length=2)]


class SiteError(ValueError):
    """A site file is missing, unreadable or inconsistent."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=False)


class Wall(_Model):
    """A straight wall from ``a`` to ``b``; ``doors`` are openings given as distances along it."""

    a: Point
    b: Point
    thickness: float = Field(0.1, gt=0)
    height: float = Field(2.5, gt=0)
    doors: list[Annotated[list[float], Field(min_length=2, max_length=2)]] = []
    color: Annotated[list[float], Field(min_length=3, max_length=3)] = [0.8, 0.8, 0.78]

    @property
    def length(self) -> float:
        return float(np.hypot(self.b[0] - self.a[0], self.b[1] - self.a[1]))

    @model_validator(mode="after")
    def _doors_on_wall(self) -> "Wall":
        if self.length <= 0:
            raise ValueError(f"wall {self.a}->{self.b} has zero length")
        for s0, s1 in self.doors:
            if not (0 <= s0 < s1 <= self.length):
                raise ValueError(f"door [{s0}, {s1}] does not lie on wall {self.a}->{self.b} (length {self.length:.2f} m)")
        return self

    def solid_segments(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """The wall's solid pieces (door openings removed) as (start, end) points."""
        a, b = np.asarray(self.a, float), np.asarray(self.b, float)
        d = (b - a) / self.length
        cuts = [0.0]
        for s0, s1 in sorted(self.doors):
            cuts += [s0, s1]
        cuts.append(self.length)
        out = []
        for s0, s1 in zip(cuts[0::2], cuts[1::2]):
            if s1 - s0 > 1e-6:
                out.append((a + d * s0, a + d * s1))
        return out


class Region(_Model):
    """A labelled floor polygon; ``label`` is one of the eight scene labels."""

    name: str
    label: str
    polygon: list[Point] = Field(min_length=3)
    floor_color: Annotated[list[float], Field(min_length=3, max_length=3)] = [0.6, 0.6, 0.6]

    @field_validator("label")
    @classmethod
    def _known_label(cls, v: str) -> str:
        if v not in SCENE_LABELS:
            raise ValueError(f"unknown scene label {v!r}; expected one of {', '.join(SCENE_LABELS)}")
        return v

    def contains(self, xy: np.ndarray) -> np.ndarray:
        """Point-in-polygon (even-odd rule) for Nx2 points."""
        pts = np.atleast_2d(np.asarray(xy, float))
        poly = np.asarray(self.polygon, float)
        x, y = pts[:, 0], pts[:, 1]
        inside = np.zeros(len(pts), bool)
        j = len(poly) - 1
        for i in range(len(poly)):
            xi, yi = poly[i]
            xj, yj = poly[j]
            crosses = (yi > y) != (yj > y)
            with np.errstate(divide="ignore", invalid="ignore"):
                xint = (xj - xi) * (y - yi) / (yj - yi) + xi
            inside ^= crosses & (x < xint)
            j = i
        return inside


class SiteObject(_Model):
    """An object in the site: class, colour name, planar pose, base height ``z`` and size (m)."""

    id: str
    cls: str
    color: str
    pose: Annotated[list[float], Field(min_length=3, max_length=3)]
    z: float = Field(0.0, ge=0)
    size: Annotated[list[float], Field(min_length=3, max_length=3)]

    @field_validator("cls")
    @classmethod
    def _known_class(cls, v: str) -> str:
        if v not in OBJECT_CLASSES:
            raise ValueError(f"unknown object class {v!r}; expected one of {', '.join(OBJECT_CLASSES)}")
        return v

    @field_validator("color")
    @classmethod
    def _known_color(cls, v: str) -> str:
        if v not in COLORS:
            raise ValueError(f"unknown colour {v!r}; expected one of {', '.join(COLORS)}")
        return v

    @field_validator("size")
    @classmethod
    def _positive_size(cls, v: list[float]) -> list[float]:
        if min(v) <= 0:
            raise ValueError(f"object size must be positive, got {v}")
        return v

    @property
    def center(self) -> np.ndarray:
        """Centre of the object's box in the site frame (x, y, z)."""
        return np.array([self.pose[0], self.pose[1], self.z + self.size[2] / 2.0])

    @property
    def pose2d(self) -> Pose2D:
        return Pose2D(*self.pose)


class Furniture(_Model):
    """Static clutter that is not an object class (tables, shelves, counters): a box."""

    kind: str
    pose: Annotated[list[float], Field(min_length=3, max_length=3)]
    size: Annotated[list[float], Field(min_length=3, max_length=3)]
    z: float = 0.0
    color: Annotated[list[float], Field(min_length=3, max_length=3)] = [0.55, 0.4, 0.25]


class Route(_Model):
    """The drive route: waypoints in the site frame and a cruise speed (m/s)."""

    waypoints: list[Point] = Field(min_length=2)
    speed: float = Field(0.5, gt=0)
    yaw_rate: float = Field(0.8, gt=0)


class Site(_Model):
    name: str
    description: str = ""
    bounds: Annotated[list[float], Field(min_length=4, max_length=4)]
    walls: list[Wall]
    regions: list[Region] = Field(min_length=1)
    objects: list[SiteObject]
    furniture: list[Furniture] = []
    route: Route
    start_pose: Annotated[list[float], Field(min_length=3, max_length=3)]

    @model_validator(mode="after")
    def _consistent(self) -> "Site":
        ids = [o.id for o in self.objects]
        dup = sorted({i for i in ids if ids.count(i) > 1})
        if dup:
            raise ValueError(f"duplicate object ids: {', '.join(dup)}")
        names = [r.name for r in self.regions]
        dupr = sorted({n for n in names if names.count(n) > 1})
        if dupr:
            raise ValueError(f"duplicate region names: {', '.join(dupr)}")
        x0, y0, x1, y1 = self.bounds
        if not (x0 < x1 and y0 < y1):
            raise ValueError(f"bounds {self.bounds} must be [xmin, ymin, xmax, ymax]")
        for o in self.objects:
            if self.region_at(o.pose[:2]) is None:
                raise ValueError(f"object {o.id} ({o.cls}) at {o.pose[:2]} lies in no region")
        for i, w in enumerate(self.route.waypoints):
            if self.region_at(w) is None:
                raise ValueError(f"route waypoint {i} at {w} lies in no region")
        if self.region_at(self.start_pose[:2]) is None:
            raise ValueError(f"start pose {self.start_pose} lies in no region")
        return self

    # --- queries -------------------------------------------------------------------------
    def region_at(self, xy) -> Region | None:
        """The first region containing the point, or None."""
        for r in self.regions:
            if r.contains(np.asarray(xy, float)[None, :])[0]:
                return r
        return None

    def label_at(self, xy) -> str | None:
        r = self.region_at(xy)
        return r.label if r else None

    def labels_at(self, xy: np.ndarray) -> list[str | None]:
        """Scene label for each of Nx2 points (None outside every region)."""
        pts = np.atleast_2d(np.asarray(xy, float))
        out: list[str | None] = [None] * len(pts)
        for r in reversed(self.regions):  # first region wins, as in region_at
            inside = r.contains(pts)
            for i in np.flatnonzero(inside):
                out[i] = r.label
        return out

    @property
    def labels(self) -> list[str]:
        """Scene labels present in this site, in vocabulary order."""
        present = {r.label for r in self.regions}
        return [l for l in SCENE_LABELS if l in present]

    def object(self, oid: str) -> SiteObject:
        for o in self.objects:
            if o.id == oid:
                return o
        raise KeyError(oid)

    def object_scene(self, o: SiteObject) -> str:
        return self.label_at(o.pose[:2])  # type: ignore[return-value]

    @cached_property
    def start(self) -> Pose2D:
        """The robot's start pose: the map frame's origin in site coordinates."""
        return Pose2D(*self.start_pose)


def load_site(path: str | Path) -> Site:
    """Read and validate a site file; raise :class:`SiteError` naming the problem."""
    p = Path(path)
    if not p.exists():
        raise SiteError(f"site file not found: {p}")
    try:
        data = json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise SiteError(f"site file {p} is not valid JSON: {e.msg} at line {e.lineno}, column {e.colno}") from None
    try:
        return Site.model_validate(data)
    except ValidationError as e:
        problems = []
        for err in e.errors():
            loc = ".".join(str(x) for x in err["loc"]) or "(top level)"
            problems.append(f"  {loc}: {err['msg']}")
        raise SiteError(f"site file {p} is invalid:\n" + "\n".join(problems)) from None


SITES_DIR = Path(__file__).resolve().parent.parent / "corpus" / "sites"


def site_path(name: str) -> Path:
    """Path of a bundled site by name (``site1``) or the name itself if it is a path."""
    p = Path(name)
    if p.suffix == ".json" or p.exists():
        return p
    return SITES_DIR / f"{name}.json"
