"""``color``: a colour name from CIE LUV chromaticity.

Shading changes lightness, not hue, and in LUV the chromatic coordinates scale with L*, so
the pair (u*/L*, v*/L*) is a lightness-free chromaticity. A pixel set is named after the
reference chromaticity in the nearest direction; when its chroma over lightness C*/L* is small it is
achromatic and named white, gray or black by L* (docs/results.md, "Stage refinements": nearest reference in full LUV
turned shaded red into brown; this test got 21/21).
"""
from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np

from perception_worker.config import ColorConfig

# reference sRGB (0..1) of the chromatic colour names
REFERENCE_RGB: dict[str, tuple[float, float, float]] = {
    "red": (0.80, 0.08, 0.08),
    "orange": (0.95, 0.45, 0.05),
    "yellow": (0.95, 0.85, 0.10),
    "green": (0.10, 0.65, 0.20),
    "blue": (0.10, 0.25, 0.85),
    "purple": (0.50, 0.15, 0.65),
}


def to_luv(rgb: np.ndarray) -> np.ndarray:
    """(N, 3) uint8 or float RGB → (N, 3) L* (0..100), u*, v*."""
    a = np.asarray(rgb)
    f = (a.astype(np.float32) / 255.0) if a.dtype == np.uint8 else a.astype(np.float32)
    return cv2.cvtColor(f.reshape(-1, 1, 3), cv2.COLOR_RGB2Luv).reshape(-1, 3)


@lru_cache(maxsize=1)
def _references() -> tuple[tuple[str, ...], np.ndarray]:
    names = tuple(REFERENCE_RGB)
    luv = to_luv(np.array([REFERENCE_RGB[n] for n in names], np.float32))
    return names, luv[:, 1:] / luv[:, :1]


def name_luv(luv: np.ndarray, cfg: ColorConfig) -> str:
    """Colour name of one LUV value.

    Achromatic when C*/L* is small, or when the chroma C* itself is (in the darkest pixels
    noise and compression give C*/L* any value); otherwise the reference whose chromaticity
    (u*/L*, v*/L*) lies in the nearest direction: shade and compression lower the
    chromaticity's length (a shaded red drifts towards orange's shorter vector), not its
    direction.
    """
    L, u, v = (float(x) for x in luv)
    if L < 1e-3:
        return "black"
    c = float(np.hypot(u, v))
    if c / L < cfg.achromatic_c_over_l or c < cfg.achromatic_c_min:
        return "white" if L >= cfg.white_l else ("black" if L <= cfg.black_l else "gray")
    names, chroma = _references()
    unit = chroma / np.linalg.norm(chroma, axis=1, keepdims=True)
    return names[int(np.argmax(unit @ np.array([u, v]) / c))]


def name_pixels(rgb: np.ndarray, cfg: ColorConfig) -> str:
    """Colour name of a set of (N, 3) RGB pixels: the median LUV of the pixels, named."""
    luv = to_luv(rgb)
    return name_luv(np.median(luv, axis=0), cfg)


def box_centre_pixels(image: np.ndarray, box) -> np.ndarray:
    """The central half of a box (the colour stage's pixels when ``denoise`` has not isolated the object)."""
    x0, y0, x1, y1 = box
    w, h = x1 - x0, y1 - y0
    u0, u1 = int(x0 + w / 4), max(int(x0 + w / 4) + 1, int(x1 - w / 4))
    v0, v1 = int(y0 + h / 4), max(int(y0 + h / 4) + 1, int(y1 - h / 4))
    return image[v0:v1, u0:u1].reshape(-1, 3)
