"""The closed vocabularies every part of the system agrees on.

Scene labels, object classes and colour names are snake_case so they can be used directly
as Zenoh key chunks (``robots/husky1/obs/parking_lot/rgbd/000001``).
"""
from __future__ import annotations

SCENE_LABELS: tuple[str, ...] = (
    "hallway",
    "kitchen",
    "laboratory",
    "office",
    "parking_lot",
    "lobby",
    "conference_room",
    "storage",
)

# Classes a person navigates to in the paper's domain.
NAVIGATION_CLASSES: tuple[str, ...] = (
    "cup",
    "ball",
    "umbrella",
    "suitcase",
    "keyboard",
    "chair",
    "cone",
)

# Classes that make a scene recognisable from what is in it.
SCENE_TYPICAL_CLASSES: tuple[str, ...] = (
    "microwave",
    "refrigerator",
    "sink",
    "laptop",
    "monitor",
    "car",
    "bench",
    "potted_plant",
    "fire_extinguisher",
)

OBJECT_CLASSES: tuple[str, ...] = NAVIGATION_CLASSES + SCENE_TYPICAL_CLASSES

COLORS: tuple[str, ...] = (
    "red",
    "orange",
    "yellow",
    "green",
    "blue",
    "purple",
    "white",
    "gray",
    "black",
)

# Point-cloud / property classifiers the perception DCG can switch on besides detectors.
PROPERTY_CLASSIFIERS: tuple[str, ...] = ("color", "pose", "bbox", "denoise")

SENSORS: tuple[str, ...] = ("rgbd", "scan", "odom")


def detector_symbol(cls: str) -> str:
    return f"detector({cls})"


ALL_CLASSIFIERS: tuple[str, ...] = tuple(detector_symbol(c) for c in OBJECT_CLASSES) + PROPERTY_CLASSIFIERS
