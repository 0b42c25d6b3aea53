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
