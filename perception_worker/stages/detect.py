"""``detector(<cls>)``: the object detector on the colour image, reporting only the asked-for classes."""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from shared.detection import Detection, Detector


def detect(detector: Detector, rgb: np.ndarray, classes: Sequence[str], min_score: float) -> list[Detection]:
    """Detections of ``classes`` with score ≥ ``min_score``, boxes clipped to the image, in a stable order."""
    if not classes:
        return []
    wanted = set(classes)
    h, w = rgb.shape[:2]
    out = []
    for d in detector.detect(rgb, classes=tuple(classes)):
        if d.cls not in wanted or d.score < min_score:
            continue  # a detector may ignore the subset; never report what was not asked for
        x0, y0, x1, y1 = (float(v) for v in d.box)
        x0, x1 = max(0.0, min(x0, x1)), min(float(w), max(x0, x1))
        y0, y1 = max(0.0, min(y0, y1)), min(float(h), max(y0, y1))
        if x1 - x0 >= 2 and y1 - y0 >= 2:
            out.append(Detection(d.cls, float(d.score), (x0, y0, x1, y1)))
    out.sort(key=lambda d: (d.cls, -d.score, d.box))
    return out
