"""Object-detector backends behind the :class:`shared.detection.Detector` interface.

- ``cnlu``: this project's detector trained on simulator renders (``models/cnlu_detector.onnx``);
- ``yolo``: a user's YOLOv8-style ONNX export with COCO class names, for a real robot.

Both run with onnxruntime on the CPU; neither imports torch.
"""
from __future__ import annotations

from pathlib import Path

from detectors.cnlu import CnluDetector
from detectors.yolo import YoloDetector
from shared.detection import Detector


def load_detector(kind: str = "cnlu", path: str | Path | None = None, **options) -> Detector:
    """The detector of ``kind`` (``"cnlu"`` or ``"yolo"``) from ``path`` (``cnlu``: default the shipped model)."""
    if kind == "cnlu":
        return CnluDetector(path, **options)
    if kind == "yolo":
        if path is None:
            raise ValueError("the yolo backend needs the path of a YOLOv8-style ONNX export")
        return YoloDetector(path, **options)
    raise ValueError(f"unknown detector kind {kind!r} (known: 'cnlu', 'yolo')")


__all__ = ["load_detector"]
