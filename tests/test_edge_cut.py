"""Boxes cut by the image's border (issue 21, recall): a car or a sofa beside the robot shows only
its near part at the image's edge, and the detector's box covers that part alone. A cut side only
bounds the object's apparent size from below, so neither the range gate (decided from the box
before any depth is decoded) nor the too-small size test may judge the object by it; the
too-large test still applies (the part is no larger than the whole)."""
from __future__ import annotations

import numpy as np

from perception_worker.config import PipelineConfig
from perception_worker.frame import Frame, encode_rgbd
from perception_worker.pipeline import Pipeline
from perception_worker.plan import parse_classifiers
from perception_worker.stages.denoise import Crop, cut_by_edge, plausible_size, within_reach
from shared.camera import D435, DEFAULT_EXTRINSICS
from shared.geometry import Pose2D
from shared.messages import encode

K = D435
CAR = 4.3  # CLASS_EXTENT["car"]
EDGE_BOX = (560.0, 150.0, 640.0, 350.0)  # the near end of a car 3 m away, cut by the right edge: 80 x 200 px
INNER_BOX = (470.0, 150.0, 550.0, 350.0)  # the same box clear of the edge


def test_a_box_is_cut_where_it_reaches_the_border():
    assert cut_by_edge(EDGE_BOX, K, 2) == (True, False)
    assert cut_by_edge(INNER_BOX, K, 2) == (False, False)
    assert cut_by_edge((100, 0, 200, 300), K, 2) == (False, True)
    assert cut_by_edge((1.5, 100, 200, 479), K, 2) == (True, True)


def test_the_range_gate_does_not_judge_a_cut_box_by_its_visible_part():
    # 200 px at 6 m spans 1.95 m, below half a car's 4.3 m: a whole box that small frames a car beyond range
    assert not within_reach(INNER_BOX, K, CAR, 6.0, 0.5)
    assert not within_reach(EDGE_BOX, K, CAR, 3.5, 0.5)  # told nothing about the edge: as before
    assert within_reach(EDGE_BOX, K, CAR, 3.5, 0.5, cut_by_edge(EDGE_BOX, K, 2))
    # a box clear of the border is judged exactly as before, whatever it is told
    assert within_reach((0, 0, 100, 185), K, 0.9, 3.5, 0.5) and not within_reach((10, 10, 40, 65), K, 0.9, 3.5, 0.5)


def test_a_cut_box_may_frame_a_part_but_never_more_than_its_class():
    at3 = Crop(np.zeros((20, 3)), np.zeros((20, 2), int), np.full(20, 3.0))
    # 200 px at 3 m: a 0.98 m part, under 0.35 of a car: too small for a whole car, fine for a part of one
    assert not plausible_size(at3, EDGE_BOX, K, CAR, (0.35, 3.0))
    assert plausible_size(at3, EDGE_BOX, K, CAR, (0.35, 3.0), (True, False))
    # a cut cup box spanning 0.98 m already shows more than 3 x 0.12 m could: no cup, cut or not
    assert not plausible_size(at3, EDGE_BOX, K, 0.12, (0.35, 3.0), (True, False))


def _car_frame(box) -> Frame:
    """A frame whose depth is a far wall (9 m, beyond every range) but for a car's flank 3 m away
    filling ``box``."""
    x0, y0, x1, y1 = (int(v) for v in box)
    depth = np.full((K.height, K.width), 9.0, np.float32)
    depth[y0:y1, x0:x1] = 3.0
    rgb = np.full((K.height, K.width, 3), 200, np.uint8)
    rgb[y0:y1, x0:x1] = (200, 20, 20)
    msg = encode_rgbd("husky1", 0, "parking_lot", Pose2D(0.0, 0.0, 0.0), rgb, depth, K, DEFAULT_EXTRINSICS, stamp=0.0)
    return Frame.from_payload(encode(msg))


def test_the_pipeline_places_a_car_cut_by_the_image_edge():
    plan = parse_classifiers(["detector(car)", "denoise", "bbox", "pose"])

    def placed(box, cfg: PipelineConfig):
        return Pipeline(None, cfg).process(_car_frame(box), plan, detections={"car": [[0.9, list(box)]]}).objects

    got = placed(EDGE_BOX, PipelineConfig())
    assert len(got) == 1 and not got[0].weak  # within the depth range: strong evidence
    assert 2.5 < float(np.hypot(*got[0].center[:2])) < 4.0  # on the car's flank, 3 m from the camera
    assert got[0].weight == PipelineConfig().truncated_weight  # its centre is still less certain
    assert placed(EDGE_BOX, PipelineConfig(edge_cut_sizes=False)) == []  # the gate as before: dropped, also at 6 m
    assert placed(INNER_BOX, PipelineConfig()) == []  # clear of the edge, the box frames a car beyond range
