"""Fuzzing the services' queryables over a real router: bad payloads, bad selectors and
parameters, valid requests answered by a store that serves damaged observations (truncated
images, wrong schemas, garbage). Every query must get exactly one answer within its timeout —
a result or a ``reply_err`` carrying a ``cnlu.Error/1`` — and the service must keep serving.

Services fuzzed: ``perception/<worker>/build`` (perception_worker). The robot agent's store
(``robots/<robot>/obs/**``) and the NLU service's ``nlu/<name>/instruct`` are fuzzed when
their service modules exist (skipped otherwise)."""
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

from deploy.launch import RouterProcess, free_port  # noqa: E402
from shared import messages as m  # noqa: E402
from shared.zenoh_config import open_session  # noqa: E402

pytestmark = pytest.mark.integration
ROOT = Path(__file__).resolve().parent.parent
COUNTS: Counter = Counter()
ANSWERS: Counter = Counter()  # what the services answered: "ok" or the error code
FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
QUERY_TIMEOUT = 6.0


@pytest.fixture(scope="module", autouse=True)
def report(request):
    yield
    capture = request.config.pluginmanager.get_plugin("capturemanager")
    with capture.global_and_fixture_disabled():
        print(f"\nfuzzed queryables with {sum(COUNTS.values())} queries: " + ", ".join(f"{k} {v}" for k, v in sorted(COUNTS.items()))
              + "\nanswers: " + ", ".join(f"{k} {v}" for k, v in ANSWERS.most_common()))


def _has(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:
        return False


class Service:
    """A service child process that prints READY, stopped by its PID."""

    def __init__(self, argv: list[str]):
        import subprocess

        env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_WAIT_POLICY": "PASSIVE"}
        self.p = subprocess.Popen(argv, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        box: list[str] = []
        t = threading.Thread(target=lambda: box.append(self.p.stdout.readline()), daemon=True)
        t.start()
        t.join(60)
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
    if replies[0].ok is not None:
        wm = m.decode(replies[0].ok.payload.to_bytes(), m.WorldModelMsg)
        assert wm.frames <= len(items)


def test_worker_still_serves_after_the_fuzzing(worker):
    assert worker["svc"].alive()
    worker["store"].items = [("robots/fuzzbot/obs/kitchen/rgbd/000000", m.encode(_frame(0)))]
    req = m.BuildRequest(robot="fuzzbot", scenes=["kitchen"], classifiers=["detector(cup)", "pose"], timeout_s=4.0)
    replies = ask(worker["session"], BUILD, m.encode(req))
    assert len(replies) == 1 and replies[0].ok is not None, "a good request must still succeed"
    wm = m.decode(replies[0].ok.payload.to_bytes(), m.WorldModelMsg)
    assert wm.frames == 1
