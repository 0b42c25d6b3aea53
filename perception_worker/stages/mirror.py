"""Test-time augmentation: the detector again on the mirrored image (``PipelineConfig.mirror``).

A detector trained on photographs of rooms scores a chair seen from an odd angle, or cut by the
image's border, low and unevenly: the same chair may clear the threshold in one frame and not in
the next. The mirrored image is as plausible a photograph as the original (the COCO detectors were
trained with horizontal flips), and the network's second look at it is partly independent of the
first. The mirrored image's boxes are mirrored back and merged with the original's, class by class:

- ``"max"``: the union, duplicates suppressed (NMS): a box either look finds stands, with the better
  score of the two; more objects found, and more false ones;
- ``"mean"``: boxes of one class that overlap (IoU ≥ ``match_iou``) are one detection whose box is
  the score-weighted mean of the two and whose score is their mean; a box only one look finds keeps
  half its score (the other look's is taken as zero), so what only one look finds needs twice the
  score to stand, and what both find stands on their agreement.

Spent on every asked class (the cost is one more detector run per frame and pass).
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from detectors.boxes import iou_matrix, nms
from perception_worker.stages.detect import detect
from shared.detection import Detection, Detector

MERGES = ("max", "mean")


def mirror_boxes(dets: list[Detection], width: int) -> list[Detection]:
    """Detections of the mirrored image (of ``width`` pixels) as boxes of the original image."""
    return [Detection(d.cls, d.score, (width - d.box[2], d.box[1], width - d.box[0], d.box[3])) for d in dets]


def merge_views(first: list[Detection], second: list[Detection], merge: str = "max", iou: float = 0.5,
                match_iou: float = 0.55) -> list[Detection]:
    """Two looks' detections of one image merged per class (see the module's note for ``merge``)."""
    if merge not in MERGES:
        raise ValueError(f"mirror merge {merge!r}: expected one of {', '.join(MERGES)}")
    if merge == "max":
        found = first + second
        if not found:
            return []
        names = sorted({d.cls for d in found})
        keep = nms(np.array([d.box for d in found], float), np.array([d.score for d in found], float),
                   np.array([names.index(d.cls) for d in found]), iou)
        out = [found[k] for k in keep]
    else:
        out = []
        for cls in sorted({d.cls for d in first + second}):
            a = sorted((d for d in first if d.cls == cls), key=lambda d: -d.score)
            b = sorted((d for d in second if d.cls == cls), key=lambda d: -d.score)
            ious = iou_matrix([d.box for d in a], [d.box for d in b]) if a and b else np.zeros((len(a), len(b)))
            used: set[int] = set()
            for i, d in enumerate(a):
                cands = [j for j in np.argsort(-ious[i]) if j not in used and ious[i, j] >= match_iou] if b else []
                if cands:
                    e = b[cands[0]]
                    used.add(int(cands[0]))
                    w = np.array([d.score, e.score])
                    box = (np.array([d.box, e.box]) * w[:, None]).sum(axis=0) / w.sum()
                    out.append(Detection(cls, float(w.mean()), tuple(float(v) for v in box)))
                else:
                    out.append(Detection(cls, d.score / 2, d.box))
            out += [Detection(cls, e.score / 2, e.box) for j, e in enumerate(b) if j not in used]
    out.sort(key=lambda d: (d.cls, -d.score, d.box))
    return out


def mirrored_detect(detector: Detector, rgb: np.ndarray, whole: list[Detection], classes: Sequence[str],
                    min_score: float, cross_iou: float, class_min_score: Mapping[str, float] | None,
                    merge: str = "max") -> list[Detection]:
    """``whole`` (the image's detections of ``classes``) merged with those of the mirrored image, both
    looks made at the same scores; the merged detections are held to those scores again (with
    ``"mean"``, a box only one look finds then needs twice the score)."""
    if not classes:
        return whole
    back = mirror_boxes(detect(detector, np.ascontiguousarray(rgb[:, ::-1]), classes, min_score, cross_iou,
                               class_min_score), rgb.shape[1])
    merged = merge_views(whole, back, merge)
    return [d for d in merged if d.score >= (class_min_score or {}).get(d.cls, min_score)]
