"""What a keyframe shows: the object classes the robot's detector finds in it.

The robot labels every stored RGB-D frame with the classes its detector reports at a low score
threshold (``RGBD.shows``: class → best score), and its store serves each frame also under
``robots/<r>/shows/<place>/<class>/rgbd/<seq>`` (``robot_agent/places_index.py``). A perception
worker asked for P*'s classes in z*'s places then fetches only the frames that may show them:
the paper's observation filtering, applied to the classes as well as to the scene.

The labels must not lose a frame the baseline would use. The worker detects with the same
network at its own threshold (the shipped detector's 0.367); a frame where it finds a class is
labelled with that class whenever the robot's threshold is lower, since a lower threshold keeps
every box a higher one keeps (same peaks, same suppression). The robot runs on the raw image and
the worker on its JPEG decoded at the network's size, so the margin between the two thresholds
absorbs what the compression and the decode change in the scores: with the shipped detector the
worker's score of a class was at most 0.042 above the robot's best for it (1 087 detections on 600
raw simulator frames of both sites, ``docs/results.md``), so the robot labels at 0.3 against the
worker's 0.367 (margin 0.067). A 0.2 threshold (the first one) gave 66 % more (frame, class)
labels on the two recorded routes (1 518 against 914) and no frame more in which the worker places
an object; every such frame is fetched, decoded and run through the network for nothing. Other detectors (a real-image NanoDet in ``robot-agent replay-rgbd --detector``), whose
score differences were not measured, keep the low :data:`SHOWS_THRESHOLD`.
"""
from __future__ import annotations

import numpy as np

from detectors import load_detector
from shared.detection import Detector

SHOWS_THRESHOLD = 0.2  # the robot's class-label threshold for a detector other than the shipped one
CNLU_SHOWS_THRESHOLD = 0.3  # ... for the shipped detector (the worker's threshold: 0.367; see the module's note)


class ClassLabeller:
    """Labels keyframes with the classes a detector finds in them (each with its best score)."""

    def __init__(self, detector: Detector | None = None, threshold: float | None = None):
        """``detector``: default the shipped one; ``threshold``: default :data:`CNLU_SHOWS_THRESHOLD` for the
        shipped detector, :data:`SHOWS_THRESHOLD` for another."""
        if threshold is None:
            threshold = CNLU_SHOWS_THRESHOLD if detector is None else SHOWS_THRESHOLD
        self.threshold = float(threshold)
        self.detector = detector if detector is not None else load_detector("cnlu", score_threshold=self.threshold)

    def label(self, rgb: np.ndarray) -> dict[str, float]:
        best: dict[str, float] = {}
        for d in self.detector.detect(rgb):
            if d.score >= self.threshold and d.score > best.get(d.cls, 0.0):
                best[d.cls] = round(float(d.score), 3)
        return dict(sorted(best.items()))
