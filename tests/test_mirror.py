"""Test-time augmentation (issue 28): the detector again on the mirrored image, the two looks merged
per class (``perception_worker/stages/mirror.py``, ``PipelineConfig.mirror``) — with a detector that,
like a real one, finds an object from one side better than from the other."""
from __future__ import annotations

import numpy as np
import pytest

from perception_worker.config import PipelineConfig
from perception_worker.stages.detect import detect
from perception_worker.stages.mirror import merge_views, mirror_boxes, mirrored_detect
from shared.detection import Detection


class OneSided:
    """Finds a 'chair' where a white stripe has a grey stripe to its right, not to its left; its score
    is the white stripe's brightness (a bright one 0.9, a dim one 0.4)."""

    classes = ("chair",)

    def detect(self, image, classes=None):
        out = []
        white = image[..., 0] >= 150
        for y, x in zip(*np.nonzero(white[:, :-1] & ~white[:, 1:])):  # a white stripe's last column
            if y % 40 == 10 and 90 <= image[y, x + 1, 0] <= 110:  # one row per object, grey to its right
                x0 = x
                while x0 > 0 and white[y, x0 - 1]:
                    x0 -= 1
                out.append(Detection("chair", 0.9 if image[y, x, 0] > 200 else 0.4, (x0, y - 10, x + 21, y + 30)))
        return out


def _object(img, x, y, facing_right=True, bright=True):
    white, grey = (255 if bright else 160), 100
    a, b = (x, x + 20) if facing_right else (x + 20, x)
    img[y - 10:y + 30, a:a + 20] = white
    img[y - 10:y + 30, b:b + 20] = grey


def test_mirrored_boxes_land_on_the_objects_in_the_original_image():
    d = [Detection("cup", 0.5, (10.0, 5.0, 30.0, 25.0))]
    assert mirror_boxes(d, 100)[0].box == (70.0, 5.0, 90.0, 25.0)
    assert mirror_boxes(mirror_boxes(d, 100), 100) == d


def test_an_object_seen_from_its_other_side_is_found_on_the_mirrored_image():
    det, img = OneSided(), np.zeros((240, 320, 3), np.uint8)
    _object(img, 40, 50)  # white then grey: the detector's side
    _object(img, 200, 130, facing_right=False)  # grey then white: missed
    whole = detect(det, img, ["chair"], 0.3)
    assert [d.box[0] for d in whole] == [40]
    got = mirrored_detect(det, img, whole, ["chair"], 0.3, 1.0, None, "max")
    assert sorted(round(d.box[0]) for d in got) == [40, 200]  # both, the second where it is in the image
    assert all(d.score == 0.9 for d in got)
    assert mirrored_detect(det, img, whole, [], 0.3, 1.0, None, "max") == whole  # nothing asked: no second look


def test_mean_merge_halves_what_one_look_finds_and_averages_what_both_find():
    a = [Detection("chair", 0.8, (0, 0, 10, 10)), Detection("chair", 0.6, (50, 0, 60, 10))]
    b = [Detection("chair", 0.4, (1, 0, 11, 10)), Detection("cup", 0.6, (50, 0, 60, 10))]
    got = {(d.cls, round(d.box[0])): d for d in merge_views(a, b, "mean")}
    assert got[("chair", 0)].score == pytest.approx(0.6)  # both looks: their mean, the box weighted by score
    assert got[("chair", 0)].box[0] == pytest.approx(1 / 3)
    assert got[("chair", 50)].score == pytest.approx(0.3) and got[("cup", 50)].score == pytest.approx(0.3)
    kept = {(d.cls, round(d.box[0])) for d in merge_views(a, b, "max")}
    assert kept == {("chair", 0), ("chair", 50), ("cup", 50)}  # max: the union, one chair box of the pair
    with pytest.raises(ValueError, match="expected one of"):
        merge_views(a, b, "min")


def test_mean_merge_drops_a_box_only_one_look_finds_unless_it_clears_twice_the_score():
    det, img = OneSided(), np.zeros((240, 320, 3), np.uint8)
    _object(img, 40, 50)  # one look, 0.9: 0.45 stands at 0.3
    _object(img, 200, 130, bright=False)  # one look, 0.4: 0.2 does not
    whole = detect(det, img, ["chair"], 0.3)
    assert len(whole) == 2
    got = mirrored_detect(det, img, whole, ["chair"], 0.3, 1.0, None, "mean")
    assert [(round(d.box[0]), d.score) for d in got] == [(40, pytest.approx(0.45))]


def test_the_pipeline_takes_the_second_look_only_when_asked():
    assert PipelineConfig().mirror is None
    assert PipelineConfig(mirror="mean").fingerprint() != PipelineConfig().fingerprint()  # new cache entries
    with pytest.raises(ValueError):
        PipelineConfig(mirror="flip")


def test_the_pipeline_places_what_only_the_mirrored_look_finds():
    """Through ``Pipeline``: a detector that finds the scene's chair on the mirrored image only (its
    first look each frame finds nothing) gives an object with ``mirror`` on, none with it off."""
    from perception_worker.pipeline import Pipeline
    from perception_worker.plan import parse_classifiers
    from shared.camera_model import KINECT_V1
    from tests.test_real_depth import BOX, _frame, kinect_scene

    class SecondLookOnly:
        width = height = None

        def __init__(self):
            self.calls = 0

        def detect(self, image, classes=None):
            self.calls += 1
            if self.calls % 2:
                return []
            w = image.shape[1]
            return [Detection("chair", 0.9, (w - BOX[2], BOX[1], w - BOX[0], BOX[3]))]

    plan = parse_classifiers(["detector(chair)", "denoise", "bbox", "pose"])
    frame = _frame(kinect_scene(), KINECT_V1)
    assert Pipeline(SecondLookOnly(), PipelineConfig()).process(frame, plan).objects == []
    det = SecondLookOnly()
    (o,) = Pipeline(det, PipelineConfig(mirror="max")).process(frame, plan).objects
    assert det.calls == 2 and o.cls == "chair" and o.center is not None
    assert np.allclose(o.box, BOX)
