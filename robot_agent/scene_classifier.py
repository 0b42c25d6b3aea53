"""Scene classifier: the robot's virtual sensor that tags every observation with a scene label.

Detections → object/scene co-occurrence model → scene label, smoothed over time.

- **Co-occurrence model** (learned, :func:`fit_scene_model`): a Bernoulli naive-Bayes model
  of "class c is detected in a frame taken in scene s", ``θ[s, c]``, estimated with
  Laplace smoothing from labelled frames *as the trained detector sees them* (so its
  misses and false alarms are part of the model). Classes whose detection carries little
  information about the scene (mutual information with the label under ``min_information``
  bits) are not characteristic of any scene and are ignored.
- **Appearance term** (learned, :func:`fit_gaussian_term`, optional): on the sites most
  camera frames show no object of the robot's own region (a third to a half of the route
  frames show no object at all), so object co-occurrence alone cannot label every frame.
  The model may add a Gaussian class-conditional model of a few image statistics (colour mean
  and spread and texture energy of the floor just ahead and of the image top, ceiling or
  sky; :func:`appearance_features`), learned from the same labelled frames, whose
  log-likelihood is added to the objects' with weight ``appearance.weight``.
- **Room-shape term** (learned, :func:`fit_gaussian_term`, optional): the planar LIDAR sees
  the room the robot stands in, objects or not (a 3 m wide hallway, a small storage room, the
  open parking lot). The model may add the same kind of Gaussian model over rotation-invariant
  statistics of the scan (:func:`scan_features`: range quantiles, the area and the spread of
  the scanned outline, the share of far returns; rooms of one size and shape look alike to
  it), with weight ``room.weight``; it is used only for scans of the geometry it was learned
  from (``room_beams`` beams over 360 degrees).
- **Look-ahead**: the camera sees the floor ~1.6 m ahead of the robot and objects further
  on, so the evidence runs ahead of the robot's own region. Given the robot's odometry
  (``odom`` in :meth:`SceneClassifier.update`), the label returned is the filtered belief of
  the moment the robot was ``lookahead_m`` metres back along its path (the place the camera
  then showed is where the robot is now).
- **Smoothing**: the robot moves continuously, so the label is the state of a hidden
  Markov chain with a sticky transition (stay with probability ``1 - switch``) and the frame
  evidence, tempered by ``evidence_weight``, as emission; :meth:`SceneClassifier.update`
  runs one step of the forward filter and returns the most probable label.

The model file (``robot_agent/models/scene_model.json``) records what it was learned from.
"""
from __future__ import annotations

import json
import math
from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from detectors import load_detector
from shared.detection import Detection, Detector

DEFAULT_MODEL = Path(__file__).resolve().parent / "models" / "scene_model.json"

# image regions of the appearance statistics, as fractions (y0, y1, x0, x1) of the frame
APPEARANCE_PATCHES = ((5 / 6, 1.0, 3 / 16, 13 / 16),  # floor 1.2-1.7 m ahead of a 0.45 m high camera
                      (0.0, 1 / 12, 0.0, 1.0))        # the top of the view: ceiling or sky
APPEARANCE_SIZE = (320, 240)  # frames are reduced to this size first (the statistics do not depend on resolution)


def appearance_features(rgb: np.ndarray) -> np.ndarray:
    """Per patch: mean and standard deviation of CIELAB, mean absolute x and y gradients (16 values)."""
    if rgb.shape[1] != APPEARANCE_SIZE[0] or rgb.shape[0] != APPEARANCE_SIZE[1]:
        rgb = cv2.resize(rgb, APPEARANCE_SIZE, interpolation=cv2.INTER_AREA)
    lab = cv2.cvtColor(rgb, cv2.COLOR_RGB2LAB).astype(np.float32)
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)
    gx, gy = np.abs(cv2.Sobel(grey, cv2.CV_32F, 1, 0)), np.abs(cv2.Sobel(grey, cv2.CV_32F, 0, 1))
    h, w = grey.shape
    out: list[float] = []
    for y0, y1, x0, x1 in APPEARANCE_PATCHES:
        sl = np.s_[round(y0 * h):round(y1 * h), round(x0 * w):round(x1 * w)]
        p = lab[sl].reshape(-1, 3)
        out += [*p.mean(0), *p.std(0), float(gx[sl].mean()), float(gy[sl].mean())]
    return np.asarray(out, np.float64)


