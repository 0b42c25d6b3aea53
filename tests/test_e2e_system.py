"""The whole system with real processes, both sites: a router, one robot agent per site
(``robot-agent sim``: simulator, kiss-icp localisation, MCAP store, queryable, command
executor), a perception worker with the trained detector, the NLU service and the client
(the library and the ``instruct`` console script).

Each agent drives the first part of its site's route (``DRIVE``; scene labels from the
simulator's ground truth, ``--truth-labels``, so the check is about the instruction path, not
the scene classifier). The instructions name objects that part of the route sees (measured
once with the simulator's id images); the expected object comes from the *site file* (class,
colour, region, nearest/farthest from the start pose), never from the models or the
perceived world, and every mode (B, OF, AP, OF+AP) must reach it. Then the failure paths:
robot absent, no matching object, perception timeout, no worker alive — each a clear error
within a bound, and the service keeps serving.
"""
from __future__ import annotations

import json
import os
import subprocess
import time

import numpy as np
import pytest

from experiments.launch import PY, ROOT, Launcher, agent_cmd, child_env, free_port, nlu_cmd, router_cmd, worker_cmd
from experiments.tables import expected_object
from nlu_server.client import InstructError, send_instruction
from shared.site import load_site, site_path
from shared.zenoh_config import open_session
from tests.service_checks import assert_no_worker_is_a_clear_error

pytestmark = pytest.mark.integration

MODEL = ROOT / "detectors" / "models" / "cnlu_detector.onnx"
DETECTOR = os.environ.get("CNLU_E2E_DETECTOR", "cnlu")  # e.g. cnlu:/path/to/another.onnx
ROBOTS = {"site1": "husky1", "site2": "husky2"}
DRIVE = {"site1": 72.0, "site2": 35.0}  # simulated seconds of each route (site1: hallway + laboratory; site2: lobby + office)
# (instruction, meaning) per site; meaning None: the site has no such object (a clear no_match)
CASES = {
    "site1": [("navigate to the nearest ball in the hallway", dict(cls="ball", region="hallway", relation="nearest")),
              ("go to the black chair in the laboratory", dict(cls="chair", color="black", region="laboratory")),
              ("go to the nearest chair", dict(cls="chair", relation="nearest")),
              ("go to the cup in the laboratory", None)],
    "site2": [("go to the nearest chair in the office", dict(cls="chair", region="office", relation="nearest")),
              ("go to the black chair in the office", dict(cls="chair", color="black", region="office")),
              ("navigate to the blue chair in the office", dict(cls="chair", color="blue", region="office")),
              ("go to the suitcase in the office", None)],
}
MATCH_M = 0.8  # a target is the true object when it is the nearest of its class and this close


@pytest.fixture(scope="module")
def system(tmp_path_factory):
    if DETECTOR == "cnlu" and not MODEL.exists():
        pytest.skip(f"the trained detector {MODEL.relative_to(ROOT)} is not installed")
    tmp = tmp_path_factory.mktemp("e2e-system")
    ep = f"tcp/127.0.0.1:{free_port()}"
    with Launcher() as L, open(tmp / "log.txt", "w") as log:
        L.log = log
        L.start("router", router_cmd(ep))
        agents = {site: L.start(f"agent-{site}", agent_cmd(ep, site, "--robot", robot, "--rate", "0", "--duration",
                                                            str(DRIVE[site]), "--truth-labels",
                                                            "--record", str(tmp / f"{site}.mcap")), ready_timeout=120)
                  for site, robot in ROBOTS.items()}
        # with a result cache: each frame's detections are computed once and reused by every mode
        # (the modes' correctness is what is checked here; `nlu-server bench tables` times them cold)
        L.start("worker", worker_cmd(ep, "w1", DETECTOR, 2, tmp / "cache.sqlite"), ready_timeout=120)
        L.start("nlu", nlu_cmd(ep, "nlu1"), ready_timeout=120)
        deadline = time.monotonic() + 240
        drives = {}
        while len(drives) < len(agents) and time.monotonic() < deadline:
            for site, a in agents.items():
                done = [ln for ln in list(a.output) if ln.startswith("DRIVE-DONE")]
                if done:
                    drives[site] = json.loads(done[-1].split(" ", 1)[1])
                assert a.alive(), "\n".join(list(a.output)[-20:])
            time.sleep(0.5)
        assert len(drives) == len(agents), f"drives not done within 240 s: {drives}"
        sites = {s: load_site(site_path(s)) for s in ROBOTS}
        with open_session(ep) as s:
            yield {"ep": ep, "session": s, "launcher": L, "sites": sites, "drives": drives}


