"""The load benchmark's CPU accounting (``benchmarks/bench_load.py``): the CPU seconds of a
deployment's processes and all their descendants (a worker's frame processes), read from /proc."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
from bench_load import cpu_seconds  # noqa: E402

BURN = """
import os, subprocess, sys, time
child = subprocess.Popen([sys.executable, "-c", "import time\\nt=time.process_time()\\nwhile time.process_time()-t<0.4: pass\\nprint('burnt', flush=True)\\ntime.sleep(30)"],
                         stdout=subprocess.PIPE, text=True)
child.stdout.readline()
print(child.pid, flush=True)
time.sleep(30)
"""


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
def test_cpu_seconds_counts_a_process_and_its_descendants():
    p = subprocess.Popen([sys.executable, "-c", BURN], stdout=subprocess.PIPE, text=True)
    grandchild = None
    try:
        grandchild = int(p.stdout.readline())
        alone = cpu_seconds([grandchild])
        tree = cpu_seconds([p.pid])
        assert 0.35 <= alone <= tree  # the grandchild's burn, and the tree holds it
        assert cpu_seconds([os.getpid()]) >= alone  # this test's process is an ancestor too
        assert cpu_seconds([2 ** 22 + 12345]) == 0.0  # no such process: nothing counted
    finally:
        if grandchild is not None:
            os.kill(grandchild, 9)
        p.kill()
        p.wait()
