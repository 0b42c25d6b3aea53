"""The ``cnlu`` backend: this project's CenterNet-style detector, trained on simulator renders.

The ONNX graph takes RGB pixels (0..255, float, NCHW) and does its own normalisation. It
outputs a class heat map at stride 4 whose non-peaks are already zeroed (3x3 max-pool
inside the graph), the box size and the sub-cell centre offset. Decoding here is numpy:
peaks above the score threshold become boxes. Trained by
``python -m training train-detector``.

Passes. One set of weights can run at several input sizes (the network is fully
convolutional): small, far objects are found better at 640x480, some classes better at
320x240. The card's ``passes`` lists the input sizes, one ONNX export each, and which classes
each pass reports (every class exactly one pass; chosen per class on held-apart views by
``python -m training choose-passes``). ``detect`` runs only the passes of the
classes asked for, so the cost follows the classifiers asked (adaptive perception).
``passes="base"`` runs the first pass alone for every class (the robot's scene classifier:
4 ms a frame). A card without ``passes`` has one pass at ``input_size``.
"""
from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from detectors.boxes import letterbox, nms
from detectors.runtime import onnx_session
from shared.detection import Detection

MODELS = Path(__file__).resolve().parent / "models"
DEFAULT_MODEL = MODELS / "cnlu_detector.onnx"


