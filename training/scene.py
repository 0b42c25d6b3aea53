"""Learning and evaluating the robot's scene classifier (``robot_agent/scene_classifier.py``).

The co-occurrence model is learned from frames at *random poses* inside both sites'
regions (not the route frames it is evaluated on), each labelled with its true region, as
the trained detector sees them. Evaluation runs the classifier, with its temporal
smoothing, over every camera frame of each site's route, against the true region label.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from robot_agent.scene_classifier import (
    SceneClassifier,
    SceneModel,
    appearance_features,
    detected_classes,
    fit_gaussian_term,
    fit_scene_model,
    scan_features,
)
from shared.site import load_site, site_path
from shared.vocabulary import OBJECT_CLASSES
from simulator.lidar import Lidar
from simulator.world import SimWorld
from training.site_frames import SiteFrame

DETECTION_FLOOR = 0.2  # keep detections down to this score so the model's threshold can be tuned later


def detect_frames(detector, frames: Sequence[SiteFrame]) -> list[list]:
    return [detector.detect(f.image, score_threshold=DETECTION_FLOOR) for f in frames]


def learn_scene_model(frames: Sequence[SiteFrame], detections: Sequence[list], score_threshold: float = 0.4,
                      min_information: float = 0.02, switch: float = 0.01, evidence_weight: float = 0.5,
                      meta: dict | None = None, appearance_weight: float | None = None,
                      features: np.ndarray | None = None, lookahead_m: float = 0.0) -> SceneModel:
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
                           appearance_features=app, appearance_weight=appearance_weight or 0.0,
                           lookahead_m=lookahead_m)


def simulate_scans(site: str, frames: Sequence[SiteFrame], seed: int = 0) -> list[np.ndarray]:
    """The simulated LIDAR's ranges at each frame's pose (the scan the robot takes with that
    camera frame; range noise and dropouts seeded with ``seed``)."""

    world, lidar, rng = SimWorld.from_site(load_site(site_path(site))), Lidar(), np.random.default_rng(seed)
    return [lidar.scan(world, f.pose, rng).ranges for f in frames]


def run_route(model: SceneModel, detections: Sequence[list], labels: Sequence[str] | None = None,
              images: Sequence[np.ndarray] | None = None, poses: Sequence | None = None,
              scans: Sequence[np.ndarray] | None = None, features: np.ndarray | None = None) -> list[str]:
    """Smoothed labels of a route's frames, in order (``images``: the frames, for the appearance
    term, or ``features``: their appearance features; ``poses``: the robot's poses, for the
    look-ahead; ``scans``: the LIDAR ranges taken with each frame, for the room-shape term)."""
    clf = SceneClassifier(model, labels=labels)
    clf.reset()
    n = len(detections)
    images = images if images is not None else [None] * n
    feats = features if features is not None else [None] * n
    poses = poses if poses is not None else [None] * n
    scans = scans if scans is not None else [None] * n
    return [clf.update(d, image=im, odom=p, scan=r, features=x)
            for d, im, p, r, x in zip(detections, images, poses, scans, feats)]


def add_room_term(model: SceneModel, frames: Sequence[SiteFrame], scans: Sequence[np.ndarray],
                  weight: float = 1.0) -> SceneModel:
    """The model with a room-shape term learned from labelled frames and the scans taken with them."""
    import dataclasses
    use = [i for i, f in enumerate(frames) if f.label in model.labels]
    y = np.array([model.labels.index(frames[i].label) for i in use])
    feats = np.stack([scan_features(scans[i]) for i in use])
    return dataclasses.replace(model, room=fit_gaussian_term(feats, y, len(model.labels), weight=weight),
                               room_beams=len(scans[0]))


Drive = tuple[Sequence[SiteFrame], Sequence[list], Sequence[str] | None, Sequence[np.ndarray] | None]


def tune_filter(model: SceneModel, drives: Sequence[Drive], switches: Sequence[float], lookaheads: Sequence[float],
                room_weights: Sequence[float | None] = (None,)) -> dict:
    """The HMM switch probability and look-ahead (and, for a model with a room-shape term, its
    weight) with the best mean per-frame accuracy over validation drives ``(frames, detections,
    site labels, scans)`` (not the evaluation route)."""
    import dataclasses
    features = [np.stack([appearance_features(f.image) for f in frames]) if model.appearance is not None else None
                for frames, *_ in drives]  # once per drive, not once per setting
    best = {"accuracy": -1.0}
    for rw in room_weights:
        room = dataclasses.replace(model.room, weight=rw) if rw is not None and model.room is not None else model.room
        for sw in switches:
            for la in lookaheads:
                m = dataclasses.replace(model, switch=sw, lookahead_m=la, room=room)
                accs = []
                for (frames, dets, labels, scans), feats in zip(drives, features):
                    pred = run_route(m, dets, labels, poses=[f.pose for f in frames], scans=scans, features=feats)
                    accs.append(float(np.mean([p == f.label for p, f in zip(pred, frames)])))
                if np.mean(accs) > best["accuracy"]:
                    best = {"switch": sw, "lookahead_m": la, "accuracy": float(np.mean(accs)),
                            "per_drive": [round(a, 4) for a in accs],
                            **({"room_weight": room.weight} if room is not None else {})}
    return best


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
                         appearance_weights: Sequence[float | None] = (None,),
                         temperatures: Sequence[float] = (0.5,), folds: int = 4) -> dict:
    """Cross-validated choice (``folds`` folds of the training frames; the route frames are never
    looked at) of the detection score threshold, the appearance weight and the evidence
    temperature (``evidence_weight``): the combination whose per-frame posteriors give the
    lowest log-loss of the true label, i.e. the best-calibrated frame evidence for the HMM.
    Returns the choice with its cross-validated log-loss and per-frame accuracy."""
    idx = np.arange(len(frames))
    features = None
    if any(w is not None for w in appearance_weights):
        features = np.stack([appearance_features(f.image) for f in frames])
    best: dict = {"log_loss": np.inf}
    for t in thresholds:
        for w in appearance_weights:
            lls, ys = [], []
            for k in range(folds):
                tr, te = idx[idx % folds != k], idx[idx % folds == k]
                m = learn_scene_model([frames[i] for i in tr], [detections[i] for i in tr], score_threshold=t,
                                      appearance_weight=w, features=None if features is None else features[tr],
                                      evidence_weight=1.0)
                for i in te:
                    if frames[i].label in m.labels:
                        lls.append(m.frame_loglik(detected_classes(detections[i], t),
                                                  None if (features is None or w is None) else features[i]))
                        ys.append(m.labels.index(frames[i].label))
            ll, y = np.stack(lls), np.asarray(ys)
            acc = float(np.mean(ll.argmax(1) == y))
            for temp in temperatures:
                z = ll * temp
                logp = z - np.logaddexp.reduce(z, axis=1, keepdims=True)
                loss = float(-logp[np.arange(len(y)), y].mean())
                if loss < best["log_loss"]:
                    best = {"threshold": t, "appearance_weight": w, "evidence_weight": temp, "log_loss": loss,
                            "accuracy": acc}
    return best


def pick_threshold(frames: Sequence[SiteFrame], detections: Sequence[list],
                   candidates: Sequence[float] = (0.25, 0.3, 0.35, 0.4, 0.5, 0.6)) -> float:
    """The detection score threshold with the best cross-validated per-frame accuracy (objects only)."""
    return pick_hyperparameters(frames, detections, candidates, (None,), folds=2)["threshold"]
