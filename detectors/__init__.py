"""Object-detector backends behind the :class:`shared.detection.Detector` interface.

- ``cnlu``: this project's detector trained on simulator renders (``models/cnlu_detector.onnx``);
- ``yolo``: a user's YOLOv8-style ONNX export with COCO class names, for a real robot;
- ``nanodet``: a NanoDet-Plus ONNX export (COCO), for a real robot (:mod:`detectors.nanodet`).

The COCO backends map COCO's names onto the project's classes (:mod:`detectors.coco`); classes
COCO lacks (cone, fire extinguisher) are never reported and a request for one logs why.

Both run with onnxruntime on the CPU; neither imports torch.
"""
from __future__ import annotations

from pathlib import Path

from detectors.cnlu import CnluDetector
from detectors.nanodet import NanoDetDetector
from detectors.yolo import YoloDetector
from shared.detection import Detector


def load_detector(kind: str = "cnlu", path: str | Path | None = None, **options) -> Detector:
    """The detector of ``kind`` (``"cnlu"``, ``"yolo"`` or ``"nanodet"``) from ``path`` (``cnlu``: default the
    shipped model). A file that is missing or not the backend's layout raises
    :class:`detectors.runtime.ModelLayoutError` (a ValueError) naming the file and the expected layout."""
    if kind == "cnlu":
        return CnluDetector(path, **options)
    if kind == "yolo":
        if path is None:
            raise ValueError("the yolo backend needs the path of a YOLOv8-style ONNX export")
        return YoloDetector(path, **options)
    if kind == "nanodet":
        if path is None:
            raise ValueError("the nanodet backend needs the path of a NanoDet-Plus ONNX export")
        return NanoDetDetector(path, **options)
    raise ValueError(f"unknown detector kind {kind!r} (known: 'cnlu', 'yolo', 'nanodet')")


def parse_detector_spec(spec: str) -> tuple[str, str | None]:
    """``"nanodet:/m.onnx"`` -> ``("nanodet", "/m.onnx")``; ``"cnlu"`` -> ``("cnlu", None)``."""
    kind, _, path = spec.partition(":")
    return kind, path or None


__all__ = ["load_detector", "parse_detector_spec"]
