"""ONNX Runtime sessions for the detector backends (CPU, a bounded number of threads)."""
from __future__ import annotations

from pathlib import Path

import onnxruntime as ort


def onnx_session(path: str | Path, threads: int = 1) -> ort.InferenceSession:
    """A CPU inference session using ``threads`` intra-op threads and no spinning workers."""
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    opts.log_severity_level = 3
    return ort.InferenceSession(str(path), sess_options=opts, providers=["CPUExecutionProvider"])


class ModelLayoutError(ValueError):
    """An ONNX file that cannot be opened, or whose inputs/outputs are not the backend's layout."""


def open_model(path: str | Path, threads: int, backend: str, layout: str) -> ort.InferenceSession:
    """:func:`onnx_session` for ``backend``; a missing or unreadable file is a :class:`ModelLayoutError`
    naming the file and the ``layout`` the backend expects."""
    p = Path(path)
    if not p.is_file():
        raise ModelLayoutError(f"{backend} model {p} does not exist")
    try:
        return onnx_session(p, threads)
    except Exception as e:  # noqa: BLE001 -- onnxruntime raises its own types (not ONNX, truncated, unknown op)
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise ModelLayoutError(f"{backend} model {p}: not a loadable ONNX file ({first[:200]}); "
                               f"expected {layout}") from None
