"""Training targets of the CenterNet-style detector (numpy, built per sample in the loader).

Each box becomes an elliptical Gaussian bump on its class's heat map at stride 4, centred
on the cell holding the box centre, plus the box size in cells and the centre's sub-cell
offset at that cell.
"""
from __future__ import annotations

import numpy as np

MAX_OBJECTS = 64


def gaussian_sigma(w_cells: float, h_cells: float) -> tuple[float, float]:
    """Spread of an object's bump: a fixed share of its size, never under half a cell."""
    return max(0.5, 0.12 * w_cells), max(0.5, 0.12 * h_cells)


def build_targets(boxes: np.ndarray, labels: np.ndarray, num_classes: int, out_h: int, out_w: int,
                  stride: int = 4) -> dict[str, np.ndarray]:
    """Boxes (N, 4) x0,y0,x1,y1 in input pixels and class indices (N,) → target arrays."""
    heat = np.zeros((num_classes, out_h, out_w), np.float32)
    ind = np.zeros(MAX_OBJECTS, np.int64)
    wh = np.zeros((MAX_OBJECTS, 2), np.float32)
    off = np.zeros((MAX_OBJECTS, 2), np.float32)
    mask = np.zeros(MAX_OBJECTS, np.float32)
    ys, xs = np.arange(out_h, dtype=np.float32)[:, None], np.arange(out_w, dtype=np.float32)[None, :]
    order = np.argsort(-(boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1]))  # small ones last
    k = 0
    for i in order[:MAX_OBJECTS]:
        x0, y0, x1, y1 = boxes[i] / stride
        bw, bh = x1 - x0, y1 - y0
        if bw <= 0 or bh <= 0:
            continue
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        ix, iy = min(int(cx), out_w - 1), min(int(cy), out_h - 1)
        sx, sy = gaussian_sigma(bw, bh)
        rx, ry = int(3 * sx) + 1, int(3 * sy) + 1
        ya, yb, xa, xb = max(0, iy - ry), min(out_h, iy + ry + 1), max(0, ix - rx), min(out_w, ix + rx + 1)
        g = np.exp(-((xs[:, xa:xb] - ix) ** 2 / (2 * sx * sx) + (ys[ya:yb] - iy) ** 2 / (2 * sy * sy)))
        np.maximum(heat[labels[i], ya:yb, xa:xb], g, out=heat[labels[i], ya:yb, xa:xb])
        heat[labels[i], iy, ix] = 1.0
        ind[k] = iy * out_w + ix
        wh[k] = bw, bh
        off[k] = cx - ix, cy - iy
        mask[k] = 1.0
        k += 1
    return {"heat": heat, "ind": ind, "wh": wh, "off": off, "mask": mask}
