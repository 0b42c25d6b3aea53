"""Perception worker against the real robot agent, all as separate processes over a real
local Zenoh router: ``robot-agent sim`` drives a short stretch of site 1 (hallway, then
laboratory) and serves its observation store (``robots/<robot>/obs/**``); a
``perception-worker serve`` with the trained detector builds world models from it.

- a build for one label fetches exactly that label's RGB-D frames (frame count and bytes
  equal a direct get of ``robots/<robot>/obs/<label>/rgbd/**``);
- a build with ``detector(<cls>)`` returns only objects of that class;
- the baseline B holds what OF+AP finds for the asked class and label;
- a worker killed in the middle of a request leaves the requester with a clear error in time.

The detector is the shipped model (``detectors/models/cnlu_detector.onnx``), or the
one named by ``CNLU_TEST_DETECTOR`` (a ``--detector`` spec); without one the module is skipped.
"""
from __future__ import annotations

import json
import os
import signal
import threading
import time
from collections import Counter

import numpy as np
import pytest

from experiments.launch import PY, Launcher, free_port, router_cmd, worker_cmd
from perception_worker.coordinator import PerceptionError, request_world_model
from perception_worker.modes import request_for
from robot_agent.service import fetch
from shared.messages import RGBD, decode
from shared.vocabulary import OBJECT_CLASSES
from shared.zenoh_config import open_session

pytestmark = [pytest.mark.integration, pytest.mark.timeout(280)]

ROBOT = "husky1"
DRIVE = ["--site", "site1", "--rate", "4", "--truth-labels", "--keyframe-distance", "0.4", "--duration", "60",
         "--robot", ROBOT]


def _detector_spec() -> str:
    spec = os.environ.get("CNLU_TEST_DETECTOR")
    if spec:
        return spec
    from detectors.cnlu import DEFAULT_MODEL
    if not DEFAULT_MODEL.exists() or not DEFAULT_MODEL.with_suffix(".json").exists():
        pytest.skip(f"no trained detector at {DEFAULT_MODEL} (set CNLU_TEST_DETECTOR to a --detector spec)")
    return "cnlu"


@pytest.fixture(scope="module")
def system(tmp_path_factory):
    spec = _detector_spec()
    tmp = tmp_path_factory.mktemp("perception-agent")
    ep = f"tcp/127.0.0.1:{free_port()}"
    with Launcher() as L:
        L.start("router", router_cmd(ep), ready_timeout=30)
        agent = L.start("agent", [PY, "-m", "robot_agent.cli", "sim", *DRIVE, "--connect", ep,
                                  "--record", str(tmp / "run.mcap")], ready_timeout=90)
        deadline = time.monotonic() + 150
        done = None
        while done is None and time.monotonic() < deadline and agent.alive():
            done = next((json.loads(x.split(" ", 1)[1]) for x in list(agent.output) if x.startswith("DRIVE-DONE")), None)
            time.sleep(0.2)
        assert done is not None and "error" not in done, list(agent.output)[-20:]
        L.start("w1", worker_cmd(ep, "w1", spec, 1), ready_timeout=90)
        L.start("w-full", worker_cmd(ep, "wfull", spec, 1, None, "--no-depth-on-demand"), ready_timeout=90)
        with open_session(ep) as s:
            yield {"ep": ep, "L": L, "s": s, "spec": spec, "done": done}


def _ask(sys_, scenes, classifiers, timeout=120.0, workers=("w1",)):
    return request_world_model(sys_["s"], ROBOT, scenes, classifiers, timeout, workers=list(workers))


@pytest.fixture(scope="module")
def baseline(system):
    return _ask(system, None, None)


def test_one_label_fetches_only_that_labels_frames(system):
    direct = {sc: fetch(system["s"], f"robots/{ROBOT}/obs/{sc}/rgbd/**") for sc in ("hallway", "laboratory")}
    assert all(d["samples"] and not d["errors"] for d in direct.values()), {k: len(v["samples"]) for k, v in direct.items()}
    for scene, d in direct.items():
        # every classifier: the whole observations of that label, nothing else
        b = _ask(system, [scene], None)
        assert b.frames == len(d["samples"]) and b.timings["frames_skipped"] == 0
        assert b.bytes_fetched == sum(len(p) for _, p in d["samples"])
        # one class: the label's frames in which the robot saw that class (its class labels,
        # RGBD.shows), whole: chosen for the class, most of them need their depth image
        shows = {k: decode(p, RGBD).shows for k, p in d["samples"]}
        showing = {k for k, c in shows.items() if "chair" in (OBJECT_CLASSES if c is None else c)}
        wm = _ask(system, [scene], ["detector(chair)", "pose"])
        assert wm.frames == len(showing) and wm.timings["frames_skipped"] == 0
        assert int(wm.timings["depth_fetched"]) == wm.frames
        assert wm.bytes_fetched == sum(len(p) for k, p in d["samples"] if k in showing)
        assert wm.bytes_fetched < b.bytes_fetched
        assert {o.scene for o in wm.objects} <= {scene}


