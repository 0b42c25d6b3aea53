"""COCO's 80 classes and how they map onto this project's object classes.

Real-image detectors (``yolo``, ``nanodet``) are trained on COCO; the project's vocabulary
(:data:`shared.vocabulary.OBJECT_CLASSES`) is the paper's. The map below is the whole bridge:

===================  ================  =========================================
COCO                 project           note
===================  ================  =========================================
cup                  cup
sports ball          ball
umbrella             umbrella
suitcase             suitcase
keyboard             keyboard
chair                chair
microwave            microwave
refrigerator         refrigerator
sink                 sink
laptop               laptop
tv                   monitor           COCO's "tv" covers TV sets and monitors
car                  car
bench                bench
potted plant         potted_plant
===================  ================  =========================================

Every other COCO class (person, dining table, bottle, ...) is dropped. Project classes that COCO
lacks (:data:`NOT_IN_COCO`: ``cone``, ``fire_extinguisher``) are never reported by a COCO
backend: :func:`unsupported` names them, so that a perception request asking for one gets a
clear answer ("this detector cannot see cones") instead of a silent empty world model.
Classes the networks score low on real images (:data:`LOW_SCORE_CLASSES`: the sink, 0.2) are
reported from a lower score than the backend's threshold, and the perception pipeline keeps them
from that score too (``class_min_score``).
"""
from __future__ import annotations

import logging
from collections.abc import Iterable

import numpy as np

from detectors.boxes import nms
from shared.detection import Detection
from shared.vocabulary import OBJECT_CLASSES

COCO_NAMES: tuple[str, ...] = (
    "person", "bicycle", "car", "motorcycle", "airplane", "bus", "train", "truck", "boat", "traffic light",
    "fire hydrant", "stop sign", "parking meter", "bench", "bird", "cat", "dog", "horse", "sheep", "cow",
    "elephant", "bear", "zebra", "giraffe", "backpack", "umbrella", "handbag", "tie", "suitcase", "frisbee",
    "skis", "snowboard", "sports ball", "kite", "baseball bat", "baseball glove", "skateboard", "surfboard",
    "tennis racket", "bottle", "wine glass", "cup", "fork", "knife", "spoon", "bowl", "banana", "apple",
    "sandwich", "orange", "broccoli", "carrot", "hot dog", "pizza", "donut", "cake", "chair", "couch",
    "potted plant", "bed", "dining table", "toilet", "tv", "laptop", "mouse", "remote", "keyboard",
    "cell phone", "microwave", "oven", "toaster", "sink", "refrigerator", "book", "clock", "vase", "scissors",
    "teddy bear", "hair drier", "toothbrush",
)

# COCO name -> project class (shared.vocabulary.OBJECT_CLASSES); unmapped names are dropped.
# The older VOC-style spellings some exports carry ("tvmonitor", "pottedplant") map too.
COCO_TO_CNLU: dict[str, str] = {
    "cup": "cup", "sports ball": "ball", "umbrella": "umbrella", "suitcase": "suitcase",
    "keyboard": "keyboard", "chair": "chair", "microwave": "microwave", "refrigerator": "refrigerator",
    "sink": "sink", "laptop": "laptop", "tv": "monitor", "tvmonitor": "monitor", "car": "car",
    "bench": "bench", "potted plant": "potted_plant", "pottedplant": "potted_plant",
}

# classes COCO-trained networks score low on real images, with the score a detection of them needs
# instead of the backend's threshold: the real kitchen's steel sink gets 0.2-0.42 from NanoDet and
# YOLOv8n where it is in view (a cup or chair 0.6-0.95), so at the usual 0.35 it is found in 2 of 100
# frames and "the chair closest to the sink" has no sink to ground on
LOW_SCORE_CLASSES: dict[str, float] = {"sink": 0.2}

# project classes no COCO class maps to
NOT_IN_COCO: tuple[str, ...] = tuple(c for c in OBJECT_CLASSES if c not in set(COCO_TO_CNLU.values()))


def project_classes(names: Iterable[str]) -> tuple[str, ...]:
    """The project classes a detector with these (COCO-style) class names can report, in order."""
    return tuple(dict.fromkeys(COCO_TO_CNLU[n] for n in names if n in COCO_TO_CNLU))


def unsupported(detector_classes: Iterable[str], asked: Iterable[str]) -> list[str]:
    """The asked classes a detector reporting ``detector_classes`` cannot see (in the asked order)."""
    have = set(detector_classes)
    return [c for c in asked if c not in have]


COCO_BACKENDS = ("nanodet", "yolo")


def missing_for(kind: str, asked: Iterable[str]) -> list[str]:
    """The asked classes a detector of ``kind`` (a ``--detector`` spec's kind) never reports, decided
    without loading it: a COCO backend reports the classes of :data:`COCO_TO_CNLU` only; the
    project's own detector (``cnlu``) and the test oracle are taken to report every class."""
    if kind not in COCO_BACKENDS:
        return []
    return unsupported(set(COCO_TO_CNLU.values()), asked)


def unsupported_message(backend: str, missing: Iterable[str]) -> str:
    """A one-line explanation for classes a COCO backend cannot report."""
    missing = list(missing)
    coco = [c for c in missing if c in NOT_IN_COCO]
    other = [c for c in missing if c not in NOT_IN_COCO]
    parts = []
    if coco:
        parts.append(f"COCO has no class for {', '.join(coco)}")
    if other:
        parts.append(f"{', '.join(other)} not among this model's classes")
    return f"the {backend} detector cannot report {', '.join(missing)}: " + "; ".join(parts)


class CocoClasses:
    """Mixin of the COCO backends: which asked classes they cannot report, said once per class."""

    backend = "coco"
    classes: tuple[str, ...] = ()
    class_min_score: dict[str, float] = LOW_SCORE_CLASSES  # the perception pipeline honours these too

    @property
    def _thresholds(self) -> np.ndarray:
        """Per COCO label (``self.mapped``), the score a detection needs: the backend's threshold,
        lower for :data:`LOW_SCORE_CLASSES` (never higher than the threshold asked for)."""
        t = float(self.score_threshold)
        return np.array([min(t, self.class_min_score.get(m, t)) if m else t for m in self.mapped], np.float32)

    def cannot_report(self, asked: Iterable[str]) -> str | None:
        """A clear sentence when some of ``asked`` are classes this detector never reports, else None."""
        missing = unsupported(self.classes, asked)
        return unsupported_message(self.backend, missing) if missing else None

    def _detections(self, boxes, scores, labels, lb, image) -> list[Detection]:
        """Boxes (letterboxed input pixels) with their scores and COCO label indices → the
        project's detections: suppressed per class, mapped back onto ``image`` and clipped to it."""
        keep = nms(boxes, scores, labels, self.iou_threshold)
        boxes = lb.to_image(boxes[keep])
        ih, iw = image.shape[:2]
        boxes[:, [0, 2]] = boxes[:, [0, 2]].clip(0, iw)
        boxes[:, [1, 3]] = boxes[:, [1, 3]].clip(0, ih)
        return [Detection(str(self.mapped[labels[k]]), float(scores[k]), tuple(float(v) for v in b))
                for k, b in zip(keep, boxes)]

    def _warn_unsupported(self, asked: Iterable[str]) -> None:
        said = self.__dict__.setdefault("_said", set())
        missing = [c for c in unsupported(self.classes, asked) if c not in said]
        if missing:
            said.update(missing)
            logging.getLogger("cnlu.detectors").warning("%s", unsupported_message(self.backend, missing))
