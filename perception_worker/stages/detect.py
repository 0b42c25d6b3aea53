"""``detector(<cls>)``: the object detector on the colour image, reporting only the asked-for classes.

A network pass scores all of its classes whatever is asked, so they compete before the subset
is taken: where boxes of different classes overlap (IoU above ``cross_iou``) only the
best-scoring one stands. A cup that the network scores higher as a ball is then not reported
as a cup when only cups are asked for, and the baseline B (every class) and AP (a subset)
agree on what each object is. ``detector`` here is one pass (see
``shared.detection.detector_passes``): the classes of one pass compete, those of different
passes do not, so a pass that is not needed for the asked classes is not run.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from detectors.boxes import iou_matrix
from shared.detection import Detection, Detector


def cross_class_suppression(dets: list[Detection], iou: float) -> list[Detection]:
    """Drop every detection overlapping a better-scoring one of another class by more than ``iou``."""
    if len(dets) < 2 or iou >= 1.0:
        return dets
    order = sorted(range(len(dets)), key=lambda i: -dets[i].score)
    boxes = np.array([dets[i].box for i in order], float)
    ious = iou_matrix(boxes, boxes)
    keep: list[int] = []
    for a in range(len(order)):
        if all(ious[a, b] <= iou or dets[order[a]].cls == dets[order[b]].cls for b in keep):
            keep.append(a)
    return [dets[order[a]] for a in sorted(keep)]


def detect(detector: Detector, rgb: np.ndarray, classes: Sequence[str], min_score: float,
           cross_iou: float = 1.0, class_min_score: Mapping[str, float] | None = None) -> list[Detection]:
    """Detections of ``classes`` with score ≥ ``min_score`` (``class_min_score``: per class, where a
    detector's scores for it run low), boxes clipped to the image, in a stable order.
    ``cross_iou`` < 1: the classes compete first (see the module's note)."""
    if not classes:
        return []
    wanted = set(classes)
    h, w = rgb.shape[:2]
    found = []
    compete = cross_iou < 1.0
    for d in detector.detect(rgb, classes=None if compete else tuple(classes)):
        if d.score < (class_min_score or {}).get(d.cls, min_score) or not (compete or d.cls in wanted):
            continue
        x0, y0, x1, y1 = (float(v) for v in d.box)
        x0, x1 = max(0.0, min(x0, x1)), min(float(w), max(x0, x1))
        y0, y1 = max(0.0, min(y0, y1)), min(float(h), max(y0, y1))
        if x1 - x0 >= 2 and y1 - y0 >= 2:
            found.append(Detection(d.cls, float(d.score), (x0, y0, x1, y1)))
    if compete:
        found = cross_class_suppression(found, cross_iou)
    out = [d for d in found if d.cls in wanted]  # never report what was not asked for
    out.sort(key=lambda d: (d.cls, -d.score, d.box))
    return out
