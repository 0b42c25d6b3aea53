"""Fusion: detections of one physical object across frames become one world object.

Evidence (a single-frame detection, or a partial world object from another worker) is taken
in a fixed order; each joins the nearest cluster of its class whose centre lies within a
size-aware radius (``factor × the larger footprint side``, clipped), or starts a new one.
A cluster's centre is the weighted mean of its detections (a box cut by the image edge
weighs less: its centre is less certain), its colour the weighted majority, its
confidence the noisy-or of its scores. Ids are assigned after fusion from a sort of the
result, so the same input always yields the same ids. Detections that were not placed in
the map frame (``pose`` off) are not fused: each becomes its own object.

Weak evidence (a detection the depth stage placed only with the far range,
``PipelineConfig.far_range``) fuses like any other, but a cluster made of weak evidence alone
stands only when other frames confirm it: seen in ``weak_min_observations`` frames with a
noisy-or confidence of ``weak_min_confidence`` (docs/results.md, "Recall from the frames there
are"). One strong detection makes the whole cluster strong. Partial world models keep their
weak objects (``WorldObject.weak``) for the merger to confirm. A weak object yields its place to
an object of another class there that rests on more evidence (:func:`compete`): seen from afar,
one appliance is taken for another (a microwave for a monitor) in some frames.
"""
from __future__ import annotations

from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from perception_worker.config import FusionConfig
from perception_worker.observation import ObjectObservation
from shared.world import WorldObject


@dataclass(slots=True)
class Evidence:
    cls: str
    center: np.ndarray
    weight: float  # the detections it stands for, each counted with its weight
    miss: float  # product of (1 - score) over its detections (noisy-or complement)
    size: np.ndarray | None = None
    yaw: float | None = None
    colors: Counter = field(default_factory=Counter)
    scenes: Counter = field(default_factory=Counter)
    observations: set[int] = field(default_factory=set)
    fusable: bool = True
    strong: bool = True  # some detection of it was placed within the depth range
    members: list = field(default_factory=list)  # (frame, centre) of each single-frame detection in it
    whole: bool = True  # some detection of it was not cut by the image's edge (full weight)

    @staticmethod
    def of_observation(o: ObjectObservation) -> "Evidence":
        w = float(o.weight)
        return Evidence(o.cls, np.asarray(o.center, float), w, 1.0 - float(o.score),
                        None if o.size is None else np.asarray(o.size, float), o.yaw,
                        Counter({o.color: w}) if o.color else Counter(), Counter({o.scene: w}), {o.seq}, o.in_map,
                        not o.weak, [(o.seq, np.asarray(o.center, float))], o.weight >= 1.0)

    @staticmethod
    def of_object(o: WorldObject) -> "Evidence":
        n = float(max(len(o.observations), 1))
        return Evidence(o.cls, np.asarray(o.center, float), n, 1.0 - float(o.score),
                        None if o.size is None else np.asarray(o.size, float), o.yaw,
                        Counter({o.color: n}) if o.color else Counter(),
                        Counter({o.scene: n}) if o.scene else Counter(), set(o.observations), strong=not o.weak,
                        members=[(s, np.asarray(o.center, float)) for s in o.observations])

    def sort_key(self):
        return (min(self.observations, default=-1), self.cls, round(float(self.center[0]), 4), round(float(self.center[1]), 4))

    def absorb(self, e: "Evidence") -> None:
        w = self.weight + e.weight
        self.center = (self.center * self.weight + e.center * e.weight) / w
        if e.size is not None:
            self.size = e.size if self.size is None else (self.size * self.weight + e.size * e.weight) / w
        if self.yaw is None:
            self.yaw = e.yaw
        self.weight = w
        self.miss *= e.miss
        self.colors.update(e.colors)
        self.scenes.update(e.scenes)
        self.observations |= e.observations
        self.strong = self.strong or e.strong
        self.members += e.members
        self.whole = self.whole or e.whole

    def stands(self, cfg: FusionConfig) -> bool:
        """Whether the fused object is kept: seen often and surely enough, of a size and at a height
        its class can have, its views agreeing in 3-D, and, resting on weak evidence alone, confirmed
        by other frames."""
        n, confidence = len(self.observations), 1.0 - self.miss
        if n < cfg.class_min_observations.get(self.cls, cfg.min_observations) or confidence < cfg.min_confidence:
            return False
        if not self.plausible(cfg) or (cfg.agree_views and self.agreeing(cfg) < cfg.agree_views):
            return False
        return self.strong or (n >= cfg.weak_min_observations and confidence >= cfg.weak_min_confidence)

    def plausible(self, cfg: FusionConfig) -> bool:
        """Size, height and thickness priors of the class (:attr:`FusionConfig.class_size`, ``class_height``,
        ``class_thickness``); an object seen only cut by the image's edge measures small, so only its upper
        size bound counts (its points' height span still does: a cut chair is no 1 cm slab)."""
        size, height = cfg.class_size.get(self.cls), cfg.class_height.get(self.cls)
        if size is not None and self.size is not None:
            side = float(np.max(self.size[:2]))
            if side > size[1] or (self.whole and side < size[0]):
                return False
        if self.size is not None and float(self.size[2]) < cfg.class_thickness.get(self.cls, 0.0):
            return False
        return height is None or height[0] <= float(self.center[2]) <= height[1]

    def agreeing(self, cfg: FusionConfig) -> int:
        """The frames whose detection lies within the agreement radius of the fused centre (3-D)."""
        r = max(cfg.agree_min, cfg.agree_factor * cfg.class_extent.get(self.cls, 0.5))
        return len({seq for seq, c in self.members if float(np.linalg.norm(c - self.center)) <= r})


