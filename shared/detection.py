"""The detector interface shared by the robot's scene classifier and the perception workers."""
from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True, slots=True)
class Detection:
    """One detected object: class name, confidence in [0, 1], box ``(x0, y0, x1, y1)`` in pixels."""

    cls: str
    score: float
    box: tuple[float, float, float, float]


@runtime_checkable
class Detector(Protocol):
    """Image in (RGB, uint8, HxWx3), detections out.

    ``classes`` restricts what is reported (adaptive perception asks for a subset);
    ``None`` reports every class the detector knows.
    """

    classes: tuple[str, ...]

    def detect(self, image: np.ndarray, classes: Iterable[str] | None = None) -> list[Detection]: ...


def detector_passes(detector: Detector, classes: Iterable[str]) -> list[tuple[Detector, list[str]]]:
    """The parts of ``detector`` that report ``classes``, each with the asked classes it reports:
    the passes of a multi-pass detector (``split``, e.g. one per input size), else the detector
    itself with every asked class."""
    split = getattr(detector, "split", None)
    if callable(split):
        return split(classes)
    return [(detector, list(classes))]
