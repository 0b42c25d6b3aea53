"""The ``yolo`` backend on a tiny YOLOv8-shaped ONNX model built inside the test (``onnx.helper``;
no torch needed): letterboxing, NMS, COCO-to-project class mapping, class subsets."""
import numpy as np
import pytest

onnx = pytest.importorskip("onnx")

from onnx import TensorProto, helper, numpy_helper  # noqa: E402

from shared.detection import Detector  # noqa: E402
from detectors import load_detector  # noqa: E402
from detectors.yolo import COCO_NAMES, COCO_TO_CNLU  # noqa: E402

NC = len(COCO_NAMES)


def tiny_yolo(candidates: np.ndarray, path, input_name: str = "images", metadata: dict | None = None):
    """A graph ``images [1, 3, 640, 640] -> output0 [1, 4 + nc, N]`` that outputs the fixed candidates
    (cx, cy, w, h in input pixels, then class scores) times ``mean(image) * 0 + 1``, so it really reads
    its input."""
    out = candidates.astype(np.float32)[None]
    nodes = [helper.make_node("ReduceMean", [input_name], ["m"], keepdims=0),
             helper.make_node("Mul", ["m", "zero"], ["m0"]),
             helper.make_node("Add", ["m0", "one"], ["gain"]),
             helper.make_node("Mul", ["cands", "gain"], ["output0"])]
    inits = [numpy_helper.from_array(out, "cands"), numpy_helper.from_array(np.zeros(1, np.float32), "zero"),
             numpy_helper.from_array(np.ones(1, np.float32), "one")]
    graph = helper.make_graph(nodes, "tiny_yolov8",
                              [helper.make_tensor_value_info(input_name, TensorProto.FLOAT, [1, 3, 640, 640])],
                              [helper.make_tensor_value_info("output0", TensorProto.FLOAT, list(out.shape))], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    for k, v in (metadata or {}).items():
        model.metadata_props.add(key=k, value=v)
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def candidate(cx, cy, w, h, cls, score):
    c = np.zeros(4 + NC, np.float32)
    c[:4] = cx, cy, w, h
    c[4 + COCO_NAMES.index(cls)] = score
    c[4 + COCO_NAMES.index("person")] = min(score, 0.1)  # a weaker second class
    return c


@pytest.fixture(scope="module")
def yolo_path(tmp_path_factory):
    cands = np.stack([
        candidate(100, 300, 40, 60, "cup", 0.9),           # kept
        candidate(104, 302, 40, 60, "cup", 0.8),           # overlaps the first cup: suppressed by NMS
        candidate(400, 320, 100, 80, "sports ball", 0.7),  # kept as "ball"
        candidate(500, 200, 80, 200, "person", 0.95),      # COCO class without a counterpart: dropped
        candidate(300, 400, 50, 50, "tv", 0.1),            # under the score threshold
        candidate(300, 250, 60, 40, "tv", 0.6),            # kept as "monitor"
        candidate(104, 302, 40, 60, "laptop", 0.5),        # same place as the cup, other class: kept
    ], axis=1)
    return tiny_yolo(cands, tmp_path_factory.mktemp("yolo") / "tiny_yolov8.onnx")


def test_yolo_decoding_letterbox_nms_and_class_mapping(yolo_path):
    det = load_detector("yolo", yolo_path)
    assert isinstance(det, Detector)
    assert set(det.classes) == set(COCO_TO_CNLU.values())
    image = np.zeros((480, 640, 3), np.uint8)  # letterboxed into 640x640 with 80 px bands above and below
    got = sorted(det.detect(image), key=lambda d: -d.score)
    assert [d.cls for d in got] == ["cup", "ball", "monitor", "laptop"]
    cup = got[0]
    np.testing.assert_allclose(cup.box, (80, 270 - 80, 120, 330 - 80), atol=1e-3)
    assert cup.score == pytest.approx(0.9)
    np.testing.assert_allclose(got[1].box, (350, 280 - 80, 450, 360 - 80), atol=1e-3)


def test_yolo_class_subset_and_scaled_images(yolo_path):
    det = load_detector("yolo", yolo_path)
    only = det.detect(np.zeros((480, 640, 3), np.uint8), classes=["monitor"])
    assert [d.cls for d in only] == ["monitor"]
    small = det.detect(np.zeros((240, 320, 3), np.uint8), classes=["cup"])  # scale 2 into the input
    assert len(small) == 1
    np.testing.assert_allclose(small[0].box, (40, 95, 60, 125), atol=1e-3)


def test_unknown_backend_and_missing_yolo_path_are_clear_errors():
    with pytest.raises(ValueError, match="unknown detector kind"):
        load_detector("resnet")
    with pytest.raises(ValueError, match="needs the path"):
        load_detector("yolo")


def test_class_names_from_the_exports_metadata(tmp_path):
    names = {i: n for i, n in enumerate(COCO_NAMES)}
    names[41] = "mug"  # a renamed class: no project counterpart any more
    cands = np.stack([candidate(100, 300, 40, 60, "cup", 0.9), candidate(300, 250, 60, 40, "tv", 0.6)], axis=1)
    path = tiny_yolo(cands, tmp_path / "named.onnx", metadata={"names": repr(names)})
    det = load_detector("yolo", path)
    assert "cup" not in det.classes
    assert [d.cls for d in det.detect(np.zeros((640, 640, 3), np.uint8))] == ["monitor"]
    with pytest.raises(ValueError, match="class scores"):
        load_detector("yolo", path, names=["a", "b"]).detect(np.zeros((640, 640, 3), np.uint8))
