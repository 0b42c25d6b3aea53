"""The depth image decoded only in the rows a detection reads (``Frame.depth_rows``).

Bit for bit the values of the whole decode in every asked row, on the recorded routes' frames;
the pipeline's results on them are the same as with the whole image decoded (B's every classifier
and single-class requests); a PNG with filters the partial reader does not undo is decoded whole."""
import struct
import zlib

import cv2
import numpy as np
import pytest

from experiments.route import record
from perception_worker.frame import Frame
from perception_worker.plan import parse_classifiers
from perception_worker.runner import make_pipeline
from shared.messages import RGBD, decode, encode
from shared.vocabulary import ALL_CLASSIFIERS

EVERY = 40


@pytest.fixture(scope="module")
def payloads():
    return {site: record(site, EVERY)[0] for site in ("site1", "site2")}


def test_asked_rows_equal_the_whole_decode(payloads):
    rng = np.random.default_rng(0)
    for p in payloads["site1"][::3]:
        whole = Frame.from_payload(p).depth
        frame = Frame.from_payload(p)
        for _ in range(3):
            v0 = int(rng.integers(0, whole.shape[0]))
            v1 = int(rng.integers(v0 + 1, whole.shape[0] + 1))
            got = frame.depth_rows(v0, v1)
            assert got.dtype == whole.dtype and np.array_equal(got[v0:v1], whole[v0:v1])
        assert "depth" not in frame.__dict__  # never decoded whole
        assert np.array_equal(frame.depth_rows(-5, 10_000), whole)  # every row: the whole image


def test_the_pipeline_gives_the_same_results_as_with_the_whole_image(payloads, monkeypatch):
    pipe = make_pipeline("cnlu", None, None)
    plans = [parse_classifiers(ALL_CLASSIFIERS),
             parse_classifiers(["detector(ball)", "detector(fire_extinguisher)", "denoise", "bbox", "pose"]),
             parse_classifiers(["detector(cone)", "color", "denoise", "bbox", "pose"])]

    def results(frames_from):
        out = []
        for site, ps in payloads.items():
            for p in ps[::2]:  # every 80th 10 Hz step of both routes
                for plan in plans:
                    out.append(pipe.process(frames_from(p), plan).to_dict())
        for r in out:
            r.pop("timings")
        return out

    partial = results(Frame.from_payload)
    monkeypatch.setattr(Frame, "depth_rows", lambda self, v0, v1: self.depth)
    whole = results(Frame.from_payload)
    assert sum(len(r["objects"]) for r in whole) > 50
    assert partial == whole


def _png_with_up_filter(depth_mm: np.ndarray) -> bytes:
    """A 16-bit grey PNG whose rows use filter 2 (Up) — not what OpenCV writes."""
    h, w = depth_mm.shape
    be = depth_mm.astype(">u2").view(np.uint8).reshape(h, 2 * w)
    up = np.vstack([be[:1], be[1:] - be[:-1]])  # modulo 256 on uint8
    raw = b"".join(b"\x02" + up[i].tobytes() for i in range(h))

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    head = struct.pack(">IIBBBBB", w, h, 16, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", head) + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b"")


def test_a_png_with_other_filters_is_decoded_whole(payloads):
    msg = decode(payloads["site1"][0], RGBD)
    mm = cv2.imdecode(np.frombuffer(msg.depth_png, np.uint8), cv2.IMREAD_UNCHANGED)
    png = _png_with_up_filter(mm)
    assert np.array_equal(cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED), mm)
    frame = Frame.from_payload(encode(msg.model_copy(update={"depth_png": png})))
    got = frame.depth_rows(100, 200)
    assert "depth" in frame.__dict__ and np.array_equal(got, Frame.from_payload(payloads["site1"][0]).depth)
