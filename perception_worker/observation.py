"""What the pipeline extracts from one frame: one record per detection, and the frame's summary."""
from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np


@dataclass(slots=True)
class ObjectObservation:
    """One detection after the requested stages.

    ``center`` is in the map frame when ``in_map`` (the ``pose`` stage ran), otherwise in the
    base frame of the robot that took frame ``seq``; it is None when no 3D point backed it.
    """

    cls: str
    score: float
    box: tuple[float, float, float, float]
    seq: int
    scene: str
    center: np.ndarray | None = None
    size: np.ndarray | None = None
    yaw: float | None = None
    color: str | None = None
    in_map: bool = False
    weight: float = 1.0  # fusion weight (a box cut by the image edge counts less)
    weak: bool = False  # placed only with the far range (PipelineConfig.far_range): needs confirming by other frames

    def to_dict(self) -> dict:
        return {"cls": self.cls, "score": self.score, "box": list(self.box), "seq": self.seq, "scene": self.scene,
                "center": None if self.center is None else [float(v) for v in self.center],
                "size": None if self.size is None else [float(v) for v in self.size],
                "yaw": self.yaw, "color": self.color, "in_map": self.in_map,
                "weight": self.weight, "weak": self.weak}

    @staticmethod
    def from_dict(d: dict) -> "ObjectObservation":
        return ObjectObservation(d["cls"], float(d["score"]), tuple(d["box"]), int(d["seq"]), d["scene"],
                                 None if d["center"] is None else np.asarray(d["center"], float),
                                 None if d["size"] is None else np.asarray(d["size"], float),
                                 d["yaw"], d["color"], bool(d["in_map"]), float(d.get("weight", 1.0)),
                                 bool(d.get("weak", False)))


@dataclass(slots=True)
class FrameResult:
    seq: int
    scene: str
    robot_pose: tuple[float, float, float]
    objects: list[ObjectObservation] = field(default_factory=list)
    detections: int = 0  # detections reported by the detector (before dropping point-less ones)
    timings: dict[str, float] = field(default_factory=lambda: defaultdict(float))
    cache_hits: int = 0
    cache_misses: int = 0
    needs_depth: bool = False  # returned before the geometry stages: fetch the depth image, process again
    pending: dict | None = None  # then: the detector's results (class → [[score, box], ...]) to reuse
    size_ratios: list[float] = field(default_factory=list)  # per sized detection: its size at this depth / its class's
    depth_units: float = 0.0  # the frame's depth units per metre, as the robot declared them (0: no depth)

    def to_dict(self) -> dict:
        return {"seq": self.seq, "scene": self.scene, "robot_pose": list(self.robot_pose),
                "objects": [o.to_dict() for o in self.objects], "detections": self.detections,
                "timings": dict(self.timings), "cache_hits": self.cache_hits, "cache_misses": self.cache_misses,
                "needs_depth": self.needs_depth, "pending": self.pending, "size_ratios": list(self.size_ratios),
                "depth_units": self.depth_units}

    @staticmethod
    def from_dict(d: dict) -> "FrameResult":
        r = FrameResult(d["seq"], d["scene"], tuple(d["robot_pose"]), [ObjectObservation.from_dict(o) for o in d["objects"]],
                        d["detections"], defaultdict(float, d["timings"]), d["cache_hits"], d["cache_misses"],
                        bool(d.get("needs_depth", False)), d.get("pending"),
                        [float(v) for v in d.get("size_ratios", [])], float(d.get("depth_units", 0.0)))
        return r

    def merge_timings(self, earlier: "FrameResult") -> None:
        """Add the stage times and cache counts of an earlier pass over the same frame."""
        for k, v in earlier.timings.items():
            self.timings[k] += v
        self.cache_hits += earlier.cache_hits
        self.cache_misses += earlier.cache_misses
