"""The fusion's real-room tools (issue 28): neighbours a detector tells apart in one frame stay
apart, one place holds one object, size and height priors per class, views that agree in 3-D,
views per class; and the real-room presets the demo gives its worker (``deploy/real/``)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import typer

from perception_worker.config import (
    CLASS_HEIGHT,
    CLASS_SIZE,
    CLASS_THICKNESS,
    ROOM_CLASS_EXTENT,
    ROOM_CLASS_HEIGHT,
    ROOM_CLASS_SIZE,
    ROOM_CLASS_THICKNESS,
    FusionConfig,
    PipelineConfig,
)
from perception_worker.fusion import fuse
from perception_worker.observation import ObjectObservation

ROOT = Path(__file__).resolve().parents[1]


def _obs(cls, x, y, seq, z=0.7, size=0.45, score=0.8, height=0.3):
    return ObjectObservation(cls, score, (0, 0, 1, 1), seq, "kitchen", np.array([x, y, z]),
                             np.array([size, size, height]), 0.0, None, True)


def test_neighbours_one_frame_tells_apart_stay_two_objects():
    # two chairs 0.5 m apart, both seen in three frames (within the chair's association radius, 0.54 m)
    obs = [_obs("chair", x, 0.0, seq) for seq in range(3) for x in (0.0, 0.5)]
    assert len(fuse(obs, FusionConfig())) == 1  # merged into one chair between them
    two = fuse(obs, FusionConfig(split_frames=True))
    assert len(two) == 2 and sorted(round(float(o.center[0]), 2) for o in two) == [0.0, 0.5]
    # two boxes on one chair in a frame (centres 0.2 m apart): still one chair
    one = [_obs("chair", x, 0.0, seq) for seq in range(3) for x in (0.0, 0.2)]
    assert len(fuse(one, FusionConfig(split_frames=True))) == 1


def test_one_place_one_object_the_better_seen_class_stands():
    obs = [_obs("keyboard", 0.0, 2.7, s, z=0.87, size=0.4) for s in range(10)]
    obs += [_obs("sink", 0.05, 2.72, s, z=0.89, size=0.4) for s in range(3)]
    assert sorted(o.cls for o in fuse(obs, FusionConfig())) == ["keyboard", "sink"]
    assert [o.cls for o in fuse(obs, FusionConfig(yield_radius=0.3))] == ["keyboard"]
    # seen about as often: neither yields
    even = [o for o in obs if o.cls == "sink" or o.seq < 4]
    assert len(fuse(even, FusionConfig(yield_radius=0.3))) == 2


def test_size_and_height_priors_per_class():
    cfg = FusionConfig(class_size=CLASS_SIZE, class_height=CLASS_HEIGHT)
    chair = [_obs("chair", 0, 0, s, z=0.7) for s in range(2)]
    tower = [_obs("chair", 2, 0, s, z=0.3) for s in range(2)]  # a PC tower's height, not a chair's
    frame = [_obs("monitor", 4, 0, s, z=1.1, size=0.2) for s in range(2)]  # a photo frame's size
    got = fuse(chair + tower + frame, cfg)
    assert [(o.cls, round(float(o.center[0]))) for o in got] == [("chair", 0)]
    assert len(fuse(chair + tower + frame, FusionConfig())) == 3


def test_views_that_agree_in_3d_and_views_per_class():
    agree = [_obs("cup", 0.0, 0.0, s, size=0.1) for s in range(3)]
    scattered = [_obs("cup", 5.0 + 0.06 * s, 0.0, s, z=0.7 + 0.1 * s, size=0.1) for s in range(3)]
    got = fuse(agree + scattered, FusionConfig(agree_views=3))
    assert [round(float(o.center[0])) for o in got] == [0]
    assert len(fuse(agree + scattered, FusionConfig())) == 2
    assert fuse(agree, FusionConfig(min_observations=2, class_min_observations={"cup": 4})) == []
    assert len(fuse(agree, FusionConfig(min_observations=4, class_min_observations={"cup": 3}))) == 1


def test_the_real_room_presets_load_and_the_demo_takes_them():
    from deploy.demo import worker_config

    for name in ("nanodet-m-416-coco", "yolov8n-int8-coco"):
        cfg = PipelineConfig.model_validate_json((ROOT / "deploy" / "real" / f"{name}.json").read_text())
        assert cfg.fusion.split_frames and cfg.fusion.class_size and cfg.fusion.yield_radius > 0
        assert cfg.detector_score <= min(cfg.class_min_score.values())
        assert worker_config(Path(f"/m/{name}.onnx"), 2, True) == cfg
    thorough = worker_config(Path("/m/yolov8n-int8-coco.onnx"), 2, True, thorough=True)
    assert thorough.mirror == "max" and thorough.tiles == 2 and thorough.fusion.class_thickness
    assert thorough != worker_config(Path("/m/yolov8n-int8-coco.onnx"), 2, True)
    with pytest.raises(typer.BadParameter, match="no thorough real-room preset"):
        worker_config(Path("/m/nanodet-m-416-coco.onnx"), 2, True, thorough=True)
    plain = worker_config(Path("/m/other.onnx"), 3, True)
    assert plain.fusion.min_observations == 3 and not plain.fusion.class_size
    assert not worker_config(Path("/m/yolov8n-int8-coco.onnx"), 2, False).fusion.class_size


def test_geometry_always_runs_the_depth_stages_whatever_p_star_asks():
    """OF+AP's "the monitor" asks for detector(monitor) and pose only: without the object's size the
    size priors cannot judge it, and OF+AP keeps the photo frame B drops (the redkitchen, NanoDet)."""
    from perception_worker.pipeline import Pipeline
    from perception_worker.plan import parse_classifiers
    from shared.camera_model import KINECT_V1
    from tests.test_real_depth import BoxDetector, _frame, kinect_scene

    plan = parse_classifiers(["detector(chair)", "pose"])
    frame = _frame(kinect_scene(), KINECT_V1)
    bare = Pipeline(BoxDetector(), PipelineConfig()).process(frame, plan).objects
    full = Pipeline(BoxDetector(), PipelineConfig(geometry_always=True)).process(frame, plan).objects
    assert bare and full and bare[0].size is None and full[0].size is not None


def test_an_object_seen_only_cut_by_the_image_edge_is_not_judged_too_small():
    cfg = FusionConfig(class_size=CLASS_SIZE, class_height=CLASS_HEIGHT)
    cut = [_obs("chair", 1.5, 1.5, s, z=0.77, size=0.28) for s in range(2)]
    for o in cut:
        o.weight = 0.2  # the pipeline's weight for a box cut by the image's edge
    assert len(fuse(cut, cfg)) == 1
    whole = [_obs("chair", 1.5, 1.5, s, z=0.77, size=0.28) for s in range(2)]
    assert fuse(whole, cfg) == []  # seen whole, 0.28 m is no chair
    big = [_obs("chair", 1.5, 1.5, s, z=0.77, size=1.4) for s in range(2)]
    for o in big:
        o.weight = 0.2
    assert fuse(big, cfg) == []  # the upper bound holds whatever the edge


def test_an_object_that_stands_up_is_no_slab_even_cut_by_the_image_edge():
    """The redkitchen's one false chair of YOLOv8n's mirrored+tiled look: four boxes cut by the image's
    left border whose depth caught only a table's edge, a slab 1 cm high at 0.73 m. A chair's points span
    more height than that from any side; a keyboard's (or a shut laptop's) need not."""
    cfg = FusionConfig(class_size=CLASS_SIZE, class_height=CLASS_HEIGHT, class_thickness=CLASS_THICKNESS)
    slab = [_obs("chair", -0.5, 1.15, s, z=0.73, size=0.25, height=0.01) for s in range(4)]
    for o in slab:
        o.weight = 0.2  # cut by the edge: the footprint's lower bound does not judge it
    assert fuse(slab, cfg) == []
    assert len(fuse(slab, cfg.model_copy(update={"class_thickness": {}}))) == 1  # without the prior it stood
    low_back = [_obs("chair", -0.5, 1.15, s, z=0.73, size=0.25, height=0.1) for s in range(4)]  # seen over a table
    for o in low_back:
        o.weight = 0.2
    assert len(fuse(low_back, cfg)) == 1
    keyboard = [_obs("keyboard", 0.1, 2.7, s, z=0.86, size=0.4, height=0.02) for s in range(2)]
    assert len(fuse(keyboard, cfg)) == 1
    # the fused height span is the views' weighted mean: one view that caught the table does not drop a chair
    mixed = [_obs("chair", 0.0, 0.0, s, height=0.01 if s == 0 else 0.3) for s in range(3)]
    assert len(fuse(mixed, cfg)) == 1


def test_the_coco_classes_beyond_the_projects_have_room_priors_too():
    """A COCO backend reports 80 classes; the redkitchen's B world model (every class asked) held a 'bed' (a
    table top with a chair's seat, 0.75 m, at 0.54 m), a 1.3 m 'book' and a 0.5 m 'cell phone' until the
    real-room priors covered them; a real bed, sofa, table, phone still stand."""
    cfg = FusionConfig(class_size=ROOM_CLASS_SIZE, class_height=ROOM_CLASS_HEIGHT,
                       class_thickness=ROOM_CLASS_THICKNESS, class_extent=ROOM_CLASS_EXTENT)

    def stands(cls, size, z, height=0.3):
        return len(fuse([_obs(cls, 1.0, 1.0, s, z=z, size=size, height=height) for s in range(3)], cfg)) == 1

    assert not stands("bed", 0.75, 0.54) and stands("bed", 1.9, 0.45)
    assert not stands("book", 1.29, 0.44) and stands("book", 0.3, 0.73, height=0.02)  # a book lies flat
    assert not stands("cell_phone", 0.5, 0.76, height=0.1) and stands("cell_phone", 0.15, 0.76, height=0.01)
    assert stands("couch", 2.0, 0.45) and not stands("couch", 2.0, 1.5)  # no sofa floats at 1.5 m
    assert stands("dining_table", 1.2, 0.66, height=0.02)  # a table top is flat
    # a large table seen in parts (three boxes of one frame, 0.2-0.6 m apart) is one table, not three
    parts = [_obs("dining_table", x, y, s, z=0.7, size=0.9, height=0.15) for s in range(3)
             for x, y in ((-0.07, 1.46), (-0.17, 1.67), (0.43, 1.64))]
    assert len(fuse(parts, cfg.model_copy(update={"split_frames": True}))) == 1
    assert len(fuse(parts, FusionConfig(split_frames=True))) > 1  # without the room extents: two or three tables
    for name in ("nanodet-m-416-coco", "yolov8n-int8-coco", "yolov8n-int8-coco.thorough"):
        preset = PipelineConfig.model_validate_json((ROOT / "deploy" / "real" / f"{name}.json").read_text()).fusion
        assert preset.class_size["bed"] == ROOM_CLASS_SIZE["bed"] and preset.class_extent["couch"] == 2.0


def test_the_calibration_never_loosens_a_class_the_tuning_frames_do_not_show():
    """bench_real_world.calibrate: a labelled class gets the lowest threshold and fewest views that keep its
    objects; a class no tuning frame shows (a laptop in this kitchen) has no object to gain, so it keeps the
    worker's 0.35 and two views unless its false objects there make it stricter."""
    from benchmarks.bench_real_world import calibrate

    def frame(n, cls, x, score):
        o = _obs(cls, x, 0.0, n, score=score)
        return o

    obs = [(n, [frame(n, "chair", 0.0, 0.25), frame(n, "laptop", 3.0, 0.3)]) for n in range(0, 40, 10)]
    obs += [(50, [frame(50, "laptop", 6.0, 0.6)]), (60, [frame(60, "laptop", 6.0, 0.6)])]
    truth = [{"id": "chair_1", "cls": "chair", "center": [0.0, 0.0, 0.7], "frames": ["frame-000000"]}]
    th, views, _ = calibrate(obs, truth, range(100), FusionConfig(), weak=False)
    assert th["chair"] == 0.2 and views["chair"] == 2  # the lowest that keeps the chair
    assert th["laptop"] >= 0.35 and views["laptop"] >= 2  # not loosened to 0.2 on no evidence
    assert th["laptop"] > 0.6 or views["laptop"] > 2  # and tightened past its false laptop (0.6, two frames)
    assert th["cone"] == 0.35 and views["cone"] == 2  # never seen, never detected: the worker's own


def test_a_class_weak_floor_marks_its_detections_below_it_weak():
    """PipelineConfig.class_weak_score: per class, the score below which a detection is weak evidence
    (min_score otherwise); bench_real_world calibrates it with the thresholds."""
    from perception_worker.pipeline import Pipeline
    from perception_worker.plan import parse_classifiers
    from shared.camera_model import KINECT_V1
    from tests.test_real_depth import BoxDetector, _frame, kinect_scene

    plan = parse_classifiers(["detector(chair)", "denoise", "bbox", "pose"])
    frame = _frame(kinect_scene(), KINECT_V1)

    def weak(**cfg):
        (o,) = Pipeline(BoxDetector(), PipelineConfig(**cfg)).process(frame, plan).objects  # the chair scores 0.9
        return o.weak

    assert not weak() and not weak(class_weak_score={"chair": 0.5})
    assert weak(class_weak_score={"chair": 0.95}) and weak(min_score=0.2, class_weak_score={"chair": 0.95})
    assert not weak(min_score=0.2, class_weak_score={"cup": 0.95})
