"""Fuzzing the services' queryables over a real router: bad payloads, bad selectors and
parameters, valid requests answered by a store that serves damaged observations (truncated
images, wrong schemas, garbage). Every query must get exactly one answer within its timeout —
a result or a ``reply_err`` carrying a ``cnlu.Error/1`` — and the service must keep serving.

Services fuzzed: ``perception/<worker>/build`` (perception_worker), the robot agent's
observation store ``robots/<robot>/obs/**`` (``robot-agent serve-store`` on an MCAP log; a get
gets every stored observation whose key intersects it, or one ``reply_err``, and ends well
before its timeout), and the NLU service's ``nlu/<name>/instruct`` (``nlu-server serve``).
Each is skipped while its service module does not exist."""
from __future__ import annotations

import importlib.util
import os
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

zenoh = pytest.importorskip("zenoh")

from experiments.launch import RouterProcess, free_port  # noqa: E402
from shared import messages as m  # noqa: E402
from shared.zenoh_config import REQUEST_FILTER_BYTES, open_session  # noqa: E402

pytestmark = pytest.mark.integration
ROOT = Path(__file__).resolve().parent.parent
COUNTS: Counter = Counter()
ANSWERS: Counter = Counter()  # what the services answered: "ok" or the error code
FUZZ = settings(max_examples=45, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
QUERY_TIMEOUT = 6.0


@pytest.fixture(scope="module", autouse=True)
def report(request):
    yield
    capture = request.config.pluginmanager.get_plugin("capturemanager")
    with capture.global_and_fixture_disabled():
        sent = sum(v for k, v in COUNTS.items() if "rejected" not in k)
        print(f"\nfuzzed queryables with {sent} queries sent ({sum(COUNTS.values()) - sent} more rejected by zenoh before sending): "
              + ", ".join(f"{k} {v}" for k, v in sorted(COUNTS.items()))
              + "\nanswers: " + ", ".join(f"{k} {v}" for k, v in ANSWERS.most_common()))


def _has(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:
        return False


class Service:
    """A service child process that prints READY, stopped by its PID."""

    def __init__(self, argv: list[str], ready_timeout: float = 60.0):
        import subprocess

        env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_WAIT_POLICY": "PASSIVE"}
        self.p = subprocess.Popen(argv, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        box: list[str] = []

        def first_ready_line() -> None:
            for line in self.p.stdout:
                if line.startswith("READY"):
                    box.append(line)
                    break
            threading.Thread(target=lambda: [None for _ in self.p.stdout], daemon=True).start()  # keep draining

        t = threading.Thread(target=first_ready_line, daemon=True)
        t.start()
        t.join(ready_timeout)
        if not box or "READY" not in box[0]:
            self.stop()
            raise RuntimeError(f"{argv} did not become ready")

    def alive(self) -> bool:
        return self.p.poll() is None

    def stop(self) -> None:
        if self.p.poll() is None:
            self.p.terminate()
            try:
                self.p.wait(10)
            except Exception:
                self.p.kill()
                self.p.wait(5)


def ask(session, selector: str, payload: bytes | None, timeout: float = QUERY_TIMEOUT) -> list:
    """All replies to one get; asserts the service answered within the timeout."""
    t0 = time.monotonic()
    kw = {"payload": payload} if payload is not None else {}
    replies = list(session.get(selector, timeout=timeout, consolidation=zenoh.ConsolidationMode.NONE, **kw))
    assert time.monotonic() - t0 < timeout + 2, "the get outlived its timeout"
    return replies


def assert_clear_answer(replies, what: str) -> None:
    assert len(replies) == 1, f"{what}: expected one answer, got {len(replies)} (a hang or a silent drop)"
    r = replies[0]
    if r.ok is None:
        err = m.decode(r.err.payload.to_bytes(), m.ErrorMsg)  # an error reply is a readable cnlu.Error/1
        assert err.code and err.message
        ANSWERS[err.code] += 1
    else:
        ANSWERS["ok"] += 1
    COUNTS[what] += 1


# ---- perception worker -------------------------------------------------------------------------

@pytest.fixture(scope="module")
def worker(tmp_path_factory):
    if not _has("perception_worker.service"):
        pytest.skip("perception_worker.service is not there yet")
    tmp = tmp_path_factory.mktemp("fuzzq")
    (tmp / "oracle.json").write_text("{}")
    ep = f"tcp/127.0.0.1:{free_port()}"
    with RouterProcess(["--listen", ep]):
        svc = Service([sys.executable, "-m", "perception_worker.cli", "serve", "--name", "wf", "--connect", ep,
                       "--detector", f"oracle:{tmp / 'oracle.json'}", "--processes", "0", "--robot-timeout", "0.5"])
        try:
            with open_session(ep) as session:
                store = FakeStore(session, "fuzzbot")
                yield {"session": session, "store": store, "svc": svc}
                store.close()
        finally:
            svc.stop()


class FakeStore:
    """A robot that is alive and whose store answers with whatever the test puts in ``items``."""

    def __init__(self, session, robot: str):
        self.items: list[tuple[str, bytes]] = []
        self.token = session.liveliness().declare_token(f"robots/{robot}/alive")
        self.q = session.declare_queryable(f"robots/{robot}/obs/**", self._serve)

    def _serve(self, q) -> None:
        for key, payload in list(self.items):
            if zenoh.KeyExpr(key).intersects(q.key_expr):
                q.reply(key, payload)

    def close(self) -> None:
        self.q.undeclare()
        self.token.undeclare()


BUILD = "perception/wf/build"
values = st.recursive(st.none() | st.booleans() | st.integers(-(2**63), 2**63) | st.floats() | st.text(max_size=20)
                      | st.binary(max_size=20), lambda k: st.lists(k, max_size=4) | st.dictionaries(st.text(max_size=8), k, max_size=4),
                      max_leaves=8)
build_fields = st.fixed_dictionaries({
    "robot": st.sampled_from(["fuzzbot", "fuzzbot", "husky1", "Fuzz Bot", "a/b", "*", ""]) | st.text(max_size=12)}, optional={
    "scenes": st.none() | st.lists(st.text(max_size=10) | st.sampled_from(["kitchen", "hallway", "unknown", "**"]), max_size=4),
    "classifiers": st.none() | st.lists(st.text(max_size=12) | st.sampled_from(["pose", "color", "detector(cup)", "detector(", "detector(unicorn)"]), max_size=4),
    "request_id": st.text(max_size=10),
    "shard": st.none() | st.lists(st.integers(-3, 5), max_size=3),
    "timeout_s": st.floats(-1, 3) | st.just(float("nan")),
})


@settings(parent=FUZZ)
@given(st.binary(max_size=512) | st.builds(lambda v: msgpack.packb(v, use_bin_type=True), values))
def test_build_queryable_with_garbage_payloads(worker, payload):
    assert_clear_answer(ask(worker["session"], BUILD, payload), "build: garbage payload")


@settings(parent=FUZZ)
@given(build_fields)
def test_build_queryable_with_malformed_requests(worker, fields):
    payload = msgpack.packb({"schema": m.BuildRequest.SCHEMA, **fields}, use_bin_type=True)
    assert_clear_answer(ask(worker["session"], BUILD, payload), "build: malformed request")


@settings(parent=FUZZ)
@given(st.text(max_size=40), st.sampled_from([None, b"", b"\x00", m.encode(m.BuildRequest(robot="nobody"))]))
def test_build_queryable_with_bad_selectors_and_parameters(worker, params, payload):
    sel = f"{BUILD}?{params}"
    try:
        zenoh.Selector(sel)
    except Exception:
        COUNTS["build: selector rejected by zenoh itself"] += 1
        return
    assert_clear_answer(ask(worker["session"], sel, payload), "build: bad parameters")


def _frame(seq: int, scene="kitchen") -> m.RGBD:
    import cv2

    rgb = np.full((48, 64, 3), 120, np.uint8)
    depth = np.full((48, 64), 1500, np.uint16)
    return m.RGBD(robot="fuzzbot", seq=seq, stamp=float(seq), scene=scene, pose=[0, 0, 0], intrinsics=[64, 48, 60, 60, 32, 24],
                  extrinsics=list(np.eye(4).ravel()), color_jpeg=cv2.imencode(".jpg", rgb)[1].tobytes(),
                  depth_png=cv2.imencode(".png", depth)[1].tobytes())


damage = st.sampled_from(["truncate-jpeg", "truncate-png", "garbage", "wrong-schema", "truncate-message", "empty-jpeg", "ok"])


@settings(parent=FUZZ, max_examples=40)
@given(st.lists(st.tuples(damage, st.integers(0, 60)), min_size=1, max_size=5))
def test_build_with_a_store_serving_damaged_observations(worker, frames):
    """Valid requests; the observations are damaged: the build finishes (frames skipped) or errs clearly."""
    items = []
    for seq, (how, cut) in enumerate(frames):
        f = _frame(seq)
        if how == "truncate-jpeg":
            f = f.model_copy(update={"color_jpeg": f.color_jpeg[:cut]})
        elif how == "truncate-png":
            f = f.model_copy(update={"depth_png": f.depth_png[:cut]})
        elif how == "empty-jpeg":
            f = f.model_copy(update={"color_jpeg": b""})
        payload = m.encode(f)
        if how == "garbage":
            payload = bytes([cut]) * (cut + 1)
        elif how == "wrong-schema":
            payload = m.encode(m.ErrorMsg(code="x", message="not a frame"))
        elif how == "truncate-message":
            payload = payload[: cut * 10]
        items.append((f"robots/fuzzbot/obs/kitchen/rgbd/{seq:06d}", payload))
    worker["store"].items = items
    req = m.BuildRequest(robot="fuzzbot", scenes=["kitchen"], classifiers=["detector(cup)", "pose"], timeout_s=4.0)
    replies = ask(worker["session"], BUILD, m.encode(req))
    assert_clear_answer(replies, "build: damaged observations")
    if replies[0].ok is not None:  # every served frame is used or counted missing, and a partial model says so
        wm = m.decode(replies[0].ok.payload.to_bytes(), m.WorldModelMsg)
        unusable = sum(how in ("truncate-jpeg", "empty-jpeg", "garbage", "wrong-schema", "truncate-message")
                       for how, _ in frames)
        assert wm.frames == len(items)
        assert unusable <= wm.frames_missing <= sum(how != "ok" for how, _ in frames)
        assert (wm.frames_missing > 0) == any("partial world model" in w for w in wm.warnings)


def test_worker_still_serves_after_the_fuzzing(worker):
    assert worker["svc"].alive()
    worker["store"].items = [("robots/fuzzbot/obs/kitchen/rgbd/000000", m.encode(_frame(0)))]
    req = m.BuildRequest(robot="fuzzbot", scenes=["kitchen"], classifiers=["detector(cup)", "pose"], timeout_s=4.0)
    replies = ask(worker["session"], BUILD, m.encode(req))
    assert len(replies) == 1 and replies[0].ok is not None, "a good request must still succeed"
    wm = m.decode(replies[0].ok.payload.to_bytes(), m.WorldModelMsg)
    assert wm.frames == 1


# ---- robot agent: the observation store --------------------------------------------------------

def _write_log(path: Path, robot: str = "fuzzbot") -> list[str]:
    """A small MCAP log (RGB-D, scans, odometry in two scenes); returns the stored keys."""
    from robot_agent.recording.store import ObservationStore

    keys = []
    with ObservationStore(path, robot) as st:
        for seq in range(6):
            scene = "kitchen" if seq < 4 else "hallway"
            pose = [0.1 * seq, 0.0, 0.0]
            msgs = [m.Scan(robot=robot, seq=seq, stamp=float(seq), scene=scene, pose=pose, angle_min=-3.14,
                           angle_increment=0.0175, range_max=25.0, ranges=np.full(360, 4.0, "<f4").tobytes()),
                    m.Odom(robot=robot, seq=seq, stamp=float(seq), scene=scene, odom=pose, pose=pose)]
            if seq % 2 == 0:
                msgs.append(_frame(seq // 2, scene).model_copy(update={"robot": robot, "stamp": float(seq)}))
            keys += [st.append(x).key for x in msgs]
    return keys


@pytest.fixture(scope="module")
def agent_store(tmp_path_factory):
    if not _has("robot_agent.service"):
        pytest.skip("robot_agent.service is not there yet")
    log = tmp_path_factory.mktemp("fuzzobs") / "fuzzbot.mcap"
    keys = _write_log(log)
    ep = f"tcp/127.0.0.1:{free_port()}"
    with RouterProcess(["--listen", ep]):
        svc = Service([sys.executable, "-m", "robot_agent.cli", "serve-store", str(log), "--connect", ep], ready_timeout=90)
        try:
            with open_session(ep) as session:
                yield {"session": session, "svc": svc, "keys": keys, "views": _frame_views(session, log)}
        finally:
            svc.stop()


def _frame_views(session, log: Path, robot: str = "fuzzbot") -> tuple[list[str], dict[int, tuple[str, set[str]]]]:
    """The store's place labels, and per stored RGB-D frame (seq) its own scene and the places its
    camera views on the map the store serves (computed here from the map and the frame's camera)."""
    from robot_agent.places_index import VIEW_RANGE_M
    from robot_agent.recording.store import ObservationStore
    from shared.keyspace import places_key
    from shared.places import PlaceMap, camera_view

    got = [r.ok for r in session.get(places_key(robot), timeout=10) if r.ok is not None]
    assert len(got) == 1, "the store serves its map of labelled places"
    place_map = PlaceMap.from_bytes(got[0].payload.to_bytes())
    views = {}
    with ObservationStore(log, read_only=True) as store:
        for e in store.query(lambda k: "/rgbd/" in k):
            f = store.message(e)
            axis, fov = camera_view(f.intrinsics, f.extrinsics)
            views[f.seq] = (f.scene, set(place_map.labels_in_view(f.pose, axis, fov, VIEW_RANGE_M)))
    return place_map.labels, views


def served_keys(ke: zenoh.KeyExpr, stored: list[str], views, robot: str = "fuzzbot") -> list[str]:
    """What the store answers ``ke`` with: the stored keys it intersects, and each RGB-D frame not
    among them once more, under the first place it views that ``ke`` asks for."""
    from shared.keyspace import obs_key

    own = [k for k in stored if ke.intersects(k)]
    labels, frames = views
    extra = []
    for seq, (scene, viewed) in frames.items():
        if obs_key(robot, scene, "rgbd", seq) in own:
            continue
        key = next((k for k in (obs_key(robot, p, "rgbd", seq) for p in labels if p != scene and p in viewed)
                    if ke.intersects(k)), None)
        extra += [key] if key else []
    return own + extra


OBS = "robots/fuzzbot/obs"
chunk = st.sampled_from(["kitchen", "hallway", "parking_lot", "*", "**", "rgbd", "scan", "odom", "000000", "000002",
                         "$*", "kit$*", "unknown"]) | st.text(alphabet="abcxyz019_*$#?-", min_size=1, max_size=6)
time_params = st.just("") | st.just("") | st.sampled_from(["", "_time=[0..3]", "_time=[..]", "_time=[2..]", "_time=[..1.5]", "_time=[5..0]", "_time=[x..y]",
                               "_time=", "_time=[now(-5s)..now()]", "_time=[0..3];_time=[1..2]", "a=b;_time=[1..2]", "_time=[1e400..]",
                               "_time=[nan..1]"]) | st.text(max_size=30)


def _mostly(valid, garbage=chunk):
    return st.one_of(valid, valid, valid, garbage)  # hypothesis draws the branches evenly


obs_keys = st.one_of(
    st.tuples(_mostly(st.sampled_from(["kitchen", "hallway", "parking_lot", "unknown", "*", "kit$*"])),
              _mostly(st.sampled_from(["rgbd", "scan", "odom", "*"])),
              _mostly(st.sampled_from(["000000", "000002", "000099", "*", "0000$*"]))).map(list),
    st.tuples(_mostly(st.sampled_from(["kitchen", "*", "**"])), st.just("**")).map(list),
    st.lists(chunk, min_size=0, max_size=4))


def check_obs_replies(replies, selector: str, elapsed: float, what: str, stored: list[str] | None = None,
                      views=None) -> None:
    """Stored observations whose keys intersect the selector's key expression (with ``stored``
    and no parameters: exactly those), or one clear error."""
    assert elapsed < QUERY_TIMEOUT - 1, f"{what}: {selector!r} took {elapsed:.1f} s (a hang ends only at the timeout)"
    errs = [r for r in replies if r.ok is None and m.decode(r.err.payload.to_bytes(), m.ErrorMsg).code != "damaged"]
    if errs:
        assert len(replies) == 1, f"{what}: an error mixed with data for {selector!r}"
        err = m.decode(errs[0].err.payload.to_bytes(), m.ErrorMsg)
        assert err.code and err.message
        ANSWERS[f"obs {err.code}"] += 1
    else:
        ke = zenoh.KeyExpr(selector.split("?")[0])
        keys = [str(r.ok.key_expr) for r in replies]
        assert len(keys) == len(set(keys)), f"{what}: duplicates for {selector!r}"
        for r in replies:
            assert ke.intersects(r.ok.key_expr)
            m.decode(r.ok.payload.to_bytes())  # a stored observation, whole
        if stored is not None and "?" not in selector:
            assert sorted(keys) == sorted(served_keys(ke, stored, views)), f"{what}: wrong observations for {selector!r}"
        ANSWERS["obs ok" if keys else "obs ok (none stored match)"] += 1
    COUNTS[what] += 1


def _obs_get(session, selector: str, payload: bytes | None = None):
    t0 = time.monotonic()
    replies = ask(session, selector, payload)
    return replies, time.monotonic() - t0


@settings(parent=FUZZ)
@given(obs_keys, time_params)
def test_store_queryable_with_bad_key_expressions_and_time_ranges(agent_store, chunks, params):
    sel = "/".join([OBS, *chunks]) + (f"?{params}" if params else "")
    try:
        zenoh.Selector(sel)
    except Exception:
        COUNTS["obs: selector rejected by zenoh itself"] += 1
        return
    replies, dt = _obs_get(agent_store["session"], sel)
    check_obs_replies(replies, sel, dt, "obs: bad key expressions and _time", agent_store["keys"], agent_store["views"])


@settings(parent=FUZZ, max_examples=30)
@given(st.binary(max_size=512))
def test_store_queryable_ignores_garbage_payloads(agent_store, payload):
    replies, dt = _obs_get(agent_store["session"], f"{OBS}/kitchen/**", payload)
    check_obs_replies(replies, f"{OBS}/kitchen/**", dt, "obs: garbage payload")
    expected = served_keys(zenoh.KeyExpr(f"{OBS}/kitchen/**"), agent_store["keys"], agent_store["views"])
    assert sorted(str(r.ok.key_expr) for r in replies) == sorted(expected)


def test_store_still_serves_everything_after_the_fuzzing(agent_store):
    assert agent_store["svc"].alive()
    replies, _ = _obs_get(agent_store["session"], f"{OBS}/**")
    assert sorted(str(r.ok.key_expr) for r in replies) == sorted(agent_store["keys"])
    replies, _ = _obs_get(agent_store["session"], f"{OBS}/*/rgbd/**?_time=[0..2]")
    assert sorted(str(r.ok.key_expr) for r in replies) == sorted(k for k in agent_store["keys"] if "/rgbd/" in k and int(k[-1]) <= 1)


# ---- NLU service: instructions -------------------------------------------------------------------

@pytest.fixture(scope="module")
def nlu(tmp_path_factory):
    if not _has("nlu_server.service"):
        pytest.skip("nlu_server.service is not there yet")
    ep = f"tcp/127.0.0.1:{free_port()}"
    with RouterProcess(["--listen", ep]):
        svc = Service([sys.executable, "-m", "nlu_server.cli", "serve", "--name", "nf", "--connect", ep,
                       "--robot-timeout", "0.3"], ready_timeout=180)
        try:
            with open_session(ep) as session:
                token = session.liveliness().declare_token("robots/fuzzbot/alive")  # alive, but no perception worker
                yield {"session": session, "svc": svc}
                token.undeclare()
        finally:
            svc.stop()


INSTRUCT = "nlu/nf/instruct"
texts = (st.text(max_size=80) | st.sampled_from(["go to the farthest cup in the kitchen", "", " ", "go go go go", "the the",
                                                 "navigate to the nearest unicorn on mars", "x" * 5000])
         | st.binary(max_size=60).map(lambda b: b.decode("latin-1")))
instruct_fields = st.fixed_dictionaries({"text": texts | st.binary(max_size=40) | st.integers(-(2**63), 2**64 - 1) | st.none()}, optional={
    "robot": st.sampled_from(["fuzzbot", "husky1", "a/b", "*", ""]) | st.text(max_size=10),
    "mode": st.sampled_from(["b", "of", "ap", "of+ap", "OF+AP", "", "x"]) | st.integers(-(2**63), 2**64 - 1),
    "dry_run": st.booleans() | st.integers(-(2**63), 2**64 - 1),
    "timeout_s": st.floats(-1, 700) | st.just(float("nan")),
    "robot_pose": st.none() | st.lists(st.floats(), max_size=5),
})


@settings(parent=FUZZ)
@given(st.binary(max_size=512) | st.builds(lambda v: msgpack.packb(v, use_bin_type=True), values)
       | st.binary(min_size=1, max_size=64).map(lambda b: msgpack.packb({"schema": m.InstructRequest.SCHEMA, "text": b, "robot": "fuzzbot"}, use_bin_type=True)))
def test_instruct_queryable_with_garbage_payloads(nlu, payload):
    assert_clear_answer(ask(nlu["session"], INSTRUCT, payload), "instruct: garbage / non-UTF-8 payload")


@settings(parent=FUZZ)
@given(instruct_fields)
def test_instruct_queryable_with_malformed_requests(nlu, fields):
    payload = msgpack.packb({"schema": m.InstructRequest.SCHEMA, **fields}, use_bin_type=True)
    assert_clear_answer(ask(nlu["session"], INSTRUCT, payload), "instruct: malformed request")


@settings(parent=FUZZ, max_examples=30)
@given(st.text(max_size=40))
def test_instruct_queryable_with_bad_parameters(nlu, params):
    sel = f"{INSTRUCT}?{params}"
    try:
        zenoh.Selector(sel)
    except Exception:
        COUNTS["instruct: selector rejected by zenoh itself"] += 1
        return
    payload = m.encode(m.InstructRequest(text="go to the nearest cup", robot="fuzzbot", dry_run=True, timeout_s=3))
    assert_clear_answer(ask(nlu["session"], sel, payload), "instruct: bad parameters")


def test_instruct_huge_payload_is_refused_with_a_code_or_dropped_before_the_service(nlu):
    # raw msgpack: the model refuses to build it (shared/messages.py's limits). Just over the request limit
    # (64 KiB) the service refuses it with a code; past the routers' request filter (128 KiB) the router drops
    # it as it comes in and the get ends unanswered at once (shared/zenoh_config.py, REQUEST_FILTER_BYTES)
    def huge(repeat: int) -> bytes:
        return msgpack.packb({"schema": m.InstructRequest.SCHEMA, "text": "go to the cup " * repeat, "robot": "fuzzbot",
                              "dry_run": True, "timeout_s": 5}, use_bin_type=True)

    over = huge(6_000)
    assert m.MAX_REQUEST_BYTES < len(over) < REQUEST_FILTER_BYTES
    replies = ask(nlu["session"], INSTRUCT, over, timeout=20)
    assert_clear_answer(replies, "instruct: huge payload")
    assert replies[0].ok is None and m.decode(replies[0].err.payload.to_bytes(), m.ErrorMsg).code == "bad_request"
    t0 = time.monotonic()
    assert ask(nlu["session"], INSTRUCT, huge(200_000), timeout=20) == []  # 2.8 MB: dropped by the router
    assert time.monotonic() - t0 < 5
    assert nlu["svc"].alive()


def test_nlu_still_serves_after_the_fuzzing(nlu):
    assert nlu["svc"].alive()
    payload = m.encode(m.InstructRequest(text="go to the farthest cup in the kitchen", robot="fuzzbot", dry_run=True, timeout_s=3))
    replies = ask(nlu["session"], INSTRUCT, payload)
    assert len(replies) == 1 and replies[0].ok is None
    err = m.decode(replies[0].err.payload.to_bytes(), m.ErrorMsg)
    assert err.code == "no_worker", err  # understood, then stopped at the missing perception worker


def test_a_store_that_answered_before_and_now_does_not_is_unreachable_not_empty(worker):
    """Issue 29: after a base-router restart the observations stopped reaching the worker while
    the robot stayed alive, and B/OF/AP answered "no match (0 objects)". The route itself cannot
    be made stale here: the store's queryables go (the robot's token stays), which the worker sees
    the same way. It must answer store_unreachable, never an empty model."""
    s = worker["session"]
    store = worker["store"]
    store.items = [("robots/fuzzbot/obs/kitchen/rgbd/000000", m.encode(_frame(0)))]
    probe = s.declare_queryable("robots/fuzzbot/shows", lambda q: q.reply("robots/fuzzbot/shows",
                                                                           msgpack.packb({"frames": 1})))
    req = m.BuildRequest(robot="fuzzbot", classifiers=["detector(cup)", "pose"], timeout_s=4.0)
    try:
        time.sleep(0.3)
        got = ask(s, BUILD, m.encode(req))
        assert got[0].ok is not None and m.decode(got[0].ok.payload.to_bytes(), m.WorldModelMsg).frames == 1
        store.items = []  # the store answers its probe and sends no frame: they do not reach the worker
        got = ask(s, BUILD, m.encode(req))
        assert got[0].ok is None and m.decode(got[0].err.payload.to_bytes(), m.ErrorMsg).code == "store_unreachable"
    finally:
        probe.undeclare()
    time.sleep(0.3)  # now nothing answers at all, the robot is still alive
    got = ask(s, BUILD, m.encode(req))
    assert got[0].ok is None and m.decode(got[0].err.payload.to_bytes(), m.ErrorMsg).code == "store_unreachable"
    store.items = [("robots/fuzzbot/obs/kitchen/rgbd/000000", m.encode(_frame(0)))]
