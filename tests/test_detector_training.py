"""The detector's training code: targets, loss, a few optimiser steps and ONNX export."""
import numpy as np
import pytest

torch = pytest.importorskip("torch")

from training.augment import AugmentConfig, augment  # noqa: E402
from training.dataset import Sample  # noqa: E402
from training.model import CenterNetLite  # noqa: E402
from training.targets import build_targets  # noqa: E402
from training.train import TrainConfig, make_batch  # noqa: E402
from training.loss import detection_loss  # noqa: E402
from detectors.cnlu import decode_centernet  # noqa: E402


def synthetic_samples(n: int, rng: np.random.Generator) -> list[Sample]:
    """Grey images with one or two bright squares (class 0) and disks-as-squares (class 1)."""
    out = []
    for _ in range(n):
        img = np.full((96, 128, 3), 90, np.uint8)
        boxes, labels = [], []
        for cls in range(rng.integers(1, 3)):
            s = int(rng.integers(12, 28))
            x, y = int(rng.integers(0, 128 - s)), int(rng.integers(0, 96 - s))
            img[y:y + s, x:x + s] = (230, 40, 40) if cls == 0 else (40, 40, 230)
            boxes.append((x, y, x + s, y + s))
            labels.append(cls)
        out.append(Sample(img, np.asarray(boxes, np.float32), np.asarray(labels, np.int64)))
    return out


def test_targets_put_a_peak_and_the_size_at_the_box_centre():
    t = build_targets(np.array([[40.0, 20.0, 60.0, 36.0]]), np.array([2]), 3, 16, 24)
    iy, ix = np.unravel_index(np.argmax(t["heat"][2]), (16, 24))
    assert t["heat"][2, iy, ix] == 1.0 and t["heat"][[0, 1]].max() == 0.0
    assert (iy, ix) == (7, 12)  # centre (50, 28) / stride 4 = (12.5, 7)
    assert t["ind"][0] == iy * 24 + ix and t["mask"].sum() == 1
    np.testing.assert_allclose(t["wh"][0], [5.0, 4.0])
    np.testing.assert_allclose(t["off"][0], [0.5, 0.0])


def test_decoding_inverts_the_targets():
    boxes = np.array([[40.0, 20.0, 60.0, 36.0], [4.0, 8.0, 20.0, 40.0]])
    t = build_targets(boxes, np.array([0, 1]), 2, 16, 24)
    heat = np.where(t["heat"] == 1.0, 0.9, 0.0).astype(np.float32)
    wh = np.zeros((2, 16, 24), np.float32)
    off = np.zeros((2, 16, 24), np.float32)
    for k in range(2):
        y, x = divmod(int(t["ind"][k]), 24)
        wh[:, y, x], off[:, y, x] = t["wh"][k], t["off"][k]
    got, scores, labels = decode_centernet(heat, wh, off, 4, 0.5)
    order = np.argsort(labels)
    np.testing.assert_allclose(got[order], boxes, atol=1e-4)


def test_augment_keeps_boxes_on_the_objects():
    rng = np.random.default_rng(3)
    s = synthetic_samples(1, rng)[0]
    cfg = AugmentConfig(crop_w=96, crop_h=64, brightness=0, contrast=0, saturation=0, channel_gain=0, noise_max=0,
                        blur=0)
    for _ in range(20):
        img, boxes, labels = augment(s.image, s.boxes, s.labels, rng, cfg)
        assert img.shape == (64, 96, 3)
        for (x0, y0, x1, y1), lab in zip(boxes, labels):
            patch = img[int(y0) + 1:int(y1) - 1, int(x0) + 1:int(x1) - 1].reshape(-1, 3).astype(int)
            if len(patch):
                colour = (230, 40, 40) if lab == 0 else (40, 40, 230)
                assert np.abs(patch.mean(0) - colour).max() < 40


def test_a_few_training_steps_reduce_the_loss_and_export_matches_torch(tmp_path):
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    samples = synthetic_samples(16, rng)
    cfg = TrainConfig(batch=8, width=(8, 16, 16, 16), neck=16, blocks=(0, 1, 1, 1),
                      augment=AugmentConfig(crop_w=96, crop_h=64))
    model = CenterNetLite(2, cfg.width, cfg.neck, cfg.blocks)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-2)
    fixed = make_batch(samples, np.arange(8), np.random.default_rng(1), cfg, 2)
    with torch.no_grad():
        before = float(detection_loss(model.eval().forward_train(fixed[0]), fixed[1])[0])
    for _ in range(30):
        model.train()
        x, t = make_batch(samples, rng.integers(0, 16, 8), rng, cfg, 2)
        loss, _ = detection_loss(model.forward_train(x), t)
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        after = float(detection_loss(model.eval().forward_train(fixed[0]), fixed[1])[0])
    assert after < 0.7 * before

    from training.export import export_onnx
    from detectors import load_detector
    path = export_onnx(model, tmp_path / "tiny.onnx", 128, 96, {"classes": ["red", "blue"], "seed": 0})
    det = load_detector("cnlu", path, score_threshold=0.01)
    assert det.classes == ("red", "blue")
    img = samples[0].image
    with torch.no_grad():
        heat = model(torch.from_numpy(img).permute(2, 0, 1)[None].float())[0][0].numpy()
    np.testing.assert_allclose(det.raw(img)[0], heat, atol=1e-4)
    dets = det.detect(img)
    assert all(d.cls in ("red", "blue") and 0 <= d.box[0] <= d.box[2] <= 128 for d in dets)
    blue_only = det.detect(img, classes=["blue"])
    assert {d.cls for d in blue_only} <= {"blue"}
    assert {d for d in dets if d.cls == "blue"} <= set(blue_only)
