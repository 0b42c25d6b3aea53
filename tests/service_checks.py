"""Checks that more than one end-to-end module runs against its own deployment."""
from __future__ import annotations

import time
from collections.abc import Callable

import pytest

from nlu_server.client import InstructError


def assert_no_worker_is_a_clear_error(launcher, send: Callable[[str], object], instruction: str) -> None:
    """Stop the deployment's worker: ``send(instruction)`` must fail fast with ``no_worker``, and
    the NLU service must still answer (an unparsable text is a ``parse_error``)."""
    launcher.stop("worker")
    time.sleep(0.5)
    t0 = time.monotonic()
    with pytest.raises(InstructError) as e:
        send(instruction)
    assert e.value.code == "no_worker" and "perception worker" in str(e.value)
    assert time.monotonic() - t0 < 5
    with pytest.raises(InstructError) as e:
        send("xyzzy plugh frobnicate")
    assert e.value.code == "parse_error"  # the service itself still answers
