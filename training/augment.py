"""Training-time augmentation (numpy/OpenCV): scale jitter, random crop, horizontal flip,
colour jitter, sensor noise and blur. Boxes follow the geometry; a box that the crop cuts
to under ``min_visible`` of its area is dropped."""
from __future__ import annotations

import cv2
import numpy as np
from pydantic import BaseModel


class AugmentConfig(BaseModel):
    crop_w: int = 256
    crop_h: int = 192
    scale_min: float = 0.7
    scale_max: float = 1.4
    flip: float = 0.5
    brightness: float = 0.3
    contrast: float = 0.3
    saturation: float = 0.4
    channel_gain: float = 0.1
    noise_max: float = 6.0
    blur: float = 0.2
    min_visible: float = 0.4


def augment(image: np.ndarray, boxes: np.ndarray, labels: np.ndarray, rng: np.random.Generator,
            cfg: AugmentConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One random view of a training sample: (image crop_h x crop_w x 3 uint8, boxes, labels)."""
    s = float(np.exp(rng.uniform(np.log(cfg.scale_min), np.log(cfg.scale_max))))
    h, w = image.shape[:2]
    sw, sh = max(1, round(w * s)), max(1, round(h * s))
    img = cv2.resize(image, (sw, sh), interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
    b = boxes.astype(np.float32) * np.array([sw / w, sh / h, sw / w, sh / h], np.float32)
    # random crop (or pad) to the training size
    canvas = np.full((cfg.crop_h, cfg.crop_w, 3), rng.integers(60, 180), np.uint8)
    ox = int(rng.integers(0, sw - cfg.crop_w + 1)) if sw >= cfg.crop_w else -int(rng.integers(0, cfg.crop_w - sw + 1))
    oy = int(rng.integers(0, sh - cfg.crop_h + 1)) if sh >= cfg.crop_h else -int(rng.integers(0, cfg.crop_h - sh + 1))
    sx0, sy0 = max(ox, 0), max(oy, 0)
    sx1, sy1 = min(ox + cfg.crop_w, sw), min(oy + cfg.crop_h, sh)
    canvas[sy0 - oy:sy1 - oy, sx0 - ox:sx1 - ox] = img[sy0:sy1, sx0:sx1]
    b = b - np.array([ox, oy, ox, oy], np.float32)
    if len(b):
        area = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
        c = b.copy()
        c[:, [0, 2]] = c[:, [0, 2]].clip(0, cfg.crop_w)
        c[:, [1, 3]] = c[:, [1, 3]].clip(0, cfg.crop_h)
        vis = (c[:, 2] - c[:, 0]) * (c[:, 3] - c[:, 1])
        keep = (vis >= cfg.min_visible * np.maximum(area, 1e-6)) & (c[:, 2] - c[:, 0] >= 2) & (c[:, 3] - c[:, 1] >= 2)
        b, labels = c[keep], labels[keep]
    if rng.random() < cfg.flip:
        canvas = canvas[:, ::-1]
        b = np.stack([cfg.crop_w - b[:, 2], b[:, 1], cfg.crop_w - b[:, 0], b[:, 3]], axis=1) if len(b) else b
    return colour_jitter(np.ascontiguousarray(canvas), rng, cfg), b.reshape(-1, 4), labels


def colour_jitter(img: np.ndarray, rng: np.random.Generator, cfg: AugmentConfig) -> np.ndarray:
    x = img.astype(np.float32)
    grey = x.mean(axis=2, keepdims=True)
    x = grey + (x - grey) * rng.uniform(1 - cfg.saturation, 1 + cfg.saturation)
    x = x * rng.uniform(1 - cfg.channel_gain, 1 + cfg.channel_gain, size=3).astype(np.float32)
    mean = x.mean()
    x = (x - mean) * rng.uniform(1 - cfg.contrast, 1 + cfg.contrast) + mean
    x = x * rng.uniform(1 - cfg.brightness, 1 + cfg.brightness)
    if rng.random() < cfg.blur:
        x = cv2.GaussianBlur(x, (0, 0), rng.uniform(0.5, 1.2))
    sigma = rng.uniform(0, cfg.noise_max)
    if sigma > 0.5:
        x = x + rng.normal(0, sigma, x.shape).astype(np.float32)
    return x.clip(0, 255).astype(np.uint8)
