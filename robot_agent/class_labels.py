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
the worker on its JPEG, so the margin between the two thresholds (0.2 against 0.367) absorbs the
difference the compression makes to the scores.
"""
from __future__ import annotations

import numpy as np

from detectors import load_detector
from shared.detection import Detector

SHOWS_THRESHOLD = 0.2  # the robot's score threshold for class labels (the worker's detector: 0.367)


class ClassLabeller:
    """Labels keyframes with the classes a detector finds in them (each with its best score)."""

    def __init__(self, detector: Detector | None = None, threshold: float = SHOWS_THRESHOLD):
        self.threshold = float(threshold)
        self.detector = detector if detector is not None else load_detector("cnlu", score_threshold=self.threshold)

    def label(self, rgb: np.ndarray) -> dict[str, float]:
        best: dict[str, float] = {}
        for d in self.detector.detect(rgb):
            if d.score >= self.threshold and d.score > best.get(d.cls, 0.0):
                best[d.cls] = round(float(d.score), 3)
        return dict(sorted(best.items()))
