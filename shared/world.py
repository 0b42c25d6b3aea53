"""World models Υ: the objects a perception run produced (or the site's true objects)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from shared.geometry import Pose2D
from shared.messages import WorldModelMsg, WorldObjectMsg


@dataclass(slots=True)
class WorldObject:
    id: str
    cls: str
    center: np.ndarray  # (x, y, z) map frame, metres
    color: str | None = None
    size: np.ndarray | None = None
    yaw: float | None = None
    score: float = 1.0
    scene: str | None = None  # the place it stands in (or, without a place map, its frames' label)
    observations: list[int] = field(default_factory=list)
    scene_confidence: float | None = None  # the place map's confidence in ``scene`` (None: no map)
    weak: bool = False  # rests only on detections placed beyond the depth range, confirmed by several frames

    def to_msg(self) -> WorldObjectMsg:
        return WorldObjectMsg(id=self.id, cls=self.cls, color=self.color, center=[float(v) for v in self.center],
                              size=None if self.size is None else [float(v) for v in self.size],
                              yaw=None if self.yaw is None else float(self.yaw), score=float(self.score),
                              scene=self.scene, observations=list(self.observations),
                              scene_confidence=self.scene_confidence, weak=self.weak)

    @staticmethod
    def from_msg(m: WorldObjectMsg) -> "WorldObject":
        return WorldObject(id=m.id, cls=m.cls, center=np.asarray(m.center, float), color=m.color,
                           size=None if m.size is None else np.asarray(m.size, float), yaw=m.yaw, score=m.score,
                           scene=m.scene, observations=list(m.observations), scene_confidence=m.scene_confidence,
                           weak=m.weak)


@dataclass(slots=True)
class WorldModel:
    objects: list[WorldObject]
    robot_pose: Pose2D
    scenes: list[str] | None = None
    classifiers: list[str] | None = None
    frames: int = 0
    bytes_fetched: int = 0
    timings: dict[str, float] = field(default_factory=dict)
    detections_before_fusion: int = 0
    detections_after_fusion: int = 0
    missing_classes: list[str] = field(default_factory=list)  # asked for, but the detector cannot report them
    warnings: list[str] = field(default_factory=list)
    frames_missing: int = 0  # frames the store had for the request that the model is not built from (partial)
    input_codes: list[str] = field(default_factory=list)  # why the model may not be the room (depth_scale_suspect)

    def __len__(self) -> int:
        return len(self.objects)

    def by_id(self, oid: str) -> WorldObject:
        for o in self.objects:
            if o.id == oid:
                return o
        raise KeyError(oid)

    def to_msg(self, robot: str, worker: str = "") -> WorldModelMsg:
        return WorldModelMsg(robot=robot, objects=[o.to_msg() for o in self.objects],
                             robot_pose=list(self.robot_pose.as_tuple()), scenes=self.scenes,
                             classifiers=self.classifiers, frames=self.frames, bytes_fetched=self.bytes_fetched,
                             timings=dict(self.timings), detections_before_fusion=self.detections_before_fusion,
                             detections_after_fusion=self.detections_after_fusion, worker=worker,
                             missing_classes=list(self.missing_classes), warnings=list(self.warnings),
                             frames_missing=self.frames_missing, input_codes=list(self.input_codes))

    @staticmethod
    def from_msg(m: WorldModelMsg) -> "WorldModel":
        return WorldModel(objects=[WorldObject.from_msg(o) for o in m.objects], robot_pose=Pose2D(*m.robot_pose),
                          scenes=m.scenes, classifiers=m.classifiers, frames=m.frames, bytes_fetched=m.bytes_fetched,
                          timings=dict(m.timings), detections_before_fusion=m.detections_before_fusion,
                          detections_after_fusion=m.detections_after_fusion, missing_classes=list(m.missing_classes),
                          warnings=list(m.warnings), frames_missing=m.frames_missing,
                          input_codes=list(m.input_codes))


def true_world(site, robot_pose: Pose2D | None = None) -> WorldModel:
    """The site's ground-truth objects as a world model in the *site* frame (no perception)."""
    objs = [WorldObject(id=o.id, cls=o.cls, center=o.center, color=o.color, size=np.asarray(o.size, float),
                        yaw=o.pose[2], score=1.0, scene=site.object_scene(o)) for o in site.objects]
    return WorldModel(objects=objs, robot_pose=robot_pose or site.start)