SCAN_CLIP = 25.0      # no return (inf) counts as this range (m), the simulated LIDAR's maximum
SCAN_OUTLINE_CLIP = 10.0  # ranges are clipped here for the outline's spread (doorways and windows do not dominate it)
SCAN_FAR = 8.0        # a return beyond this counts as far (open space, a long corridor)


def scan_features(ranges: np.ndarray) -> np.ndarray:
    """Rotation-invariant statistics of a 360-degree planar scan (beams evenly spaced, ``inf`` = no
    return): quantiles 5/25/50/75/95 % of log range, log area of the scanned outline, log of the
    two standard deviations of the outline's points (principal axes; a corridor is long and
    narrow) and the share of far returns (9 values)."""
    r = np.asarray(ranges, float)
    r = np.where(np.isfinite(r), r, SCAN_CLIP).clip(0.1, SCAN_CLIP)
    a = np.linspace(-np.pi, np.pi, len(r), endpoint=False)
    x, y = r * np.cos(a), r * np.sin(a)
    area = 0.5 * abs(float(np.sum(x * np.roll(y, -1) - y * np.roll(x, -1))))
    rc = np.minimum(r, SCAN_OUTLINE_CLIP)
    spread = np.sort(np.linalg.eigvalsh(np.cov(np.stack([rc * np.cos(a), rc * np.sin(a)]))))
    return np.array([*np.quantile(np.log(r), [0.05, 0.25, 0.5, 0.75, 0.95]), math.log(area + 1.0),
                     0.5 * math.log(spread[1] + 1e-3), 0.5 * math.log(spread[0] + 1e-3), float(np.mean(r > SCAN_FAR))])


def floor_lookahead(height: float = 0.45, forward: float = 0.20, vertical_fov_deg: float = 42.0) -> float:
    """Distance (m) ahead of the robot's centre of the middle row of the floor patch, for a level
    camera ``height`` m up and ``forward`` m ahead of the centre (D435: 42 degrees vertically)."""
    y0, y1 = APPEARANCE_PATCHES[0][:2]
    below = ((y0 + y1) / 2 - 0.5) * 2 * math.tan(math.radians(vertical_fov_deg / 2))  # tan of the angle below the axis
    return forward + height / below


@dataclass
class GaussianTerm:
    """Gaussian class-conditional model of standardised features (:func:`appearance_features`,
    :func:`scan_features`)."""

    center: np.ndarray      # (D,) feature mean over all training frames
    scale: np.ndarray       # (D,) feature standard deviation
    means: np.ndarray       # (S, D) per-scene mean (standardised)
    precisions: np.ndarray  # (S, D, D) inverse covariances
    logdets: np.ndarray     # (S,) log-determinants of the covariances
    weight: float = 1.0     # weight of this log-likelihood next to the objects'

    def loglik(self, features: np.ndarray) -> np.ndarray:
        z = (np.asarray(features, float) - self.center) / self.scale
        d = z[None, :] - self.means
        return -0.5 * (np.einsum("sd,sde,se->s", d, self.precisions, d) + self.logdets)

    def subset(self, idx: Sequence[int]) -> "GaussianTerm":
        idx = list(idx)
        return GaussianTerm(self.center, self.scale, self.means[idx], self.precisions[idx], self.logdets[idx],
                            self.weight)

    def to_json(self) -> dict:
        cov = np.linalg.inv(self.precisions)
        return {"center": self.center.round(6).tolist(), "scale": self.scale.round(6).tolist(),
                "means": self.means.round(6).tolist(), "covariances": cov.round(6).tolist(), "weight": self.weight}

    @staticmethod
    def from_json(d: dict) -> "GaussianTerm":
        cov = np.asarray(d["covariances"], float)
        return GaussianTerm(np.asarray(d["center"], float), np.asarray(d["scale"], float),
                            np.asarray(d["means"], float), np.linalg.inv(cov), np.linalg.slogdet(cov)[1],
                            float(d["weight"]))


