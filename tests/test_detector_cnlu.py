"""The ``cnlu`` backend with the shipped, trained model (no torch): its card, detections on
held-apart rendered frames, the class-subset and score parameters, and resolution
independence (letterboxing)."""
import cv2
import numpy as np
import pytest

from shared.detection import Detector
from detectors import load_detector
from detectors.boxes import iou_matrix
from detectors.cnlu import DEFAULT_MODEL
from shared.vocabulary import NAVIGATION_CLASSES, OBJECT_CLASSES


def test_the_trained_model_ships_with_its_card():
    assert DEFAULT_MODEL.exists(), "detectors/models/cnlu_detector.onnx must be in git"
    assert DEFAULT_MODEL.stat().st_size < 5_000_000  # a few MB at most
    det = load_detector("cnlu")
    assert isinstance(det, Detector)
    assert det.classes == OBJECT_CLASSES
    card = det.meta
    assert card["command"].startswith("python -m training train-detector")
    assert {"seed", "data", "steps_trained", "val"} <= set(card)
    assert card["data"]["train_images"] > 1000 and card["data"]["data_seed"] == 0
    assert card["val"]["map_nav"] > 0.3  # a trained model, not an untrained one (see the card for the figures)


@pytest.fixture(scope="module")
def frames():
    """Sixteen randomised scenes of the training generator drawn with the seeds of the ``test``
    split (never rendered for training or validation), 320x240, with their true boxes."""
    from training.dataset import SPLITS
    from simulator.training_data import random_training_sample
    from shared.camera import D435
    return [random_training_sample(np.random.default_rng([0, SPLITS["test"], k]), D435.scaled(0.5))
            for k in range(16)]


def match(dets, boxes, iou=0.5):
    """Greedy same-class matching, best score first: the number of true positives."""
    used, tp = set(), 0
    for d in sorted(dets, key=lambda d: -d.score):
        for k, (cls, box) in enumerate(boxes):
            if k not in used and cls == d.cls and iou_matrix([d.box], [box])[0, 0] >= iou:
                used.add(k)
                tp += 1
                break
    return tp


def test_detections_on_held_apart_renders_match_the_true_objects(frames):
    det = load_detector("cnlu")
    tp = n_det = n_gt = 0
    for image, boxes in frames:
        found = det.detect(image)
        tp, n_det, n_gt = tp + match(found, boxes), n_det + len(found), n_gt + len(boxes)
        for d in found:
            assert d.cls in OBJECT_CLASSES and det.score_threshold <= d.score <= 1.0
            x0, y0, x1, y1 = d.box
            assert 0 <= x0 < x1 <= 320 and 0 <= y0 < y1 <= 240
    assert n_gt >= 30
    # measured with the shipped model: recall 0.45, precision 0.82 at the card's threshold
    assert tp / n_gt >= 0.3, (tp, n_gt)
    assert tp / n_det >= 0.6, (tp, n_det)


def test_class_subset_and_score_threshold(frames):
    det = load_detector("cnlu")
    image = max(frames, key=lambda f: len(f[1]))[0]
    everything = det.detect(image, score_threshold=0.1)
    assert len({d.cls for d in everything}) >= 2
    wanted = sorted({d.cls for d in everything})[:1] + ["umbrella"]
    subset = det.detect(image, classes=wanted, score_threshold=0.1)
    assert subset and {d.cls for d in subset} <= set(wanted)
    assert set(subset) == {d for d in everything if d.cls in wanted}
    assert det.detect(image, classes=[]) == []
    strict = det.detect(image, score_threshold=0.6)
    assert set(strict) <= set(everything) and all(d.score >= 0.6 for d in strict)
    assert set(NAVIGATION_CLASSES) <= set(det.classes)


def test_a_full_resolution_frame_gives_the_same_objects_in_its_own_pixels(frames):
    det = load_detector("cnlu", passes="base")   # one input size: letterboxing alone
    image = max(frames, key=lambda f: len(f[1]))[0]
    small = det.detect(image)
    big = det.detect(cv2.resize(image, (640, 480), interpolation=cv2.INTER_NEAREST))
    assert small
    for d in small:
        same = [b for b in big if b.cls == d.cls and iou_matrix([np.array(b.box) / 2], [d.box])[0, 0] > 0.8]
        assert same, d


def test_each_class_is_reported_by_one_pass_which_runs_only_when_asked(frames):
    det = load_detector("cnlu")
    base = load_detector("cnlu", passes="base")
    assert len(base.passes) == 1 and base.passes[0].classes == frozenset(OBJECT_CLASSES)
    owners = [p for p in det.passes for c in p.classes]
    assert sorted(c for p in det.passes for c in p.classes) == sorted(OBJECT_CLASSES) and len(owners) == 16
    image = cv2.resize(max(frames, key=lambda f: len(f[1]))[0], (640, 480))
    everything = set(det.detect(image, score_threshold=0.1))
    for p in det.passes:
        if not p.classes:
            continue
        c = sorted(p.classes)[0]
        assert det.passes_for([c]) == [p.name]
        assert [part.name for part, _ in det.split([c])] == [p.name]
        mine = {d for d in everything if d.cls in p.classes}
        part = next(q for q, _ in det.split(p.classes))
        assert set(part.detect(image, score_threshold=0.1)) == mine   # a pass alone = its share of detect()
        assert set(det.detect(image, classes=[c], score_threshold=0.1)) == {d for d in mine if d.cls == c}
    assert det.passes_for(None) == [p.name for p in det.passes]


def test_a_card_with_passes_splits_the_classes_between_its_models(tmp_path, frames):
    import json
    import shutil

    shutil.copyfile(DEFAULT_MODEL, tmp_path / "m.onnx")
    shutil.copyfile(DEFAULT_MODEL, tmp_path / "m_second.onnx")
    card = json.loads(DEFAULT_MODEL.with_suffix(".json").read_text())
    first, second = list(OBJECT_CLASSES[:8]), list(OBJECT_CLASSES[8:])
    card["passes"] = [{"input_size": card["input_size"], "classes": first},
                      {"input_size": card["input_size"], "classes": second, "file": "m_second.onnx",
                       "score_threshold": 0.5}]
    (tmp_path / "m.json").write_text(json.dumps(card))
    det, one = load_detector("cnlu", tmp_path / "m.onnx"), load_detector("cnlu", tmp_path / "m.onnx", passes="base")
    assert [p.name for p in det.passes] == ["320x240", "320x240"] and one.passes[0].classes == frozenset(OBJECT_CLASSES)
    assert det.fingerprint != one.fingerprint
    for image, _ in frames[:6]:
        low = one.detect(image, score_threshold=det.score_threshold)
        high = one.detect(image, score_threshold=0.5)
        expect = {d for d in low if d.cls in first} | {d for d in high if d.cls in second}
        assert set(det.detect(image)) == expect
        assert det.detect(image, classes=first[:2]) == [d for d in det.detect(image) if d.cls in first[:2]]
    with pytest.raises(ValueError):
        load_detector("cnlu", passes="some")