def true_id(site, target) -> str | None:
    """The site object a grounded target is: its class's nearest object, within MATCH_M."""
    if target is None:
        return None
    same = [o for o in site.objects if o.cls == target.cls]
    d = [float(np.hypot(*(np.asarray(o.center[:2]) - np.asarray(target.center[:2])))) for o in same]
    return same[int(np.argmin(d))].id if d and min(d) < MATCH_M else None


def ask(system, site_name: str, text: str, mode: str = "of+ap", **kw):
    site = system["sites"][site_name]
    return send_instruction(system["session"], text, ROBOTS[site_name], mode, dry_run=kw.pop("dry_run", True),
                            robot_pose=list(site.start.as_tuple()), **{"timeout": 120, **kw})


def test_the_drives_stored_labelled_observations(system):
    for site, d in system["drives"].items():
        assert not d.get("error"), d
        assert d["stored"]["rgbd"] >= 20 and d["stored"]["scan"] == d["steps"], d


def test_failure_paths_are_clear_bounded_and_the_service_keeps_serving(system):
    s = system["session"]
    # perception timeout (first: the worker's cache holds nothing yet): B over site 1's ~80
    # stored frames (fetch, decode, detect each) cannot finish in 0.3 s
    t0 = time.monotonic()
    with pytest.raises(InstructError) as e:
        ask(system, "site1", "go to the nearest chair", "b", timeout=0.3)
    assert e.value.code == "perception_timeout", (e.value.code, str(e.value))
    assert time.monotonic() - t0 < 0.3 + 4.0
    t0 = time.monotonic()
    with pytest.raises(InstructError) as e:
        send_instruction(s, "go to the nearest chair", "nobody", timeout=10)
    assert e.value.code == "robot_absent" and "robots/nobody/alive" in str(e.value)
    assert time.monotonic() - t0 < 5
    r = ask(system, "site2", "go to the microwave in the lobby", "b")  # still serving
    assert not r.ok and r.command is None and "microwave" in r.no_match


@pytest.mark.parametrize("mode", ["b", "of", "ap", "of+ap"])
@pytest.mark.parametrize("site_name", ["site1", "site2"])
def test_every_mode_reaches_the_true_object(system, site_name, mode):
    site = system["sites"][site_name]
    for text, meaning in CASES[site_name]:
        r = ask(system, site_name, text, mode)
        assert r.mode == mode and r.robot == ROBOTS[site_name]
        if meaning is None:
            assert not r.ok and r.command is None and r.no_match, (text, r)
            continue
        want = expected_object(site, meaning, site.start)
        assert r.ok, (text, mode, r.no_match)
        assert true_id(site, r.command.target) == want, (text, mode, r.command.target, want)
        if meaning.get("region"):
            assert meaning["region"] in r.scenes, (text, r.scenes)
        assert f"detector({meaning['cls']})" in r.classifiers


def test_the_compact_model_is_smaller_and_fetches_less(system):
    for site_name, cases in CASES.items():
        text = cases[0][0]
        b = ask(system, site_name, text, "b")
        c = ask(system, site_name, text, "of+ap")
        assert c.world_model_size < b.world_model_size and c.frames < b.frames
        assert 0 < c.bytes_fetched < b.bytes_fetched
        assert c.command.target.cls == b.command.target.cls
        assert np.hypot(*np.subtract(c.command.target.center[:2], b.command.target.center[:2])) < 0.3


def test_instruct_cli_sends_the_command_and_follows_the_robot_to_the_target(system):
    """The client process: understood, sent, followed until the robot arrives (its current pose)."""
    site = system["sites"]["site1"]
    p = subprocess.run([PY, "-m", "nlu_server.instruct_cli", "--connect", system["ep"], "--robot", "husky1", "--json",
                        "--status-timeout", "60", "go to the black chair in the laboratory"],
                       cwd=ROOT, env=child_env(), capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stdout + p.stderr
    doc = json.loads(p.stdout.strip().splitlines()[-1])
    assert doc["ok"] and doc["status"]["state"] == "arrived", doc
    tgt = doc["command"]["target"]
    assert tgt["cls"] == "chair" and np.hypot(*np.subtract(tgt["center"][:2], site.object("s1_chair_32").center[:2])) < MATCH_M
    assert np.hypot(*np.subtract(doc["status"]["pose"][:2], tgt["center"][:2])) < 1.5  # stopped in front of it


def test_no_worker_alive_is_a_clear_error(system):
    """Runs last in this module: it stops the worker."""
    assert_no_worker_is_a_clear_error(system["launcher"], lambda text: ask(system, "site1", text),
                                      "go to the black chair in the laboratory")
