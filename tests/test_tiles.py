"""Small objects (issue 28): the detector again on overlapping tiles, each resized to its input
(``perception_worker/stages/tiles.py``, ``PipelineConfig.tiles``) — with a detector that, like a
real one, finds nothing smaller than a few pixels of its own input."""
from __future__ import annotations

import cv2
import numpy as np

from detectors.boxes import letterbox
from perception_worker.plan import Plan
from perception_worker.stages.detect import detect
from perception_worker.stages.tiles import tile_windows, tiled_detect
from shared.detection import Detection


class SmallBlind:
    """Finds white squares ('cup') at least 8 px wide in its 160x160 input."""

    classes = ("cup",)
    width = height = 160

    def detect(self, image, classes=None):
        net, lb = letterbox(image, self.width, self.height, fill=0)
        mask = (net.min(axis=2) > 200).astype(np.uint8)
        n, _, stats, _ = cv2.connectedComponentsWithStats(mask)
        out = []
        for x, y, w, h, _area in stats[1:n]:
            if min(w, h) >= 8:
                b = lb.to_image(np.array([[x, y, x + w, y + h]], float))[0]
                out.append(Detection("cup", 0.9, tuple(float(v) for v in b)))
        return out


def _image(*squares):
    img = np.zeros((480, 640, 3), np.uint8)
    for x, y, s in squares:
        img[y:y + s, x:x + s] = 255
    return img


def test_tiles_cover_the_image_with_overlap():
    wins = tile_windows(640, 480, 2, 0.2)
    assert len(wins) == 4 and wins[0][:2] == (0, 0) and wins[-1][2:] == (640, 480)
    assert wins[0][2] > wins[1][0]  # neighbours overlap


def test_a_small_object_is_found_on_a_tile_and_placed_in_the_frame():
    det, img = SmallBlind(), _image((100, 300, 24), (400, 100, 80))
    whole = detect(det, img, ["cup"], 0.3)
    assert len(whole) == 1  # the 24 px square is 6 px in the network's input: missed
    got = tiled_detect(det, img, whole, ["cup"], 0.3, 1.0, None, n=2)
    assert len(got) == 2  # the big one once (duplicates from the tiles suppressed), the small one found
    small = min(got, key=lambda d: d.box[2] - d.box[0])
    np.testing.assert_allclose(small.box, (100, 300, 124, 324), atol=2)
    assert tiled_detect(det, img, whole, [], 0.3, 1.0, None, n=2) == whole  # classes not asked: not tiled


def test_a_box_a_tiles_inner_edge_cuts_is_left_to_the_tile_that_holds_it_whole():
    det = SmallBlind()
    img = _image((330, 200, 24))  # across the left tiles' right edge (x = 356)
    got = tiled_detect(det, img, [], ["cup"], 0.3, 1.0, None, n=2)
    assert len(got) == 1
    np.testing.assert_allclose(got[0].box, (330, 200, 354, 224), atol=2)


def test_a_class_detected_on_tiles_is_fetched_by_place_not_by_the_robots_class_labels():
    """The robot labels a frame with the classes one whole-frame pass of its detector finds; a small
    cup that only the tiles find is not among them, so OF+AP would never be given the frames showing
    it. A worker tiling one of P*'s classes fetches by place only (``PerceptionWorker.filter_classes``)."""
    from types import SimpleNamespace

    from perception_worker.config import PipelineConfig
    from perception_worker.service import PerceptionWorker

    def by_class(cfg, asked=("cup",)):
        worker = SimpleNamespace(s=SimpleNamespace(class_filter=True, pipeline=cfg), classes=("cup", "chair", "ball"),
                                 _indexes_classes=lambda robot: True)
        req = SimpleNamespace(scenes=["kitchen"], classifiers=[f"detector({c})" for c in asked], robot="husky1")
        return PerceptionWorker.filter_classes(worker, req, SimpleNamespace(classes=asked))

    assert by_class(PipelineConfig()) == ["cup"]
    assert by_class(PipelineConfig(tiles=2, tile_classes=["cup", "ball"])) is None
    assert by_class(PipelineConfig(tiles=2)) is None  # every asked class tiled
    assert by_class(PipelineConfig(tiles=2, tile_classes=["ball"])) == ["cup"]  # cups not tiled: labels vouch
    assert by_class(PipelineConfig(tiles=2, tile_classes=["ball"]), ("chair", "cup")) == ["chair", "cup"]


def test_tiles_are_cut_from_the_cameras_full_resolution_image():
    """A detector with a 320x240 input gets 640x480 frames decoded at half size; its tiles come from the
    full-resolution image (``tile_full_resolution``: the pixels the half-size decode averaged away),
    or, when off, from the half-size image (only enlarged). Either way the boxes are camera pixels."""
    from perception_worker.config import PipelineConfig
    from perception_worker.frame import Frame, encode_rgbd
    from perception_worker.observation import FrameResult
    from perception_worker.pipeline import Pipeline
    from shared.camera import Intrinsics
    from shared.geometry import Pose2D
    from shared.messages import encode

    class TileCentres:
        """Nothing on the whole frame (its first look); a 10 px cup in the middle of every tile."""

        width, height = 320, 240

        def __init__(self):
            self.shapes = []

        def detect(self, image, classes=None):
            self.shapes.append(image.shape[:2])
            if len(self.shapes) == 1:
                return []
            h, w = image.shape[:2]
            return [Detection("cup", 0.9, (w / 2 - 5, h / 2 - 5, w / 2 + 5, h / 2 + 5))]

    rgb = np.full((480, 640, 3), 90, np.uint8)
    msg = encode_rgbd("husky1", 1, "kitchen", Pose2D(0, 0, 0), rgb, np.full((480, 640), 2.0, np.float32),
                      Intrinsics(640, 480, 525.0, 525.0, 320.0, 240.0), np.eye(4))
    centres = [((x0 + x1) / 2, (y0 + y1) / 2) for x0, y0, x1, y1 in tile_windows(640, 480, 2, 0.2)]
    for full, tile_shape in ((True, (267, 356)), (False, (134, 178))):
        det = TileCentres()
        pipe = Pipeline(det, PipelineConfig(tiles=2, tile_full_resolution=full))
        frame = Frame.from_payload(encode(msg))
        found = pipe._detections(frame, Plan(("cup",)), FrameResult(frame.seq, frame.scene, frame.pose.as_tuple()))["cup"]
        assert det.shapes[0] == (240, 320)  # the whole frame at the detector's size
        assert all(abs(s[0] - tile_shape[0]) <= 1 and abs(s[1] - tile_shape[1]) <= 1 for s in det.shapes[1:])
        got = sorted(((d.box[0] + d.box[2]) / 2, (d.box[1] + d.box[3]) / 2) for d in found)
        np.testing.assert_allclose(got, sorted(centres), atol=2.5)  # camera pixels in both cases