def fit_gaussian_term(features: np.ndarray, y: np.ndarray, n_labels: int, weight: float = 1.0,
                      shrink: float = 20.0, ridge: float = 0.3) -> GaussianTerm:
    """Per-scene mean and covariance of the standardised features (N, D) of labelled frames
    (the appearance term, the room-shape term); each covariance is shrunk towards the pooled
    one with ``shrink`` pseudo-frames and regularised with ``ridge`` * I."""
    X = np.asarray(features, float)
    center, scale = X.mean(0), X.std(0) + 1e-6
    Z = (X - center) / scale
    dim = Z.shape[1]
    means = np.stack([Z[y == s].mean(0) if np.any(y == s) else np.zeros(dim) for s in range(n_labels)])
    resid = Z - means[y]
    pooled = resid.T @ resid / max(len(Z) - n_labels, 1)
    covs = []
    for s in range(n_labels):
        r = resid[y == s]
        own = r.T @ r / max(len(r) - 1, 1) if len(r) > 1 else pooled
        a = len(r) / (len(r) + shrink)
        covs.append(a * own + (1 - a) * pooled + ridge * np.eye(dim))
    covs = np.stack(covs)
    return GaussianTerm(center, scale, means, np.linalg.inv(covs), np.linalg.slogdet(covs)[1], weight)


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
    appearance: GaussianTerm | None = None  # optional image-statistics term
    lookahead_m: float = 0.0          # how far ahead of the robot the evidence lies (used with odometry)
    room: GaussianTerm | None = None  # optional room-shape (LIDAR) term
    room_beams: int = 0               # beams over 360 degrees of the scans the room term was learned from

    def frame_loglik(self, present: Iterable[str], features: np.ndarray | None = None,
                     scan: np.ndarray | None = None) -> np.ndarray:
        """log P(frame evidence | scene) for each scene, from the set of detected classes and,
        if given and the model has the terms, the frame's :func:`appearance_features` and the
        :func:`scan_features` of the scan taken with it."""
        x = np.array([c in set(present) for c in self.classes], float)
        ll = np.log(self.theta) @ x + np.log1p(-self.theta) @ (1 - x)
        if features is not None and self.appearance is not None:
            ll = ll + self.appearance.weight * self.appearance.loglik(features)
        if scan is not None and self.room is not None:
            ll = ll + self.room.weight * self.room.loglik(scan)
        return ll * self.evidence_weight

    def scan_evidence(self, ranges: np.ndarray | None) -> np.ndarray | None:
        """The :func:`scan_features` of a scan the room term can use (None: no term, no scan, or
        a scan of another geometry than the term was learned from)."""
        if self.room is None or ranges is None or len(ranges) != self.room_beams:
            return None
        return scan_features(ranges)

    def subset(self, labels: Sequence[str]) -> "SceneModel":
        """The model restricted to some scenes (e.g. the labels of one site)."""
        idx = [self.labels.index(lab) for lab in labels]
        return SceneModel(**{**self.__dict__, "labels": [self.labels[i] for i in idx], "theta": self.theta[idx],
                             "prior": self.prior[idx] / self.prior[idx].sum(),
                             "appearance": self.appearance.subset(idx) if self.appearance is not None else None,
                             "room": self.room.subset(idx) if self.room is not None else None})

    def to_json(self) -> dict:
        return {"labels": self.labels, "classes": self.classes, "theta": self.theta.round(6).tolist(),
                "prior": self.prior.round(6).tolist(), "switch": self.switch, "evidence_weight": self.evidence_weight,
                "score_threshold": self.score_threshold,
                "information_bits": {k: round(v, 5) for k, v in self.information.items()},
                "appearance": self.appearance.to_json() if self.appearance is not None else None,
                "lookahead_m": self.lookahead_m,
                "room": self.room.to_json() if self.room is not None else None, "room_beams": self.room_beams,
                "meta": self.meta}

    @staticmethod
    def from_json(d: dict) -> "SceneModel":
        app = d.get("appearance")
        return SceneModel(labels=list(d["labels"]), classes=list(d["classes"]), theta=np.asarray(d["theta"], float),
                          prior=np.asarray(d["prior"], float), switch=float(d["switch"]),
                          evidence_weight=float(d["evidence_weight"]), score_threshold=float(d["score_threshold"]),
                          information=dict(d.get("information_bits", {})), meta=dict(d.get("meta", {})),
                          appearance=GaussianTerm.from_json(app) if app else None,
                          lookahead_m=float(d.get("lookahead_m", 0.0)),
                          room=GaussianTerm.from_json(d["room"]) if d.get("room") else None,
                          room_beams=int(d.get("room_beams", 0)))


