"""Export a trained detector to ONNX (fixed input 1 x 3 x H x W, RGB 0..255) with its JSON
card (classes, input size, stride, seed, data recipe, training stats)."""
from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import torch

from perception_worker.training.model import CenterNetLite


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
    err = max(float(np.abs(g - w).max()) for g, w in zip(got, want))
    if err > 1e-3:
        raise RuntimeError(f"ONNX export disagrees with torch (max abs difference {err:.2e})")
    card = {**card, "input_size": [width, height], "stride": model.stride, "onnx_max_abs_diff_vs_torch": err}
    path.with_suffix(".json").write_text(json.dumps(card, indent=1))
    return path
