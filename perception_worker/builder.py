"""Assemble a world model from per-frame results as they arrive: counts, per-stage times,
skipped frames, then fusion."""
from __future__ import annotations

import time
from collections import defaultdict

from perception_worker.config import FusionConfig
from perception_worker.fusion import fuse
from perception_worker.observation import FrameResult
from perception_worker.plan import Plan
from shared.depth_check import DEPTH_SCALE_SUSPECT, check_sizes
from shared.geometry import Pose2D
from shared.world import WorldModel

MIN_SIZED_PER_REQUEST = 5  # sized detections over a request needed to call its depth scale suspect


class WorldModelBuilder:
    def __init__(self, plan: Plan, scenes: list[str] | None, fusion: FusionConfig, partial: bool = False):
        self.plan, self.scenes, self.fusion = plan, scenes, fusion
        self.partial = partial  # a shard of a larger request: keep every object, the merger filters
        self.results: list[FrameResult] = []
        self.bytes = 0
        self.skipped: list[tuple[int | None, str]] = []
        self.timings: dict[str, float] = defaultdict(float)
        self.cache_hits = self.cache_misses = 0

    def add(self, r: FrameResult, nbytes: int) -> None:
        self.results.append(r)
        self.bytes += nbytes
        for k, v in r.timings.items():
            self.timings[k] += v
        self.cache_hits += r.cache_hits
        self.cache_misses += r.cache_misses

    def skip(self, seq: int | None, reason: str, nbytes: int = 0) -> None:
        self.skipped.append((seq, reason))
        self.bytes += nbytes

    def _fused(self):
        obs = [o for r in sorted(self.results, key=lambda r: r.seq) for o in r.objects]
        cfg = self.fusion.model_copy(update={"min_observations": 1, "min_confidence": 0.0, "weak_min_observations": 1,
                                             "weak_min_confidence": 0.0,
                                             "compete_radius": 0.0}) if self.partial else self.fusion
        return fuse(obs, cfg)

    def snapshot(self) -> WorldModel:
        """The world model of the frames processed so far (shown to viewers while it is built)."""
        latest = max(self.results, key=lambda r: r.seq, default=None)
        return WorldModel(objects=self._fused(), robot_pose=Pose2D(*latest.robot_pose) if latest else Pose2D(0, 0, 0),
                          scenes=self.scenes, classifiers=self.plan.symbols,
                          frames=len(self.results) + len(self.skipped), bytes_fetched=self.bytes)

    def finish(self) -> WorldModel:
        t0 = time.perf_counter()
        objects = self._fused()
        self.timings["fusion"] += time.perf_counter() - t0
        latest = max(self.results, key=lambda r: r.seq, default=None)
        pose = Pose2D(*latest.robot_pose) if latest else Pose2D(0.0, 0.0, 0.0)
        timings = dict(self.timings)
        timings["frames_skipped"] = float(len(self.skipped))
        timings["cache_hits"] = float(self.cache_hits)
        timings["cache_misses"] = float(self.cache_misses)
        wm = WorldModel(objects=objects, robot_pose=pose, scenes=self.scenes, classifiers=self.plan.symbols,
                        frames=len(self.results) + len(self.skipped), bytes_fetched=self.bytes, timings=timings,
                        detections_before_fusion=sum(r.detections for r in self.results),
                        detections_after_fusion=len(objects))
        self._check_sizes(wm)
        return wm

    def _check_sizes(self, wm: WorldModel) -> None:
        """Objects consistently 0.2x or 5x their classes' size over the request: the robot's depth scale is
        wrong (millimetres declared as 1/5000 m pass the robot's depth check when the room stays plausible).
        The model then carries the code ``depth_scale_suspect`` and the line naming the scale that fits."""
        ratios = [v for r in self.results for v in r.size_ratios]
        units = [r.depth_units for r in self.results if r.depth_units > 0]
        if not units:
            return
        res = check_sizes(ratios, sorted(units)[len(units) // 2], min_sized=MIN_SIZED_PER_REQUEST)
        if not res.ok:
            wm.input_codes.append(DEPTH_SCALE_SUSPECT)
            wm.warnings.append(f"[{DEPTH_SCALE_SUSPECT}] the robot's depth looks mis-scaled: {res.line} "
                               "(the robot's camera model: replay-rgbd / the camera file)")
