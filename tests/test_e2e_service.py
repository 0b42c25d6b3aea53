"""The NLU service end to end with real processes over a real router: router, observation
stores (the perception tests' store process serving rendered frames of known objects), a
perception worker, the NLU service (``nlu-server serve``) and the client (``instruct``).

The worker uses the oracle detector (true boxes): these tests are about the service — modes,
the command on ``robots/<robot>/cmd``, concurrency and failure paths — not about detection
quality (the site tests and ``nlu-server bench tables`` use the trained detector)."""
from __future__ import annotations

import json
import queue
import subprocess
import threading
import time

import numpy as np
import pytest

from experiments.launch import PY, ROOT, Launcher, child_env, free_port, nlu_cmd, router_cmd, worker_cmd
from experiments.route import write_store
from nlu_server.client import InstructError, alive_services, send_instruction
from shared.messages import RGBD, Command, decode, encode
from shared.zenoh_config import open_session
from tests.service_checks import assert_no_worker_is_a_clear_error
from tests.test_perception_helpers import OBJECTS, render_store

pytestmark = pytest.mark.integration


def test_the_compact_request_keeps_the_stages_pose_and_colour_read():
    from nlu_server.instruction import perception_request

    assert perception_request("of+ap", ["office"], ["detector(chair)", "color", "pose"]) == (
        ["office"], ["detector(chair)", "color", "pose", "denoise"])
    assert perception_request("ap", ["office"], ["detector(cup)", "pose", "bbox", "denoise"]) == (
        None, ["detector(cup)", "pose", "bbox", "denoise"])
    assert perception_request("of", ["kitchen"], ["detector(cup)"]) == (["kitchen"], None)
    assert perception_request("b", ["kitchen"], ["detector(cup)"]) == (None, None)


