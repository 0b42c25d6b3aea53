"""Average precision (mAP@0.5) and the box helpers of the detector backends."""
import numpy as np
import pytest

from training.metrics import ap_per_class, mean_ap
from shared.detection import Detection
from detectors.boxes import iou_matrix, letterbox, nms


def d(cls, score, box):
    return Detection(cls, score, box)


def test_perfect_detections_give_ap_one_and_misses_lower_it():
    gts = [[("cup", (0, 0, 10, 10)), ("ball", (20, 20, 40, 40))], [("cup", (5, 5, 15, 15))]]
    perfect = [[d("cup", 0.9, (0, 0, 10, 10)), d("ball", 0.8, (21, 20, 40, 41))], [d("cup", 0.7, (5, 5, 15, 15))]]
    per = ap_per_class(perfect, gts)
    assert per["cup"]["ap"] == pytest.approx(1.0) and per["ball"]["ap"] == pytest.approx(1.0)
    missed = [[d("cup", 0.9, (0, 0, 10, 10))], []]
    assert ap_per_class(missed, gts)["cup"]["ap"] == pytest.approx(0.5)
    assert ap_per_class(missed, gts)["ball"]["ap"] == 0.0


def test_a_confident_false_positive_costs_precision_and_duplicates_count_as_false():
    gts = [[("cup", (0, 0, 10, 10))]]
    fp_first = [[d("cup", 0.95, (50, 50, 60, 60)), d("cup", 0.5, (0, 0, 10, 10))]]
    assert ap_per_class(fp_first, gts)["cup"]["ap"] == pytest.approx(0.5)
    dup = [[d("cup", 0.9, (0, 0, 10, 10)), d("cup", 0.8, (0, 0, 10, 11))]]
    assert ap_per_class(dup, gts)["cup"]["ap"] == pytest.approx(1.0)  # the duplicate ranks after the hit
    wrong_class = [[d("ball", 0.9, (0, 0, 10, 10))]]
    assert ap_per_class(wrong_class, gts)["cup"]["ap"] == 0.0


def test_ignore_boxes_neither_reward_nor_penalise():
    gts = [[("cup", (0, 0, 10, 10))]]
    dets = [[d("cup", 0.95, (50, 50, 60, 60)), d("cup", 0.5, (0, 0, 10, 10))]]
    per = ap_per_class(dets, gts, ignores=[[("cup", (50, 50, 60, 61))]])
    assert per["cup"]["ap"] == pytest.approx(1.0) and per["cup"]["n_det"] == 1
    assert mean_ap(per) == pytest.approx(1.0)


def test_iou_nms_and_letterbox():
    a = np.array([[0, 0, 10, 10], [5, 0, 15, 10], [100, 100, 110, 110]], float)
    assert iou_matrix(a, a)[0, 1] == pytest.approx(50 / 150)
    keep = nms(a, np.array([0.9, 0.8, 0.7]), np.array([0, 0, 0]), iou=0.3)
    assert list(keep) == [0, 2]
    keep = nms(a, np.array([0.9, 0.8, 0.7]), np.array([0, 1, 0]), iou=0.3)  # other class: kept
    assert list(keep) == [0, 1, 2]
    img = np.zeros((480, 640, 3), np.uint8)
    out, lb = letterbox(img, 320, 320)
    assert out.shape == (320, 320, 3) and lb.scale == 0.5 and lb.pad_y == 40
    np.testing.assert_allclose(lb.to_image(np.array([[0, 40, 320, 280.0]])), [[0, 0, 640, 480]])


def test_f1_threshold_picks_the_cut_between_hits_and_false_alarms():
    from training.metrics import f1_threshold
    gts = [[("cup", (0, 0, 10, 10)), ("ball", (20, 20, 40, 40))], [("cup", (5, 5, 15, 15))]]
    dets = [[d("cup", 0.9, (0, 0, 10, 10)), d("ball", 0.7, (20, 20, 40, 40)), d("cup", 0.3, (50, 50, 60, 60))],
            [d("cup", 0.6, (5, 5, 15, 15)), d("ball", 0.2, (0, 0, 5, 5))]]
    got = f1_threshold(dets, gts)
    assert got["threshold"] == pytest.approx(0.6) and got["f1"] == pytest.approx(1.0)
    assert got["precision"] == pytest.approx(1.0) and got["recall"] == pytest.approx(1.0)
    assert f1_threshold(dets, gts, floor=0.65)["recall"] == pytest.approx(2 / 3)
    assert f1_threshold([[]], [[]])["f1"] == 0.0


def test_evaluation_can_score_only_what_a_gate_keeps():
    """``keep`` drops detections and turns the ground truth it rejects into ignored boxes: a missed
    far (small) object no longer lowers AP, and a detection on it is no false positive."""
    from training.evaluate import evaluate_detector

    near, far = (100.0, 100.0, 200.0, 220.0), (400.0, 200.0, 410.0, 212.0)

    class Fixed:
        def detect(self, image, classes=None, score_threshold=None):
            return [Detection("chair", 0.9, near), Detection("chair", 0.8, (300.0, 300.0, 312.0, 310.0))]

    frames = [(np.zeros((480, 640, 3), np.uint8), [("chair", near), ("chair", far)])]
    everything = evaluate_detector(Fixed(), frames)
    assert everything["per_class"]["chair"]["ap"] == pytest.approx(0.5, abs=0.01)  # one of two found
    big = lambda c, b: (b[2] - b[0]) >= 50  # noqa: E731
    gated = evaluate_detector(Fixed(), frames, keep=big)
    assert gated["per_class"]["chair"]["n_gt"] == 1
    assert gated["per_class"]["chair"]["ap"] == pytest.approx(1.0)