def radius(cfg: FusionConfig, *sizes: np.ndarray | None, cls: str | None = None) -> float:
    """Association radius: ``factor`` × the larger footprint side measured (at most the class's
    size bound, ``class_size``), or of the class's typical extent when that is larger (a big
    object seen in part from each side measures small, and two of its sightings would otherwise
    stay apart), clipped."""
    known = [float(np.max(s[:2])) for s in sizes if s is not None]
    bound = cfg.class_size.get(cls) if cls else None
    if bound is not None:  # a size the class cannot have (a box's depth caught the wall) draws no wider radius
        known = [min(k, bound[1]) for k in known]
    prior = cfg.class_extent.get(cls) if cls else None
    if prior is not None:
        known.append(prior)
    if not known:
        return cfg.default_radius
    return float(np.clip(cfg.radius_size_factor * max(known), cfg.radius_min, cfg.radius_max))


def compete(kept: list[Evidence], cfg: FusionConfig) -> list[Evidence]:
    """One place, one object: an object resting on weak evidence alone yields to an object of
    another class within ``compete_radius`` of it that is strong, or weak and seen in more
    frames (then: more surely); and any object yields to one of another class within
    ``yield_radius`` (3-D) seen in ``yield_ratio`` times as many frames (a keyboard taken for a
    sink in a few frames). Decided on the objects as they stand, so the order of the evidence
    does not matter."""
    if cfg.compete_radius <= 0 and cfg.yield_radius <= 0:
        return kept

    def rank(c: Evidence):
        return (c.strong, len(c.observations), 1.0 - c.miss)

    def beaten(c: Evidence) -> bool:
        weak = not c.strong and any(o.cls != c.cls and rank(o) > rank(c) and
                                    float(np.hypot(*(o.center[:2] - c.center[:2]))) <= cfg.compete_radius for o in kept)
        return weak or (cfg.yield_radius > 0 and any(
            o.cls != c.cls and o.strong and len(o.observations) >= cfg.yield_ratio * len(c.observations)
            and float(np.linalg.norm(o.center - c.center)) <= cfg.yield_radius for o in kept))

    return [c for c in kept if not beaten(c)]


def fuse_evidence(evidence: Iterable[Evidence], cfg: FusionConfig) -> list[WorldObject]:
    clusters: list[Evidence] = []
    for e in sorted(evidence, key=Evidence.sort_key):
        best = None
        if e.fusable:
            near = sorted(((float(np.hypot(*(c.center[:2] - e.center[:2]))), i) for i, c in enumerate(clusters)
                           if c.cls == e.cls and c.fusable), key=lambda t: t[0])
            apart = cfg.split_factor * cfg.class_extent.get(e.cls, 0.5)
            for d, i in near:
                c = clusters[i]
                if d > radius(cfg, c.size, e.size, cls=e.cls):
                    break
                if cfg.split_frames and c.observations & e.observations and d >= apart:
                    continue  # the detector told the two apart in one frame: neighbours, not one object
                best = c
                break
        if best is None:
            clusters.append(e)
        else:
            best.absorb(e)
    kept = compete([c for c in clusters if c.stands(cfg)], cfg)
    kept.sort(key=lambda c: (c.cls, min(c.observations, default=-1), round(float(c.center[0]), 3), round(float(c.center[1]), 3)))
    out, count = [], Counter()
    for c in kept:
        count[c.cls] += 1
        out.append(WorldObject(id=f"{c.cls}_{count[c.cls]}", cls=c.cls, center=c.center, size=c.size, yaw=c.yaw,
                               color=c.colors.most_common(1)[0][0] if c.colors else None,
                               score=1.0 - c.miss, scene=c.scenes.most_common(1)[0][0] if c.scenes else None,
                               observations=sorted(c.observations), weak=not c.strong))
    return out


def fuse(observations: Iterable[ObjectObservation], cfg: FusionConfig | None = None) -> list[WorldObject]:
    """World objects from single-frame detections."""
    return fuse_evidence((Evidence.of_observation(o) for o in observations if o.center is not None), cfg or FusionConfig())


def merge(partials: Iterable[Iterable[WorldObject]], cfg: FusionConfig | None = None) -> list[WorldObject]:
    """Merge partial world models (from several workers) with the same fusion."""
    return fuse_evidence((Evidence.of_object(o) for p in partials for o in p), cfg or FusionConfig())