def test_depth_on_demand_builds_the_same_world_model_from_fewer_bytes(system, baseline):
    cls = Counter(o.cls for o in baseline.objects).most_common(1)[0][0]
    ask = [f"detector({cls})", "denoise", "bbox", "color", "pose"]
    lean, full = _ask(system, None, ask), _ask(system, None, ask, workers=("wfull",))
    assert lean.objects and full.timings["depth_fetched"] == full.frames == lean.frames
    assert lean.timings["depth_fetched"] < lean.frames and lean.bytes_fetched < 0.7 * full.bytes_fetched
    assert [(o.id, o.cls, o.color, o.observations) for o in lean.objects] == \
        [(o.id, o.cls, o.color, o.observations) for o in full.objects]
    assert all(np.allclose(a.center, b.center) for a, b in zip(lean.objects, full.objects))
    # split in two shards (both served by w1): the same frames, bytes and depth images, merged
    halves = _ask(system, None, ask, workers=("w1", "w1"))
    assert (halves.frames, halves.bytes_fetched, halves.timings["depth_fetched"]) == \
        (lean.frames, lean.bytes_fetched, lean.timings["depth_fetched"])
    assert sorted((o.cls, o.color) for o in halves.objects) == sorted((o.cls, o.color) for o in lean.objects)


def test_detector_subset_returns_only_that_class(system, baseline):
    found = Counter(o.cls for o in baseline.objects)
    assert found, "the baseline found nothing to test with"
    cls = "cup" if "cup" in found else found.most_common(1)[0][0]
    wm = _ask(system, None, [f"detector({cls})", "denoise", "bbox", "pose"])
    assert wm.objects and {o.cls for o in wm.objects} == {cls}
    assert len(wm.objects) == found[cls]  # the same objects B found of that class
    assert wm.detections_before_fusion <= baseline.detections_before_fusion
    for other in [c for c in found if c != cls][:2]:
        got = _ask(system, None, [f"detector({other})", "denoise", "bbox", "pose"]).objects
        assert got and {o.cls for o in got} == {other}


def test_baseline_contains_what_of_ap_finds(system, baseline):
    by_scene = Counter((o.scene, o.cls) for o in baseline.objects)
    (scene, cls), _ = by_scene.most_common(1)[0]
    ins = {"scenes": [scene], "classes": [cls], "color": True}
    ofap = _ask(system, *request_for(ins, "OF+AP"))
    assert ofap.objects and ofap.frames < baseline.frames and ofap.bytes_fetched < baseline.bytes_fetched
    for o in ofap.objects:
        assert o.cls == cls and o.scene == scene
        same = [x for x in baseline.objects if x.cls == cls and np.hypot(*(x.center[:2] - o.center[:2])) < 0.3]
        assert same, (o.id, o.center, [(x.id, x.center) for x in baseline.objects if x.cls == cls])
        assert set(o.observations) <= set().union(*(x.observations for x in same))


def test_killed_worker_gives_a_clear_error_not_a_hang(system):
    L = system["L"]
    w = L.start("w-doomed", worker_cmd(system["ep"], "wdoomed", system["spec"], 0), ready_timeout=90)
    timer = threading.Timer(0.4, lambda: os.kill(w.pid, signal.SIGKILL))
    timer.start()
    t0 = time.monotonic()
    try:
        with pytest.raises(PerceptionError) as e:
            _ask(system, None, None, timeout=20.0, workers=["wdoomed"])
    finally:
        timer.cancel()
    took = time.monotonic() - t0
    assert e.value.code in ("gone", "timeout") and "wdoomed" in str(e.value)
    assert took < 20.0 + 2.0
    # the other worker still serves
    assert _ask(system, ["hallway"], ["detector(chair)", "pose"]).frames > 0
