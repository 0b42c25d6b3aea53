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
from robot_agent.scene_classifier import (SceneClassifier, SceneModel, appearance_features, detected_classes,
                                          fit_scene_model)
from shared.vocabulary import OBJECT_CLASSES

DETECTION_FLOOR = 0.2  # keep detections down to this score so the model's threshold can be tuned later


def detect_frames(detector, frames: Sequence[SiteFrame]) -> list[list]:
    return [detector.detect(f.image, score_threshold=DETECTION_FLOOR) for f in frames]


def learn_scene_model(frames: Sequence[SiteFrame], detections: Sequence[list], score_threshold: float = 0.4,
                      min_information: float = 0.02, switch: float = 0.01, evidence_weight: float = 0.5,
                      meta: dict | None = None, appearance_weight: float | None = None,
                      features: np.ndarray | None = None) -> SceneModel:
    """The scene model of labelled frames as the detector saw them; with ``appearance_weight``
    (not None) also the appearance term (``features``: the frames' appearance features, if
    already computed)."""
    use = [i for i, f in enumerate(frames) if f.label]
    data = [(detected_classes(detections[i], score_threshold), frames[i].label) for i in use]
    app = None
    if appearance_weight is not None:
        app = features[use] if features is not None else np.stack([appearance_features(frames[i].image) for i in use])
    return fit_scene_model(data, OBJECT_CLASSES, min_information=min_information, switch=switch,
                           evidence_weight=evidence_weight, score_threshold=score_threshold, meta=meta,
                           appearance_features=app, appearance_weight=appearance_weight or 0.0)


def run_route(model: SceneModel, detections: Sequence[list], labels: Sequence[str] | None = None,
              images: Sequence[np.ndarray] | None = None) -> list[str]:
    """Smoothed labels of a route's frames, in order (``images``: the frames, for the appearance term)."""
    clf = SceneClassifier(model, labels=labels)
    clf.reset()
    if images is None:
        return [clf.update(d) for d in detections]
    return [clf.update(d, image=im) for d, im in zip(detections, images)]


def confusion(truth: Sequence[str], predicted: Sequence[str], labels: Sequence[str]) -> np.ndarray:
    """Rows: true label, columns: predicted label (frames)."""
    idx = {lab: i for i, lab in enumerate(labels)}
    m = np.zeros((len(labels), len(labels)), int)
    for t, p in zip(truth, predicted):
        m[idx[t], idx[p]] += 1
    return m


def frame_accuracy(model: SceneModel, frames: Sequence[SiteFrame], detections: Sequence[list],
                   features: np.ndarray | None = None) -> float:
    """Unsmoothed per-frame accuracy (each frame on its own; ``features``: appearance features)."""
    hits = [model.labels[int(np.argmax(model.frame_loglik(detected_classes(d, model.score_threshold),
                                                          None if features is None else features[i])))] == f.label
            for i, (f, d) in enumerate(zip(frames, detections)) if f.label]
    return float(np.mean(hits)) if hits else float("nan")


def pick_hyperparameters(frames: Sequence[SiteFrame], detections: Sequence[list],
                         thresholds: Sequence[float] = (0.25, 0.3, 0.35, 0.4, 0.5, 0.6),
                         appearance_weights: Sequence[float | None] = (None,), folds: int = 4
                         ) -> tuple[float, float | None, float]:
    """The detection score threshold and appearance weight with the best ``folds``-fold
    cross-validated per-frame accuracy on the training frames (the route frames are never
    looked at); returns (threshold, appearance weight, accuracy)."""
    idx = np.arange(len(frames))
    features = None
    if any(w is not None for w in appearance_weights):
        features = np.stack([appearance_features(f.image) for f in frames])
    best = (thresholds[0], appearance_weights[0], -1.0)
    for t in thresholds:
        for w in appearance_weights:
            accs = []
            for k in range(folds):
                tr, te = idx[idx % folds != k], idx[idx % folds == k]
                m = learn_scene_model([frames[i] for i in tr], [detections[i] for i in tr], score_threshold=t,
                                      appearance_weight=w, features=None if features is None else features[tr])
                accs.append(frame_accuracy(m, [frames[i] for i in te], [detections[i] for i in te],
                                           None if (features is None or w is None) else features[te]))
            if np.mean(accs) > best[2]:
                best = (t, w, float(np.mean(accs)))
    return best


def pick_threshold(frames: Sequence[SiteFrame], detections: Sequence[list],
                   candidates: Sequence[float] = (0.25, 0.3, 0.35, 0.4, 0.5, 0.6)) -> float:
    """The detection score threshold with the best cross-validated per-frame accuracy (objects only)."""
    return pick_hyperparameters(frames, detections, candidates, (None,), folds=2)[0]
