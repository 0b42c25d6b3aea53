"""Scene classifier: the robot's virtual sensor that tags every observation with a scene label.

Detections → object/scene co-occurrence model → scene label, smoothed over time.

- **Co-occurrence model** (learned, :func:`fit_scene_model`): a Bernoulli naive-Bayes model
  of "class c is detected in a frame taken in scene s", ``θ[s, c]``, estimated with
  Laplace smoothing from labelled frames *as the trained detector sees them* (so its
  misses and false alarms are part of the model). Classes whose detection carries little
  information about the scene (mutual information with the label under ``min_information``
  bits) are not characteristic of any scene and are ignored.
- **Smoothing**: the robot moves continuously, so the label is the state of a hidden
  Markov chain with a sticky transition (stay with probability ``1 - switch``) and the frame
  evidence, tempered by ``evidence_weight``, as emission; :meth:`SceneClassifier.update`
  runs one step of the forward filter and returns the most probable label.

The model file (``robot_agent/models/scene_model.json``) records what it was learned from.
"""
from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from shared.detection import Detection, Detector

DEFAULT_MODEL = Path(__file__).resolve().parent / "models" / "scene_model.json"


@dataclass
class SceneModel:
    labels: list[str]                 # scene labels (states)
    classes: list[str]                # characteristic classes (features)
    theta: np.ndarray                 # (S, C) P(class detected in a frame | scene)
    prior: np.ndarray                 # (S,) initial belief
    switch: float = 0.01              # probability of leaving the current scene between frames
    evidence_weight: float = 1.0      # exponent on the frame likelihood
    score_threshold: float = 0.4      # detections below this score are not evidence
    information: dict[str, float] = field(default_factory=dict)  # bits per class (all classes seen)
    meta: dict = field(default_factory=dict)

    def frame_loglik(self, present: Iterable[str]) -> np.ndarray:
        """log P(frame evidence | scene) for each scene, from the set of detected classes."""
        x = np.array([c in set(present) for c in self.classes], float)
        return (np.log(self.theta) @ x + np.log1p(-self.theta) @ (1 - x)) * self.evidence_weight

    def to_json(self) -> dict:
        return {"labels": self.labels, "classes": self.classes, "theta": self.theta.round(6).tolist(),
                "prior": self.prior.round(6).tolist(), "switch": self.switch, "evidence_weight": self.evidence_weight,
                "score_threshold": self.score_threshold,
                "information_bits": {k: round(v, 5) for k, v in self.information.items()}, "meta": self.meta}

    @staticmethod
    def from_json(d: dict) -> "SceneModel":
        return SceneModel(labels=list(d["labels"]), classes=list(d["classes"]), theta=np.asarray(d["theta"], float),
                          prior=np.asarray(d["prior"], float), switch=float(d["switch"]),
                          evidence_weight=float(d["evidence_weight"]), score_threshold=float(d["score_threshold"]),
                          information=dict(d.get("information_bits", {})), meta=dict(d.get("meta", {})))


def detected_classes(detections: Iterable[Detection], score_threshold: float) -> set[str]:
    return {d.cls for d in detections if d.score >= score_threshold}


def mutual_information(x: np.ndarray, y: np.ndarray, n_labels: int) -> float:
    """I(x; y) in bits for a binary feature ``x`` (N,) and labels ``y`` (N,) in 0..n_labels-1."""
    joint = np.zeros((n_labels, 2))
    np.add.at(joint, (y, x.astype(int)), 1.0)
    joint = (joint + 0.5) / (joint.sum() + joint.size * 0.5)
    py, px = joint.sum(1, keepdims=True), joint.sum(0, keepdims=True)
    return float((joint * np.log2(joint / (py * px))).sum())


def fit_scene_model(frames: Sequence[tuple[set[str], str]], classes: Sequence[str], labels: Sequence[str] | None = None,
                    min_information: float = 0.02, laplace: float = 1.0, switch: float = 0.01,
                    evidence_weight: float = 0.5, score_threshold: float = 0.4, meta: dict | None = None) -> SceneModel:
    """Learn the co-occurrence model from ``(detected classes, true label)`` frames."""
    labels = sorted({lab for _, lab in frames}) if labels is None else list(labels)
    y = np.array([labels.index(lab) for _, lab in frames])
    X = np.array([[c in present for c in classes] for present, _ in frames], float).reshape(len(frames), len(classes))
    info = {c: mutual_information(X[:, j], y, len(labels)) for j, c in enumerate(classes)}
    keep = [j for j, c in enumerate(classes) if info[c] >= min_information]
    counts = np.bincount(y, minlength=len(labels)).astype(float)
    theta = np.stack([(X[y == s][:, keep].sum(0) + laplace) / (counts[s] + 2 * laplace) for s in range(len(labels))])
    prior = np.full(len(labels), 1.0 / len(labels))
    return SceneModel(labels=labels, classes=[classes[j] for j in keep], theta=theta.reshape(len(labels), len(keep)),
                      prior=prior, switch=switch, evidence_weight=evidence_weight, score_threshold=score_threshold,
                      information=info, meta={**(meta or {}), "frames_per_label": dict(zip(labels, counts.tolist()))})


class SceneClassifier:
    """Labels the frames of a continuous drive: detections in, smoothed scene label out."""

    def __init__(self, model: SceneModel, detector: Detector | None = None, labels: Sequence[str] | None = None):
        if labels is not None:  # restrict to the scenes of one site
            idx = [model.labels.index(lab) for lab in labels]
            model = SceneModel(**{**model.__dict__, "labels": [model.labels[i] for i in idx],
                                  "theta": model.theta[idx], "prior": model.prior[idx] / model.prior[idx].sum()})
        self.model = model
        self.detector = detector
        n = len(model.labels)
        stay = 1.0 - model.switch
        self.log_transition = np.log(np.full((n, n), model.switch / max(n - 1, 1)) + np.eye(n) * (stay - model.switch / max(n - 1, 1)))
        self.reset()

    @classmethod
    def load(cls, path: str | Path | None = None, detector: Detector | None = None,
             labels: Sequence[str] | None = None) -> "SceneClassifier":
        """The learned model at ``path`` (default: the shipped one); ``detector`` is needed by :meth:`label_frame`."""
        model = SceneModel.from_json(json.loads(Path(path or DEFAULT_MODEL).read_text()))
        return cls(model, detector, labels)

    @property
    def labels(self) -> list[str]:
        return self.model.labels

    def reset(self) -> None:
        """Forget the past (a new drive)."""
        self.log_belief = np.log(self.model.prior)

    @property
    def belief(self) -> np.ndarray:
        return np.exp(self.log_belief)

    def update(self, detections: Iterable[Detection]) -> str:
        """One forward-filter step with this frame's detections; returns the most probable label."""
        predicted = np.logaddexp.reduce(self.log_belief[:, None] + self.log_transition, axis=0)
        post = predicted + self.model.frame_loglik(detected_classes(detections, self.model.score_threshold))
        self.log_belief = post - np.logaddexp.reduce(post)
        return self.model.labels[int(np.argmax(self.log_belief))]

    def label_frame(self, rgb: np.ndarray) -> str:
        """Run the detector on an RGB frame, then :meth:`update`."""
        if self.detector is None:
            raise RuntimeError("SceneClassifier.label_frame needs a detector (SceneClassifier.load(detector=...))")
        wanted = self.model.classes or None
        return self.update(self.detector.detect(rgb, classes=wanted))
