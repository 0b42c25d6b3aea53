"""Evaluation of an exported detector (onnxruntime, the run-time backend, no torch):
mAP@0.5 per class on labelled frames, printed as a table."""
from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from detectors import load_detector
from shared.vocabulary import NAVIGATION_CLASSES, OBJECT_CLASSES
from training.metrics import ap_per_class, mean_ap

Frame = tuple[np.ndarray, np.ndarray, np.ndarray]  # image, boxes (N, 4), class indices (N,)


def evaluate_detector(detector, frames: Iterable[tuple[np.ndarray, list[tuple[str, tuple]]]],
                      threshold: float = 0.05, ignores: list | None = None,
                      keep: Callable[[str, tuple], bool] | None = None) -> dict:
    """mAP@0.5 of ``detector`` on ``(image, [(cls, box)])`` frames; detections above ``threshold``.
    ``ignores``: per frame, ``(cls, box)`` objects a detection may hit without counting either way.
    ``keep(cls, box)``: only the objects and detections it accepts are scored (the others' ground
    truth becomes ignored), e.g. what the perception pipeline's range gate lets through."""
    dets, truths, ignored = [], [], []
    for k, (image, gt) in enumerate(frames):
        found = detector.detect(image, score_threshold=threshold)
        ign = list(ignores[k]) if ignores is not None else []
        if keep is not None:
            found = [d for d in found if keep(d.cls, d.box)]
            ign += [(c, b) for c, b in gt if not keep(c, b)]
            gt = [(c, b) for c, b in gt if keep(c, b)]
        dets.append(found)
        truths.append(gt)
        ignored.append(ign)
    per = ap_per_class(dets, truths, classes=OBJECT_CLASSES, ignores=ignored)
    return {"map": mean_ap(per), "map_nav": mean_ap(per, NAVIGATION_CLASSES), "per_class": per,
            "frames": len(truths)}


def evaluate_onnx(model: Path, frames: list[Frame], threshold: float = 0.05) -> dict:
    det = load_detector("cnlu", model, passes="base")
    return evaluate_detector(det, ((img, [(OBJECT_CLASSES[l], tuple(b)) for l, b in zip(lab, box)])
                                   for img, box, lab in frames), threshold)


def print_table(result: dict, title: str, console: Console | None = None) -> None:
    console = console or Console()
    t = Table(title=f"mAP@0.5 — {title} ({result['frames']} frames)")
    for col in ("class", "AP@0.5", "objects", "detections"):
        t.add_column(col, justify="right" if col != "class" else "left")
    for cls, v in result["per_class"].items():
        mark = "*" if cls in NAVIGATION_CLASSES else ""
        t.add_row(cls + mark, f"{v['ap']:.3f}", str(v["n_gt"]), str(v["n_det"]))
    t.add_row("mean (navigation*)", f"{result['map_nav']:.3f}", "", "")
    t.add_row("mean (all)", f"{result['map']:.3f}", "", "")
    console.print(t)