def decode_centernet(heat: np.ndarray, wh: np.ndarray, off: np.ndarray, stride: int, score_threshold: float,
                     max_detections: int = 100) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Peak-suppressed heat map (C, h, w), sizes (2, h, w) in cells and offsets (2, h, w) →
    boxes (N, 4) in network-input pixels, scores (N,), class indices (N,)."""
    c, y, x = np.nonzero(heat > score_threshold)
    scores = heat[c, y, x]
    if len(scores) > max_detections:
        top = np.argpartition(-scores, max_detections)[:max_detections]
        c, y, x, scores = c[top], y[top], x[top], scores[top]
    cx = (x + off[0, y, x]) * stride
    cy = (y + off[1, y, x]) * stride
    w = np.maximum(wh[0, y, x], 0) * stride
    h = np.maximum(wh[1, y, x], 0) * stride
    boxes = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1)
    return boxes, scores.astype(np.float64), c


class _Pass:
    """One input size of the model: its ONNX session, the classes it reports, its score threshold."""

    def __init__(self, path: Path, width: int, height: int, classes: frozenset[str], threshold: float, threads: int):
        self.path, self.width, self.height = path, int(width), int(height)
        self.classes, self.score_threshold = classes, float(threshold)
        self.session = onnx_session(path, threads)
        self.input_name = self.session.get_inputs()[0].name

    @property
    def name(self) -> str:
        return f"{self.width}x{self.height}"

    def raw(self, image: np.ndarray):
        net_in, lb = letterbox(image, self.width, self.height)
        x = np.ascontiguousarray(net_in.transpose(2, 0, 1)[None], np.float32)
        heat, wh, off = self.session.run(None, {self.input_name: x})
        return heat[0], wh[0], off[0], lb


class CnluDetector:
    """Detector (see :class:`shared.detection.Detector`) running the shipped ONNX model."""

    def __init__(self, path: str | Path | None = None, score_threshold: float | None = None, threads: int = 1,
                 passes: str = "all"):
        if passes not in ("all", "base"):
            raise ValueError(f"passes must be 'all' or 'base', not {passes!r}")
        self.path = Path(path) if path else DEFAULT_MODEL
        meta_path = self.path.with_suffix(".json")
        self.meta = json.loads(meta_path.read_text())
        self.classes: tuple[str, ...] = tuple(self.meta["classes"])
        self.stride = int(self.meta.get("stride", 4))
        base_threshold = float(score_threshold if score_threshold is not None else self.meta.get("score_threshold", 0.3))
        specs = self.meta.get("passes") or [{"input_size": self.meta["input_size"], "classes": list(self.classes)}]
        if passes == "base":
            specs = [{**specs[0], "classes": list(self.classes)}]
        self.passes: list[_Pass] = []
        for k, spec in enumerate(specs):
            file = self.path if k == 0 else self.path.with_name(spec["file"])
            thr = base_threshold if k == 0 or score_threshold is not None else float(spec.get("score_threshold",
                                                                                                base_threshold))
            self.passes.append(_Pass(file, *spec["input_size"], frozenset(spec["classes"]), thr, threads))
        self.score_threshold = base_threshold
        self.width, self.height = self.passes[0].width, self.passes[0].height
        # what identifies these weights and passes (perception result caches are keyed by it)
        digest = hashlib.sha1(meta_path.read_bytes())
        for p in self.passes:
            digest.update(f"{p.name}:{p.path.stat().st_size}:{sorted(p.classes)}:{p.score_threshold}".encode())
        self.fingerprint = digest.hexdigest()[:12]
        self.session, self.input_name = self.passes[0].session, self.passes[0].input_name

    def raw(self, image: np.ndarray):
        """Network outputs of the first (base) pass for one RGB image, and the letterbox used."""
        return self.passes[0].raw(image)

    def passes_for(self, classes: Iterable[str] | None = None) -> list[str]:
        """The passes (input sizes) that :meth:`detect` runs for ``classes`` (None: all)."""
        wanted = None if classes is None else set(classes)
        return [p.name for p in self.passes if wanted is None or p.classes & wanted]

    def split(self, classes: Iterable[str] | None = None) -> list[tuple["PassDetector", list[str]]]:
        """The passes that report ``classes`` (None: all), each as a detector of its own classes,
        with the asked classes it reports. Each pass can then get its image at its own size."""
        wanted = None if classes is None else set(classes)
        return [(PassDetector(self, p), sorted(p.classes if wanted is None else p.classes & wanted))
                for p in self.passes if wanted is None or p.classes & wanted]

    def detect(self, image: np.ndarray, classes: Iterable[str] | None = None,
               score_threshold: float | None = None) -> list[Detection]:
        return [d for part, asked in self.split(classes) for d in part.detect(image, asked, score_threshold)]

    def _detect_pass(self, p: _Pass, image: np.ndarray, report: frozenset[str] | set[str],
                     thr: float) -> list[Detection]:
        heat, wh, off, lb = p.raw(image)
        if len(report) < len(self.classes):
            mask = np.array([c in report for c in self.classes])
            heat = heat * mask[:, None, None]
        boxes, scores, labels = decode_centernet(heat, wh, off, self.stride, thr)
        if len(scores) == 0:
            return []
        keep = nms(boxes, scores, labels, iou=0.7)
        boxes = lb.to_image(boxes[keep])
        h, w = image.shape[:2]
        boxes[:, [0, 2]] = boxes[:, [0, 2]].clip(0, w)
        boxes[:, [1, 3]] = boxes[:, [1, 3]].clip(0, h)
        return [Detection(self.classes[labels[k]], float(scores[k]), tuple(float(v) for v in b))
                for k, b in zip(keep, boxes)]


class PassDetector:
    """One pass of a :class:`CnluDetector` as a detector of that pass's classes (``classes=None``: all
    of them); ``width`` x ``height`` is the pass's network input."""

    def __init__(self, parent: CnluDetector, p: _Pass):
        self.parent, self._pass = parent, p
        self.classes = tuple(c for c in parent.classes if c in p.classes)
        self.width, self.height = p.width, p.height
        self.score_threshold = p.score_threshold

    @property
    def name(self) -> str:
        return self._pass.name

    def detect(self, image: np.ndarray, classes: Iterable[str] | None = None,
               score_threshold: float | None = None) -> list[Detection]:
        report = self._pass.classes if classes is None else self._pass.classes & set(classes)
        if not report:
            return []
        return self.parent._detect_pass(self._pass, image, report, self._pass.score_threshold
                                        if score_threshold is None else score_threshold)
