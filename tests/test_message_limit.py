"""Size bounds at the transport (issue 29): a router drops a request (query or command) larger
than ``REQUEST_FILTER_BYTES`` as it comes in, and any message larger than ``LINK_MESSAGE_BYTES``
on receipt, so an oversized request from a hostile sender reaches no service (the sender's get
ends unanswered, the service spends nothing on it), while a request just over its limit still
gets its code and the largest legitimate messages (observations) pass with room. Real ``cnlu-router`` and NLU service processes on loopback;
the hostile sender is a bare Zenoh session (zenoh's own 1 GiB default), not the project's."""
import json
import time
from pathlib import Path

import msgpack
import pytest

zenoh = pytest.importorskip("zenoh")

from benchmarks.bench_bounds import rss_mb
from deploy.router import router_config
from experiments.launch import ChildProcess, RouterProcess, child_env, free_port, nlu_cmd
from shared.messages import MAX_MESSAGE_BYTES, ErrorMsg, InstructRequest, MessageTooLarge, WorldModelMsg, decode, encode
from shared.zenoh_config import (
    FILTER_KEY,
    LINK_MESSAGE_BYTES,
    REQUEST_FILTER_BYTES,
    RX_LIMIT_KEY,
    open_session,
    request_filters,
    session_config,
)

ROOT = Path(__file__).resolve().parent.parent


def _limit(conf) -> int:
    return json.loads(conf.get_json(RX_LIMIT_KEY))


def _filters(conf) -> list[dict]:
    return [{k: v for k, v in f.items() if v is not None} for f in json.loads(conf.get_json(FILTER_KEY))]


@pytest.mark.parametrize("name", ["router-base", "router-robot"])
def test_the_shipped_router_configs_bound_the_message_size(name):
    conf = zenoh.Config.from_file(str(ROOT / "deploy" / f"{name}.json5"))
    assert _limit(conf) == LINK_MESSAGE_BYTES
    assert _filters(conf) == request_filters()


def test_every_session_and_a_router_without_a_config_bound_the_message_size():
    assert _limit(session_config("tcp/127.0.0.1:7447")) == LINK_MESSAGE_BYTES
    router = router_config(None, ["tcp/127.0.0.1:7447"], [], True)
    assert _limit(router) == LINK_MESSAGE_BYTES and _filters(router) == request_filters()
    assert LINK_MESSAGE_BYTES < 1 << 30  # zenoh's own default would let a 1 GB request through