def scene_detector_path(model: "SceneModel", models_dir: Path | None = None) -> Path | None:
    """The detector file a scene model was learned with, where it ships beside the model
    (``meta["detector"]`` in ``robot_agent/models/``); None: the project's shipped detector."""
    name = model.meta.get("detector")
    path = (models_dir or DEFAULT_MODEL.parent) / name if isinstance(name, str) else None
    return path if path is not None and path.exists() and path.suffix == ".onnx" else None


def load_scene_detector(model: "SceneModel", kind: str = "cnlu", threads: int = 1):
    """The detector as the scene model was learned with it: its file and its passes (``cnlu``);
    another kind (``yolo``: a user's model) is loaded as is."""

    if kind != "cnlu":
        return load_detector(kind, None)
    return load_detector("cnlu", scene_detector_path(model), threads=threads,
                         passes=model.meta.get("detector_passes", "base"))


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
                    evidence_weight: float = 0.5, score_threshold: float = 0.4, meta: dict | None = None,
                    appearance_features: np.ndarray | None = None, appearance_weight: float = 1.0,
                    lookahead_m: float = 0.0) -> SceneModel:
    """Learn the co-occurrence model from ``(detected classes, true label)`` frames (and, with
    ``appearance_features`` (N, D) of the same frames, the appearance term)."""
    labels = sorted({lab for _, lab in frames}) if labels is None else list(labels)
    y = np.array([labels.index(lab) for _, lab in frames])
    X = np.array([[c in present for c in classes] for present, _ in frames], float).reshape(len(frames), len(classes))
    info = {c: mutual_information(X[:, j], y, len(labels)) for j, c in enumerate(classes)}
    keep = [j for j, c in enumerate(classes) if info[c] >= min_information]
    counts = np.bincount(y, minlength=len(labels)).astype(float)
    theta = np.stack([(X[y == s][:, keep].sum(0) + laplace) / (counts[s] + 2 * laplace) for s in range(len(labels))])
    prior = np.full(len(labels), 1.0 / len(labels))
    app = None
    if appearance_features is not None:
        app = fit_gaussian_term(appearance_features, y, len(labels), weight=appearance_weight)
    return SceneModel(labels=labels, classes=[classes[j] for j in keep], theta=theta.reshape(len(labels), len(keep)),
                      prior=prior, switch=switch, evidence_weight=evidence_weight, score_threshold=score_threshold,
                      information=info, meta={**(meta or {}), "frames_per_label": dict(zip(labels, counts.tolist()))},
                      appearance=app, lookahead_m=lookahead_m)


UNKNOWN = "unknown"  # the answer when the evidence is too weak to name a scene (shared.keyspace.UNLABELLED)


