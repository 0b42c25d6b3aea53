"""Detection metrics (numpy only): average precision at an IoU threshold, per class (VOC
all-point interpolation), and their mean."""
from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable, Sequence

import numpy as np

from detectors.boxes import iou_matrix
from shared.detection import Detection

GroundTruth = Sequence[tuple[str, tuple[float, float, float, float]]]


def average_precision(recall: np.ndarray, precision: np.ndarray) -> float:
    r = np.concatenate([[0.0], recall, [1.0]])
    p = np.concatenate([[0.0], precision, [0.0]])
    p = np.maximum.accumulate(p[::-1])[::-1]
    i = np.nonzero(r[1:] != r[:-1])[0]
    return float(np.sum((r[i + 1] - r[i]) * p[i + 1]))


def match_detections(detections: Iterable[list[Detection]], truths: Iterable[GroundTruth], iou: float = 0.5,
                     ignores: Iterable[GroundTruth] | None = None
                     ) -> tuple[dict[str, list[tuple[float, bool]]], dict[str, int]]:
    """Greedy matching, best score first, per frame and class: per class the ``(score, hit)`` of
    every detection and the number of ground-truth objects. A detection that matches no ground
    truth but one of the frame's ``ignores`` boxes (same class, IoU >= ``iou``) is left out."""
    scored: dict[str, list[tuple[float, bool]]] = defaultdict(list)
    n_gt: dict[str, int] = defaultdict(int)
    truths = list(truths)
    ignores = list(ignores) if ignores is not None else [[] for _ in truths]
    for dets, gts, ign in zip(detections, truths, ignores):
        ign_by_cls: dict[str, list] = defaultdict(list)
        for cls, box in ign:
            ign_by_cls[cls].append(box)
        by_cls_gt: dict[str, list] = defaultdict(list)
        for cls, box in gts:
            by_cls_gt[cls].append(box)
            n_gt[cls] += 1
        by_cls_det: dict[str, list[Detection]] = defaultdict(list)
        for d in dets:
            by_cls_det[d.cls].append(d)
        for cls, ds in by_cls_det.items():
            ds = sorted(ds, key=lambda d: -d.score)
            g = np.asarray(by_cls_gt.get(cls, []), np.float64).reshape(-1, 4)
            used = np.zeros(len(g), bool)
            ious = iou_matrix(np.asarray([d.box for d in ds]), g) if len(g) else None
            for k, d in enumerate(ds):
                hit = False
                if ious is not None:
                    cand = np.where(~used, ious[k], -1.0)
                    j = int(np.argmax(cand))
                    if cand[j] >= iou:
                        used[j] = True
                        hit = True
                if not hit and ign_by_cls.get(cls) and \
                        iou_matrix(np.asarray([d.box]), np.asarray(ign_by_cls[cls])).max() >= iou:
                    continue  # on an ignored object: neither right nor wrong
                scored[cls].append((d.score, hit))
    return scored, n_gt


def ap_per_class(detections: Iterable[list[Detection]], truths: Iterable[GroundTruth], iou: float = 0.5,
                 classes: Sequence[str] | None = None, ignores: Iterable[GroundTruth] | None = None
                 ) -> dict[str, dict[str, float]]:
    """Per class: ``ap``, ``n_gt`` and ``n_det`` over a set of frames. Classes without ground
    truth are left out (their AP is undefined). Detections on ``ignores`` boxes are left out."""
    scored, n_gt = match_detections(detections, truths, iou, ignores)
    out: dict[str, dict[str, float]] = {}
    for cls in (classes if classes is not None else sorted(n_gt)):
        if n_gt.get(cls, 0) == 0:
            continue
        s = sorted(scored.get(cls, []), key=lambda t: -t[0])
        tp = np.cumsum([h for _, h in s]) if s else np.zeros(0)
        fp = np.cumsum([not h for _, h in s]) if s else np.zeros(0)
        recall = tp / n_gt[cls]
        precision = tp / np.maximum(tp + fp, 1e-9)
        out[cls] = {"ap": average_precision(recall, precision) if s else 0.0, "n_gt": n_gt[cls], "n_det": len(s)}
    return out


def mean_ap(per_class: dict[str, dict[str, float]], classes: Iterable[str] | None = None) -> float:
    vals = [v["ap"] for c, v in per_class.items() if classes is None or c in set(classes)]
    return float(np.mean(vals)) if vals else float("nan")


def f1_threshold(detections: Iterable[list[Detection]], truths: Iterable[GroundTruth], iou: float = 0.5,
                 ignores: Iterable[GroundTruth] | None = None, floor: float = 0.1) -> dict[str, float]:
    """The score threshold (at least ``floor``) that maximises F1 over all classes together, with
    the precision and recall there."""
    scored, n_gt = match_detections(detections, truths, iou, ignores)
    s = sorted(((sc, h) for v in scored.values() for sc, h in v if sc >= floor), key=lambda t: -t[0])
    total = sum(n_gt.values())
    if not s or total == 0:
        return {"threshold": floor, "f1": 0.0, "precision": 0.0, "recall": 0.0}
    tp = np.cumsum([h for _, h in s])
    n = np.arange(1, len(s) + 1)
    f1 = 2 * tp / (n + total)
    k = int(np.argmax(f1))
    return {"threshold": float(s[k][0]), "f1": float(f1[k]), "precision": float(tp[k] / n[k]),
            "recall": float(tp[k] / total)}
