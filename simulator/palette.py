"""Reference albedo (linear-ish RGB in [0, 1]) of each colour name in
:data:`shared.vocabulary.COLORS`, and per-instance jitter around it."""
from __future__ import annotations

import numpy as np

from shared.vocabulary import COLORS

COLOR_RGB: dict[str, tuple[float, float, float]] = {
    "red": (0.80, 0.08, 0.07),
    "orange": (0.95, 0.42, 0.05),
    "yellow": (0.92, 0.82, 0.10),
    "green": (0.12, 0.62, 0.18),
    "blue": (0.08, 0.22, 0.80),
    "purple": (0.48, 0.14, 0.66),
    "white": (0.90, 0.90, 0.88),
    "gray": (0.45, 0.46, 0.47),
    "black": (0.07, 0.07, 0.08),
}
assert set(COLOR_RGB) == set(COLORS), "every colour name needs a reference albedo"


def instance_rgb(name: str, rng: np.random.Generator | None = None, jitter: float = 0.06) -> np.ndarray:
    """The albedo of one instance of colour ``name``: the reference, jittered per channel
    (and in brightness) when ``rng`` is given, kept in [0, 1]."""
    c = np.asarray(COLOR_RGB[name], np.float32)
    if rng is None:
        return c
    c = c * rng.uniform(1 - 2 * jitter, 1 + jitter) + rng.normal(0, jitter / 2, 3)
    return np.clip(c, 0.02, 0.98).astype(np.float32)