@dataclass
class UnknownGate:
    """When the classifier answers :data:`UNKNOWN` instead of a scene (off unless set on a
    :class:`SceneClassifier`, so simulated drives are labelled as before).

    - ``max_appearance_d2``: a frame whose appearance statistics lie further than this (squared
      Mahalanobis distance, standardised features) from *every* scene's appearance model looks like
      none of the places the model was learned from. Measured: simulated route frames of both sites
      0.5-94 (99th percentile 57), real 7-Scenes kitchen frames 347-2200; the default sits between.
    - ``min_belief``: the filtered belief of the label must reach this.
    """

    max_appearance_d2: float | None = 150.0
    min_belief: float = 0.9

    def unfamiliar(self, model: SceneModel, features: np.ndarray | None) -> bool:
        if self.max_appearance_d2 is None or model.appearance is None or features is None:
            return False
        ap = model.appearance
        d = (np.asarray(features, float) - ap.center) / ap.scale - ap.means
        return float(np.einsum("sd,sde,se->s", d, ap.precisions, d).min()) > self.max_appearance_d2


class SceneClassifier:
    """Labels the frames of a continuous drive: detections in, smoothed scene label out."""

    def __init__(self, model: SceneModel, detector: Detector | None = None, labels: Sequence[str] | None = None):
        if labels is not None:  # restrict to the scenes of one site
            model = model.subset(labels)
        self.model = model
        self.detector = detector
        n = len(model.labels)
        stay = 1.0 - model.switch
        self.log_transition = np.log(np.full((n, n), model.switch / max(n - 1, 1)) + np.eye(n) * (stay - model.switch / max(n - 1, 1)))
        self.gate: UnknownGate | None = None  # set: answer UNKNOWN on weak or unfamiliar evidence
        self.unknown_frames = 0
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
        self._travelled = 0.0
        self._last_xy: tuple[float, float] | None = None
        self._trail: deque[tuple[float, int]] = deque()  # (distance travelled, most probable label index)

    @property
    def belief(self) -> np.ndarray:
        return np.exp(self.log_belief)

    def update(self, detections: Iterable[Detection], image: np.ndarray | None = None, odom=None,
               scan: np.ndarray | None = None, features: np.ndarray | None = None) -> str:
        """One forward-filter step with this frame's detections (and its RGB ``image``, used by
        the appearance term, and the LIDAR ``scan`` ranges taken with it, used by the room-shape
        term, where the model has them); returns the most probable label. With the robot's
        odometry pose ``odom`` (anything with ``x`` and ``y``, metres) and a model with a
        look-ahead, the label is that of the belief ``lookahead_m`` metres back along the path.
        ``features``: the image's :func:`appearance_features`, if already computed."""
        predicted = np.logaddexp.reduce(self.log_belief[:, None] + self.log_transition, axis=0)
        if features is None and image is not None and self.model.appearance is not None:
            features = appearance_features(image)
        post = predicted + self.model.frame_loglik(detected_classes(detections, self.model.score_threshold), features,
                                                   self.model.scan_evidence(scan))
        self.log_belief = post - np.logaddexp.reduce(post)
        now = int(np.argmax(self.log_belief))
        if self.gate is not None and (self.gate.unfamiliar(self.model, features)
                                      or float(np.exp(self.log_belief[now])) < self.gate.min_belief):
            self.unknown_frames += 1
            return UNKNOWN
        if odom is None or self.model.lookahead_m <= 0:
            return self.model.labels[now]
        xy = (float(odom.x), float(odom.y))
        if self._last_xy is not None:
            self._travelled += math.hypot(xy[0] - self._last_xy[0], xy[1] - self._last_xy[1])
        self._last_xy = xy
        self._trail.append((self._travelled, now))
        while len(self._trail) > 1 and self._trail[1][0] <= self._travelled - self.model.lookahead_m:
            self._trail.popleft()
        return self.model.labels[self._trail[0][1]]

    def label_frame(self, rgb: np.ndarray, odom=None, scan: np.ndarray | None = None) -> str:
        """Run the detector on an RGB frame, then :meth:`update` (``odom``: the robot's odometry
        pose; ``scan``: the LIDAR ranges of the same moment)."""
        if self.detector is None:
            raise RuntimeError("SceneClassifier.label_frame needs a detector (SceneClassifier.load(detector=...))")
        wanted = self.model.classes or None
        return self.update(self.detector.detect(rgb, classes=wanted), image=rgb, odom=odom, scan=scan)
