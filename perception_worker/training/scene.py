"""Learning and evaluating the robot's scene classifier (``robot_agent/scene_classifier.py``).

The co-occurrence model is learned from frames at *random poses* inside both sites'
regions (not the route frames it is evaluated on), each labelled with its true region, as
the trained detector sees them. Evaluation runs the classifier, with its temporal
smoothing, over every camera frame of each site's route, against the true region label.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from perception_worker.training.site_frames import SiteFrame
from robot_agent.scene_classifier import SceneClassifier, SceneModel, detected_classes, fit_scene_model
from shared.vocabulary import OBJECT_CLASSES

DETECTION_FLOOR = 0.2  # keep detections down to this score so the model's threshold can be tuned later


def detect_frames(detector, frames: Sequence[SiteFrame]) -> list[list]:
    return [detector.detect(f.image, score_threshold=DETECTION_FLOOR) for f in frames]


def learn_scene_model(frames: Sequence[SiteFrame], detections: Sequence[list], score_threshold: float = 0.4,
                      min_information: float = 0.02, switch: float = 0.01, evidence_weight: float = 0.5,
                      meta: dict | None = None) -> SceneModel:
    data = [(detected_classes(d, score_threshold), f.label) for f, d in zip(frames, detections) if f.label]
    return fit_scene_model(data, OBJECT_CLASSES, min_information=min_information, switch=switch,
                           evidence_weight=evidence_weight, score_threshold=score_threshold, meta=meta)


def run_route(model: SceneModel, detections: Sequence[list], labels: Sequence[str] | None = None) -> list[str]:
    """Smoothed labels of a route's frames, in order."""
    clf = SceneClassifier(model, labels=labels)
    clf.reset()
    return [clf.update(d) for d in detections]


def confusion(truth: Sequence[str], predicted: Sequence[str], labels: Sequence[str]) -> np.ndarray:
    """Rows: true label, columns: predicted label (frames)."""
    idx = {lab: i for i, lab in enumerate(labels)}
    m = np.zeros((len(labels), len(labels)), int)
    for t, p in zip(truth, predicted):
        m[idx[t], idx[p]] += 1
    return m


def frame_accuracy(model: SceneModel, frames: Sequence[SiteFrame], detections: Sequence[list]) -> float:
    """Unsmoothed per-frame accuracy (each frame on its own)."""
    hits = [model.labels[int(np.argmax(model.frame_loglik(detected_classes(d, model.score_threshold))))] == f.label
            for f, d in zip(frames, detections) if f.label]
    return float(np.mean(hits)) if hits else float("nan")


def pick_threshold(frames: Sequence[SiteFrame], detections: Sequence[list],
                   candidates: Sequence[float] = (0.25, 0.3, 0.35, 0.4, 0.5, 0.6)) -> float:
    """The detection score threshold with the best two-fold cross-validated per-frame accuracy
    on the training frames (the route frames are never looked at)."""
    idx = np.arange(len(frames))
    folds = [idx % 2 == 0, idx % 2 == 1]
    best, best_acc = candidates[0], -1.0
    for t in candidates:
        accs = []
        for k in range(2):
            tr, te = folds[k], folds[1 - k]
            m = learn_scene_model([frames[i] for i in idx[tr]], [detections[i] for i in idx[tr]], score_threshold=t)
            accs.append(frame_accuracy(m, [frames[i] for i in idx[te]], [detections[i] for i in idx[te]]))
        if np.mean(accs) > best_acc:
            best, best_acc = t, float(np.mean(accs))
    return best