def test_a_message_over_its_limit_is_refused_by_the_sender_with_a_code():
    model = WorldModelMsg(robot="husky1", objects=[], robot_pose=[0, 0, 0], warnings=["x" * 1000] * (MAX_MESSAGE_BYTES // 1000))
    with pytest.raises(MessageTooLarge) as e:
        encode(model)
    assert e.value.code == "too_large" and str(MAX_MESSAGE_BYTES) in str(e.value)


def _bare(ep: str):
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("connect/endpoints", json.dumps([ep]))
    c.insert_json5("scouting/multicast/enabled", "false")
    return c


def _answers(session, payload: bytes, timeout: float) -> list[str]:
    out = []
    for r in session.get("nlu/nlu1/instruct", payload=payload, timeout=timeout):
        if r.ok is not None:
            out.append("ok")
        else:
            try:
                out.append(decode(r.err.payload.to_bytes(), ErrorMsg).code)
            except Exception:
                out.append("zenoh:" + r.err.payload.to_bytes()[:20].decode(errors="replace"))
    return out


def _instruct(chars: int) -> bytes:
    return msgpack.packb({"schema": InstructRequest.SCHEMA, "robot": "husky1", "text": "x" * chars})


def test_oversized_requests_never_reach_the_service_and_large_observations_still_pass():
    """Fails when the router lets a request over the filter's bound, or a 50 MB message, through:
    the NLU then answers it (``bad_request``) instead of never seeing it; or a command over the
    bound reaches the robot."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    hostile, filtered = _instruct(50_000_000), _instruct(REQUEST_FILTER_BYTES + 1000)
    over = _instruct(REQUEST_FILTER_BYTES - 1000)  # over the request's limit, under the filter's: a code
    with RouterProcess(["--listen", ep, "--no-shm"]), \
            ChildProcess(nlu_cmd(ep), name="nlu", env=child_env()) as nlu, \
            zenoh.open(_bare(ep)) as attacker, open_session(ep) as robot, open_session(ep) as worker:
        time.sleep(0.5)
        assert _answers(attacker, over, 5.0) == ["bad_request"]
        idle, lines = rss_mb(nlu.pid), len(nlu.output)
        t0 = time.monotonic()
        answers = _answers(attacker, filtered, 5.0)
        assert answers == [], f"a request over the filter's bound reached the service: {answers}"
        assert time.monotonic() - t0 < 4.0  # the get ends when the router drops it, not at its timeout
        answers = _answers(attacker, hostile, 2.0)  # over the link's bound: dropped on receipt, the get times out
        assert answers in ([], ["zenoh:Timeout"]), f"the 50 MB request reached the service: {answers}"
        assert rss_mb(nlu.pid) < 1.1 * idle
        time.sleep(0.3)
        new = list(nlu.output)[lines:]
        assert not [line for line in new if "exceeds" in line], f"the service saw the oversized requests: {new}"
        assert _answers(attacker, over, 5.0) == ["bad_request"]  # the link and the service are still there
        # the largest legitimate message (a 1920x1080 RGB-D frame of noise is 6.0 MB) passes, with room
        got, commands = [], []
        worker.declare_subscriber("robots/husky1/rgbd/kitchen", lambda s: got.append(len(s.payload.to_bytes())))
        robot.declare_subscriber("robots/husky1/cmd", lambda s: commands.append(len(s.payload.to_bytes())))
        time.sleep(0.3)
        for n in (REQUEST_FILTER_BYTES + 1000, 1000):
            attacker.put("robots/husky1/cmd", bytes(n), congestion_control=zenoh.CongestionControl.BLOCK)
        deadline = time.monotonic() + 5
        while not commands and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.2)
        assert commands == [1000], "a command over the bound reached the robot"
        big = MAX_MESSAGE_BYTES - 1024
        robot.put("robots/husky1/rgbd/kitchen", bytes(big), congestion_control=zenoh.CongestionControl.BLOCK,
                  attachment=b"a" * 200)
        deadline = time.monotonic() + 10
        while not got and time.monotonic() < deadline:
            time.sleep(0.05)
        assert got == [big]


def test_a_stored_observation_over_the_limit_is_refused_with_a_code_not_dropped_unseen(tmp_path):
    """The transport would drop a reply over LINK_MESSAGE_BYTES without a word: the store says
    ``too_large`` for such a record instead (``encode`` refuses a message over MAX_MESSAGE_BYTES),
    and serves the rest. Fails without that check: the get ends with the small frame only, and no
    error says a frame is missing."""
    from robot_agent.recording.store import ObservationStore
    from robot_agent.service import RobotService
    from tests.test_store import rgbd

    log = tmp_path / "husky1.mcap"
    with ObservationStore(log, "husky1") as st:
        st.append(rgbd(0))
        st.append(rgbd(1).model_copy(update={"color_jpeg": bytes(LINK_MESSAGE_BYTES)}))  # no camera sends this
    ep = f"tcp/127.0.0.1:{free_port()}"
    store = ObservationStore(log, read_only=True)
    with RouterProcess(["--listen", ep, "--no-shm"]), open_session(ep) as robot, open_session(ep) as worker, \
            RobotService(robot, "husky1", store, live=False):
        time.sleep(0.3)
        ok, codes = [], []
        for r in worker.get("robots/husky1/obs/kitchen/rgbd/*", timeout=10.0):
            if r.ok is not None:
                ok.append(str(r.ok.key_expr))
            else:
                codes.append(decode(r.err.payload.to_bytes(), ErrorMsg).code)
    store.close()
    assert ok == ["robots/husky1/obs/kitchen/rgbd/000000"] and codes == ["too_large"], (ok, codes)
