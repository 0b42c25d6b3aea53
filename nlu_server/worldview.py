"""The world as the DCGs see it: arrays over the objects, and the candidate set a phrase describes.

``Constraints`` collects what a phrase's children grounded (objects, object types, colours,
regions, spatial relations). :func:`candidates` turns them into the set C of objects the
phrase can refer to; :func:`extremes` marks the nearest/farthest member of C (planar distance
to the robot pose). The grounding model's world features and the corpus derivation both use
these two functions, so the annotation and the features mean the same thing.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from nlu_server import symbols as sy
from shared.vocabulary import COLORS, OBJECT_CLASSES, SCENE_LABELS
from shared.world import WorldModel

CLS_INDEX = {c: i for i, c in enumerate(OBJECT_CLASSES)}
COLOR_INDEX = {c: i for i, c in enumerate(COLORS)}
SCENE_INDEX = {s: i for i, s in enumerate(SCENE_LABELS)}


@dataclass
class Constraints:
    objects: set[str] = field(default_factory=set)
    types: set[str] = field(default_factory=set)
    colors: set[str] = field(default_factory=set)
    regions: set[str] = field(default_factory=set)
    relations: set[str] = field(default_factory=set)

    @staticmethod
    def of(symbols) -> "Constraints":
        c = Constraints()
        for s in symbols:
            kind, arg = sy.split(s)
            if kind == "object":
                c.objects.add(arg)
            elif kind == "object_type":
                c.types.add(arg)
            elif kind == "color":
                c.colors.add(arg)
            elif kind == "region":
                c.regions.add(arg)
            elif kind == "spatial_relation":
                c.relations.add(arg)
        return c

    @property
    def describes_objects(self) -> bool:
        """A set of objects is described only by naming objects or an object class."""
        return bool(self.objects or self.types)


class WorldArrays:
    """Per-object arrays of a world model: ids, class/colour/scene indices, distance to the robot."""

    def __init__(self, world: WorldModel):
        self.world = world
        objs = world.objects
        self.n = len(objs)
        self.ids = [o.id for o in objs]
        self.index = {oid: i for i, oid in enumerate(self.ids)}
        self.cls = np.array([CLS_INDEX.get(o.cls, -1) for o in objs], dtype=np.int64)
        self.color = np.array([COLOR_INDEX.get(o.color, -1) if o.color else -1 for o in objs], dtype=np.int64)
        self.scene = np.array([SCENE_INDEX.get(o.scene, -1) if o.scene else -1 for o in objs], dtype=np.int64)
        xy = np.array([[float(o.center[0]), float(o.center[1])] for o in objs], dtype=float).reshape(-1, 2)
        p = world.robot_pose
        self.dist = np.hypot(xy[:, 0] - p.x, xy[:, 1] - p.y) if self.n else np.zeros(0)


def _member(values: np.ndarray, allowed: set[str], index: dict[str, int]) -> np.ndarray:
    idx = np.array([index[a] for a in allowed if a in index], dtype=np.int64)
    return np.isin(values, idx)


def candidates(c: Constraints, wa: WorldArrays) -> np.ndarray:
    """Boolean mask over the objects: those the constraints describe (empty if they describe none)."""
    if not c.describes_objects or wa.n == 0:
        return np.zeros(wa.n, bool)
    mask = np.ones(wa.n, bool)
    if c.objects:
        mask &= np.isin(np.arange(wa.n), [wa.index[o] for o in c.objects if o in wa.index])
    if c.types:
        mask &= _member(wa.cls, c.types, CLS_INDEX)
    if c.colors:
        mask &= _member(wa.color, c.colors, COLOR_INDEX)
    if c.regions:
        mask &= _member(wa.scene, c.regions, SCENE_INDEX)
    return mask


def extremes(mask: np.ndarray, dist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(is nearest in C, is farthest in C) as boolean masks; both empty when C is empty."""
    near = np.zeros(len(mask), bool)
    far = np.zeros(len(mask), bool)
    if mask.any():
        d = np.where(mask, dist, np.inf)
        near[int(np.argmin(d))] = True
        d = np.where(mask, dist, -np.inf)
        far[int(np.argmax(d))] = True
    return near, far


def referents(c: Constraints, wa: WorldArrays) -> np.ndarray:
    """The objects a phrase with these child constraints refers to: C, narrowed by a superlative."""
    mask = candidates(c, wa)
    near, far = extremes(mask, wa.dist)
    if "nearest" in c.relations:
        mask = mask & near
    if "farthest" in c.relations:
        mask = mask & far
    return mask