@pytest.fixture(scope="module")
def dep(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("e2e")
    items, oracle = render_store("husky1")
    write_store(tmp / "store", items)
    slow, slow_oracle = render_store("slowbot")
    write_store(tmp / "slow", slow)
    oracle.labels.update(slow_oracle.labels)
    # damaged: one of its kitchen frames is garbage (the store serves it as stored)
    broken, broken_oracle = render_store("brokenbot")
    bad = next(k for k, _ in broken if "/kitchen/" in k)
    write_store(tmp / "broken", [(k, b"\x00garbage" if k == bad else p) for k, p in broken])
    oracle.labels.update(broken_oracle.labels)
    # millimetre depth declared as 1/5000 m (a wrong --depth-scale on the robot): every object 5 times too small
    mm, mm_oracle = render_store("mmbot")
    write_store(tmp / "mm", [(k, encode(decode(p, RGBD).model_copy(update={"depth_scale": 0.0002}))) for k, p in mm])
    oracle.labels.update(mm_oracle.labels)
    oracle.save(tmp / "oracle.json")
    ep = f"tcp/127.0.0.1:{free_port()}"
    with Launcher() as L, open(tmp / "log.txt", "w") as log:
        L.log = log
        L.start("router", router_cmd(ep))
        L.start("store", [PY, "-m", "experiments.route", "store", str(tmp / "store"), "husky1", ep])
        L.start("slowstore", [PY, "-m", "experiments.route", "store", str(tmp / "slow"), "slowbot", ep, "0.4"])
        L.start("brokenstore", [PY, "-m", "experiments.route", "store", str(tmp / "broken"), "brokenbot", ep])
        L.start("mmstore", [PY, "-m", "experiments.route", "store", str(tmp / "mm"), "mmbot", ep])
        L.start("worker", worker_cmd(ep, "w1", f"oracle:{tmp / 'oracle.json'}", 0))
        L.start("nlu", nlu_cmd(ep, "nlu1"), ready_timeout=120)
        with open_session(ep) as s:
            yield {"ep": ep, "session": s, "launcher": L, "tmp": tmp}


def truth(cls: str, color: str) -> np.ndarray:
    o = next(o for o in OBJECTS if o.cls == cls and o.color == color)
    return np.array([o.x, o.y])


def near(target, xy: np.ndarray, tol: float = 0.2) -> bool:
    return target is not None and float(np.hypot(*(np.asarray(target.center[:2]) - xy))) < tol


@pytest.mark.parametrize("mode", ["b", "of", "ap", "of+ap"])
def test_every_mode_reaches_the_true_object(dep, mode):
    s = dep["session"]
    r = send_instruction(s, "go to the farthest cup in the kitchen", "husky1", mode, dry_run=True)
    assert r.ok and r.mode == mode and r.scenes == ["kitchen"] and "detector(cup)" in r.classifiers
    assert near(r.command.target, truth("cup", "red")) and r.command.target.cls == "cup"
    # the scene decides: ignoring it, the nearest cup would be the kitchen's blue one
    r = send_instruction(s, "go to the nearest cup in the hallway", "husky1", mode, dry_run=True)
    assert near(r.command.target, truth("cup", "white"))
    assert r.robot_pose_source == "default" and r.robot_pose == [0.0, 0.0, 0.0]
    for k in ("parse", "scene_dcg", "perception_dcg", "perception", "grounding_dcg", "total"):
        assert r.timings[k] >= 0
    assert r.timings["total"] >= r.timings["perception"]


def test_compact_model_is_smaller_and_fetches_less(dep):
    s = dep["session"]
    b = send_instruction(s, "go to the farthest cup in the kitchen", "husky1", "b", dry_run=True)
    c = send_instruction(s, "go to the farthest cup in the kitchen", "husky1", "of+ap", dry_run=True)
    assert b.world_model_size > c.world_model_size == 2  # two cups in the kitchen
    assert b.frames == 7 and c.frames == 4 and b.bytes_fetched > c.bytes_fetched > 0


def test_a_world_model_lacking_a_damaged_frame_is_not_answered_from(dep):
    """Issue 29: "5 objects from 44 frames" answered as if whole. Through the real services: the
    instruction fails with partial; allowed a partial answer, it says how many frames it lacks."""
    s = dep["session"]
    with pytest.raises(InstructError) as e:
        send_instruction(s, "go to the nearest cup in the kitchen", "brokenbot", "b", dry_run=True)
    assert e.value.code == "partial" and "1 of the store's frames" in str(e.value)
    r = send_instruction(s, "go to the nearest cup in the kitchen", "brokenbot", "b", dry_run=True, allow_partial=True)
    assert r.frames_missing == 1 and any("partial world model" in w for w in r.warnings)
    whole = send_instruction(s, "go to the nearest cup in the kitchen", "husky1", "b", dry_run=True)
    assert whole.frames_missing == 0 and whole.command is not None


def test_a_world_model_of_objects_5_times_too_small_is_refused_with_the_depth_scale_code(dep):
    """Issue 28: millimetres declared as 1/5000 m pass the robot's depth check (a plausible room 5 times
    smaller) and gave a confident world model of misplaced objects; the worker's size check marks it and the
    NLU refuses with depth_scale_suspect and the line naming the scale."""
    s = dep["session"]
    for mode in ("b", "of+ap"):
        with pytest.raises(InstructError) as e:
            send_instruction(s, "go to the nearest cup in the kitchen", "mmbot", mode, dry_run=True)
        assert e.value.code == "depth_scale_suspect" and "pass --depth-scale 1000" in str(e.value), str(e.value)


def test_the_command_goes_to_the_robot_unless_dry_run(dep):
    s = dep["session"]
    got: queue.Queue = queue.Queue()
    with s.declare_subscriber("robots/husky1/cmd", lambda smp: got.put(smp.payload.to_bytes())):
        time.sleep(0.3)
        r = send_instruction(s, "go to the red ball", "husky1")
        cmd = decode(got.get(timeout=5), Command)
        assert cmd == r.command and cmd.robot == "husky1" and cmd.action == "navigate"
        assert near(cmd.target, truth("ball", "red"))
        send_instruction(s, "go to the blue ball", "husky1", dry_run=True)
        with pytest.raises(queue.Empty):
            got.get(timeout=1.0)


def test_failure_paths_are_clear_bounded_and_the_service_keeps_serving(dep):
    s = dep["session"]
    cases = [("go to the nearest cup", "nobody", {}, "robot_absent", "robots/nobody/alive"),
             ("xyzzy plugh frobnicate", "husky1", {}, "parse_error", "unknown"),
             ("go to the nearest cup", "slowbot", {"timeout": 1.5}, "perception_timeout", "1.")]
    for text, robot, kw, code, words in cases:
        t0 = time.monotonic()
        with pytest.raises(InstructError) as e:
            send_instruction(s, text, robot, **kw)
        assert e.value.code == code and words in str(e.value), (code, str(e.value))
        assert time.monotonic() - t0 < kw.get("timeout", 0) + 4.0
        assert send_instruction(s, "go to the blue cup", "husky1", dry_run=True).ok  # still serving
    r = send_instruction(s, "go to the keyboard in the kitchen", "husky1", dry_run=True)
    assert not r.ok and r.command is None and "no keyboard" in r.no_match
    with pytest.raises(InstructError) as e:
        send_instruction(s, "go to the cup", "husky1", service="ghost", timeout=1.0)
    assert e.value.code == "no_service" and "ghost" in str(e.value)  # nobody serves it: not a timeout
    assert alive_services(s) == ["nlu1"]


def test_a_slow_perception_request_does_not_block_another_instruction(dep):
    s = dep["session"]
    done: dict[str, float] = {}
    t0 = time.monotonic()

    def slow():
        send_instruction(s, "go to the nearest cup", "slowbot", dry_run=True, timeout=30)
        done["slow"] = time.monotonic() - t0

    th = threading.Thread(target=slow)
    th.start()
    time.sleep(0.3)
    r = send_instruction(s, "go to the farthest cup in the kitchen", "husky1", dry_run=True)
    done["fast"] = time.monotonic() - t0
    th.join(30)
    assert r.ok and "slow" in done
    assert done["fast"] < done["slow"] - 0.5, done  # slowbot streams 7 frames at 0.4 s each


def test_instruct_cli_json_and_human_output(dep):
    base = [PY, "-m", "nlu_server.instruct_cli", "--connect", dep["ep"], "--robot", "husky1", "--no-wait", "--dry-run"]
    p = subprocess.run(base + ["go to the farthest cup in the kitchen", "--json"], cwd=ROOT, env=child_env(),
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    assert doc["ok"] and doc["mode"] == "of+ap" and doc["scenes"] == ["kitchen"]
    assert np.hypot(*(np.asarray(doc["command"]["target"]["center"][:2]) - truth("cup", "red"))) < 0.2
    p = subprocess.run(base + ["go to the red umbrella", "--mode", "b"], cwd=ROOT, env=child_env(),
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 1 and "no match" in p.stdout  # the umbrella is yellow
    p = subprocess.run(base + ["--robot", "nobody", "go to the cup", "--json"], cwd=ROOT, env=child_env(),
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 8 and json.loads(p.stdout)["error"] == "robot_absent"  # the service's error (instruct_cli exit codes)


def test_the_world_model_of_each_instruction_is_published(dep):
    from nlu_server.service import nlu_world_key
    from shared.messages import WorldModelMsg

    s = dep["session"]
    got: queue.Queue = queue.Queue()
    with s.declare_subscriber(nlu_world_key("nlu1", "husky1"),
                              lambda smp: got.put((smp.attachment.to_bytes().decode(), smp.payload.to_bytes()))):
        time.sleep(0.3)
        r = send_instruction(s, "go to the farthest cup in the kitchen", "husky1", "of+ap", dry_run=True)
        att, payload = got.get(timeout=5)
        wm = decode(payload, WorldModelMsg)
        assert att.startswith("of+ap|") and att.endswith("|go to the farthest cup in the kitchen")
        assert len(wm.objects) == r.world_model_size == 2 and wm.scenes == ["kitchen"]
        assert {o.cls for o in wm.objects} == {"cup"} and wm.frames == r.frames


def test_a_place_goal_carries_the_point_of_the_robots_place_map(dep):
    """'go to the kitchen' through the real service: the point of the map of places the robot's
    store serves on robots/<r>/map/places; with no map served the command goes without one."""
    from shared.keyspace import places_key
    from shared.places import PlaceMap

    s = dep["session"]
    r = send_instruction(s, "go to the kitchen", "husky1", dry_run=True)
    assert r.ok and r.command.place == "kitchen" and r.command.goal is None  # no map served
    label = np.zeros((20, 40), np.uint8)
    label[:, 20:] = 1
    occupied = np.zeros((20, 40), bool)
    occupied[[0, -1], :] = occupied[:, [0, -1]] = True
    m = PlaceMap(0.1, (0.0, 0.0), ["kitchen", "office"], label, np.full((20, 40), 255, np.uint8), occupied)
    q = s.declare_queryable(places_key("husky1"), lambda query: query.reply(places_key("husky1"), m.to_bytes()))
    try:
        time.sleep(0.3)
        r = send_instruction(s, "head for the office", "husky1", dry_run=True)
        assert r.ok and r.command.place == "office" and r.command.goal == pytest.approx(m.free_point("office"), abs=1e-3)
        r = send_instruction(s, "go to the lobby", "husky1", dry_run=True)
        assert not r.ok and "has no lobby" in r.no_match
    finally:
        q.undeclare()


def test_refusals_carry_reason_codes_through_the_service(dep):
    """Issue 27: a refusal's code comes beside its sentence over Zenoh, and nothing is commanded."""
    s = dep["session"]
    got: queue.Queue = queue.Queue()
    with s.declare_subscriber("robots/husky1/cmd", lambda smp: got.put(smp.payload.to_bytes())):
        time.sleep(0.3)
        with pytest.raises(InstructError) as e:
            send_instruction(s, "bring me the red cup", "husky1")  # refused at parse time: the error's code
        assert e.value.code == "unsupported_action" and "bring" in str(e.value)
        r = send_instruction(s, "go to the keyboard in the kitchen", "husky1")  # after grounding: the result's
        assert not r.ok and r.code == "absent_object" and "no keyboard" in r.no_match
        r = send_instruction(s, "where is the red ball", "husky1")
        assert r.command is None and r.code == "not_a_command" and "ball" in r.answer
        with pytest.raises(queue.Empty):
            got.get(timeout=1.0)  # none of them moved the robot
        r = send_instruction(s, "turn around", "husky1", dry_run=True)
        assert r.ok and r.command.action == "turn" and r.command.angle_deg == 180.0


def test_a_class_no_worker_sees_is_refused_as_unseen(dep):
    """The oracle worker announces the project's 16 classes (perception/w1/info): a sofa is a word the NLU
    knows, but no worker of this deployment can see one, and the answer says so (not "there is none")."""
    s = dep["session"]
    r = send_instruction(s, "go to the sofa in the kitchen", "husky1", "of+ap", dry_run=True)
    assert not r.ok and r.command is None and r.code == "unseen_class" and r.missing_classes == ["couch"]
    assert "couch ('sofa')" in r.no_match and r.frames == 0  # refused before any frame was fetched
    assert send_instruction(s, "go to the farthest cup in the kitchen", "husky1", "of+ap", dry_run=True).ok


def test_no_worker_alive_is_a_clear_error(dep):
    """Runs last in this module: it stops the worker."""
    assert_no_worker_is_a_clear_error(dep["launcher"], lambda text: send_instruction(dep["session"], text, "husky1"),
                                      "go to the farthest cup in the kitchen")


