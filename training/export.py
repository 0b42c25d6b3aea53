"""Export a trained detector to ONNX (fixed input 1 x 3 x H x W, RGB 0..255) with its JSON
card (classes, input size, stride, seed, data recipe, training stats)."""
from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import torch

from training.model import CenterNetLite


def export_onnx(model: CenterNetLite, path: Path, width: int, height: int, card: dict, opset: int = 18) -> Path:
    """Write ``path`` (.onnx) and ``path.with_suffix('.json')``; checks onnxruntime agrees with torch."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    model = model.eval()
    x = torch.rand(1, 3, height, width) * 255
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        onnx_program = torch.onnx.export(model, (x,), dynamo=True, opset_version=opset, input_names=["image"],
                                         output_names=["heat", "wh", "offset"], verbose=False)
        onnx_program.save(str(path), external_data=False)
    import onnxruntime as ort
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    got = sess.run(None, {"image": x.numpy()})
    with torch.no_grad():
        want = [t.numpy() for t in model(x)]
    # sizes and offsets must agree everywhere; the peak-masked heat map may differ where two
    # neighbouring cells tie to float precision (the 3x3 max-pool then keeps the other one)
    err = max(float(np.abs(g - w).max()) for g, w in zip(got[1:], want[1:]))
    heat_diff = np.abs(got[0] - want[0])
    flips = int((heat_diff > 1e-3).sum())
    if err > 1e-3 or flips > max(2, heat_diff.size // 10000):
        raise RuntimeError(f"ONNX export disagrees with torch (max abs difference {err:.2e} in sizes/offsets, "
                           f"{flips} heat-map cells)")
    card = {**card, "input_size": [width, height], "stride": model.stride,
            "onnx_max_abs_diff_vs_torch": max(err, float(np.where(heat_diff > 1e-3, 0, heat_diff).max())),
            "onnx_heat_peak_flips_vs_torch": flips}
    path.with_suffix(".json").write_text(json.dumps(card, indent=1))
    return path
