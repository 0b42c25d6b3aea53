"""The ``cnlu`` backend: this project's CenterNet-style detector, trained on simulator renders.

The ONNX graph takes RGB pixels (0..255, float, NCHW) and does its own normalisation. It
outputs a class heat map at stride 4 whose non-peaks are already zeroed (3x3 max-pool
inside the graph), the box size and the sub-cell centre offset. Decoding here is numpy:
peaks above the score threshold become boxes. Trained by
``python -m perception_worker.training train-detector``.
"""
from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from shared.detection import Detection
from shared.detectors.boxes import letterbox, nms
from shared.detectors.runtime import onnx_session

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


class CnluDetector:
    """Detector (see :class:`shared.detection.Detector`) running the shipped ONNX model."""

    def __init__(self, path: str | Path | None = None, score_threshold: float | None = None, threads: int = 1):
        self.path = Path(path) if path else DEFAULT_MODEL
        meta_path = self.path.with_suffix(".json")
        self.meta = json.loads(meta_path.read_text())
        self.classes: tuple[str, ...] = tuple(self.meta["classes"])
        self.width, self.height = self.meta["input_size"]
        self.stride = int(self.meta.get("stride", 4))
        self.score_threshold = float(score_threshold if score_threshold is not None
                                     else self.meta.get("score_threshold", 0.3))
        self.session = onnx_session(self.path, threads)
        self.input_name = self.session.get_inputs()[0].name

    def raw(self, image: np.ndarray):
        """Network outputs for one RGB image, and the letterbox used."""
        net_in, lb = letterbox(image, self.width, self.height)
        x = np.ascontiguousarray(net_in.transpose(2, 0, 1)[None], np.float32)
        heat, wh, off = self.session.run(None, {self.input_name: x})
        return heat[0], wh[0], off[0], lb

    def detect(self, image: np.ndarray, classes: Iterable[str] | None = None,
               score_threshold: float | None = None) -> list[Detection]:
        thr = self.score_threshold if score_threshold is None else score_threshold
        heat, wh, off, lb = self.raw(image)
        if classes is not None:
            wanted = set(classes)
            mask = np.array([c in wanted for c in self.classes])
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
