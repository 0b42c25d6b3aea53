"""The robot's side of pose revisions: which localiser frame each stored observation was taken at,
and the optimised pose of every one of them after each re-solve of the pose graph.

The agent notes, for every stored observation, the localiser's frame index and kiss-icp's own
(uncorrected) pose at that frame (:meth:`PoseRevisions.note`). After a solve of the loop
closer's graph it calls :meth:`PoseRevisions.revise`: each observation's pose becomes the
corrected pose of its frame, ``corrected(k) ∘ odom(k)⁻¹ ∘ odom``, with ``k`` the latest keyframe
at or before it, that correction moved towards the next keyframe's where there is one
(:func:`robot_agent.localization.loop_closure.corrected_poses`, which
:meth:`~robot_agent.localization.loop_closure.LoopCloser.trajectory` also uses). The result is one :class:`shared.pose_revisions.PoseRevision` per sensor
with a new revision number; listeners (the robot's service: a put on ``robots/<r>/map/poses/<sensor>``)
hear of each. The stored observations are not touched.
"""
from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import numpy as np

from robot_agent.localization.loop_closure import corrected_poses
from shared.geometry import Pose2D
from shared.pose_revisions import PoseRevision, RevisionError
from shared.vocabulary import SENSORS

log = logging.getLogger("cnlu.pose_revisions")


class PoseRevisions:
    """Stored observations' frames and the newest revision of their poses, per sensor (thread-safe)."""

    def __init__(self, robot: str = ""):
        self.robot = robot
        self._lock = threading.Lock()
        self._noted: dict[str, tuple[list[int], list[int], list[tuple[float, float, float]]]] = {
            s: ([], [], []) for s in SENSORS}  # sensor → (seqs, frame indices, kiss-icp poses)
        self._latest: dict[str, PoseRevision] = {}
        self.revision = 0
        self.listeners: list[Callable[[PoseRevision], None]] = []
        self.revise_seconds: list[float] = []

    def note(self, sensor: str, seq: int, frame: int, odometry_pose: Pose2D) -> None:
        """Observation ``seq`` of ``sensor`` was taken at localiser frame ``frame``, where kiss-icp said ``odometry_pose``."""
        with self._lock:
            seqs, frames, poses = self._noted[sensor]
            seqs.append(int(seq))
            frames.append(int(frame))
            poses.append(odometry_pose.as_tuple())

    def noted(self, sensor: str) -> int:
        with self._lock:
            return len(self._noted[sensor][0])

    def latest(self, sensor: str) -> PoseRevision | None:
        """The newest revision of ``sensor``'s poses (None before the first)."""
        with self._lock:
            return self._latest.get(sensor)

    def revise(self, loops) -> int:
        """A new revision from the loop closer's current graph (``loops``: a
        :class:`~robot_agent.localization.loop_closure.LoopCloser`); returns its number (0: nothing to revise)."""
        t0 = time.perf_counter()
        if not loops.keyframes:
            return 0
        out: list[PoseRevision] = []
        with self._lock:
            noted = {s: (np.array(a, np.int64), np.array(b, np.int64), np.array(c, float).reshape(-1, 3))
                     for s, (a, b, c) in self._noted.items() if a}
        if not noted:
            return 0
        revision = self.revision + 1
        now = time.time()
        revised_all = corrected_poses(loops, np.concatenate([f for _, f, _ in noted.values()]),
                                      np.concatenate([p for _, _, p in noted.values()]))  # every sensor in one pass
        ends = np.cumsum([len(q) for q, _, _ in noted.values()])
        for (sensor, (seqs, _, _)), revised in zip(noted.items(), np.split(revised_all, ends[:-1])):
            try:
                out.append(PoseRevision(self.robot, sensor, revision, now, seqs, revised))
            except RevisionError as e:  # a graph gone wrong: keep the last good revision
                log.warning("pose revision %d of %s refused: %s", revision, sensor, e)
                return 0
        with self._lock:
            self.revision = revision
            for r in out:
                self._latest[r.sensor] = r
        self.revise_seconds.append(time.perf_counter() - t0)
        for r in out:
            for listener in self.listeners:
                try:
                    listener(r)
                except Exception:  # a failed put must not stop the drive
                    log.exception("pose revision listener failed")
        return revision
