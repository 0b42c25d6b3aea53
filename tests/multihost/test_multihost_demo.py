"""The demo across hosts (``cnlu-netns demo``): robot router + robot side on ``robot``, base
router on ``base``, perception worker + NLU service on ``compute``, ``instruct`` on ``client``.
Skipped unless root with ``ip netns``.

The robot side here is the stand-in store serving the simulator's recording of site 1's route
(rendered once, cached under ``data/bench/``, shared with ``nlu-server bench tables``) with the
oracle detector: a check of the deployment — every hop across the namespaces, observation
filtering over the uplink — not of perception (``cnlu-netns demo`` also compares with B; the
test leaves that out to stay short). The
robot agent itself crosses the hosts in ``test_multihost_faults.py`` (killed while recording).
"""
import json
import os
import subprocess
import sys

import pytest

from deploy.netns import netns_available

_why = netns_available()
pytestmark = [pytest.mark.multihost, pytest.mark.skipif(_why is not None, reason=_why or "")]
PY = sys.executable


def _mine(tag: str) -> list[str]:
    return [n for n in subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout.split()
            if n.startswith(f"cnlu-{tag}-")]


@pytest.mark.timeout(400)  # the first run on a machine renders the route (about 2 min on 2 cores)
def test_demo_across_hosts_grounds_instructions_and_cleans_up():
    tag = f"d{os.getpid() % 100000}"
    try:
        r = subprocess.run([PY, "-m", "deploy.netns", "demo", "--stand-in", "--instructions", "1", "--no-compare-b", "--tag", tag, "--json"],
                           capture_output=True, text=True, timeout=380)
    finally:
        leftover = _mine(tag)
        if leftover:
            subprocess.run([PY, "-m", "deploy.netns", "down", "--tag", tag], capture_output=True, timeout=30)
    assert leftover == [], "the demo left namespaces behind"
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    report = json.loads(next(ln for ln in reversed(r.stdout.splitlines()) if ln.startswith("{")))
    assert report["robot_side"] == "stand-in store" and report["problems"] == []
    rows = report["rows"]
    assert [row["text"] for row in rows] == ["go to the farthest cup in the kitchen"]
    stored = report["robot_rgbd_frames"]
    for row in rows:
        c = row["of+ap"]
        assert c["ok"] and c["target"]["cls"] in row["expected"]["classes"] and c["target"]["scene"] in row["expected"]["scenes"]
        # the scene filter acts on the robot side: only the kitchen's frames cross the uplink
        assert 0 < c["frames"] < stored, (c["frames"], stored)
    print("demo across hosts:", "; ".join(f"{row['text']!r} -> {row['of+ap']['target']['id']} "
                                         f"({row['of+ap']['frames']} of {stored} frames)" for row in rows))
