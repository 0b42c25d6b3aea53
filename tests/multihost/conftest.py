"""Multi-host tests: a SIGTERM to the test run (a CI job cancelled) is turned into
KeyboardInterrupt, so every topology fixture still tears its namespaces down (Ctrl-C, failures
and pytest-timeout already unwind through the fixtures)."""
import signal
import threading

import pytest


@pytest.fixture(scope="session", autouse=True)
def _sigterm_unwinds():
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum, frame):
        raise KeyboardInterrupt(f"signal {signum}")

    old = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)
