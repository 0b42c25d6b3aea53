"""A failure is never an answer (issue 29): an instruction grounded in a partial world model
(frames the store had did not make it into the model) fails with the code ``partial`` instead
of answering "no X" or "the nearest X" from what arrived, unless the request allows a partial
answer, which then says how many frames it lacks. The NLU service is the real one (its models,
its pipeline); the world model stands in for perception."""
import pytest

from nlu_server.instruction import InstructionFailed
from nlu_server.nlu import NLU
from nlu_server.service import NLUService, ServiceSettings
from shared.messages import InstructRequest
from tests.nlu_worlds import kitchen_office_world


class _Session:
    """No store, no robot: the place map is absent and puts go nowhere."""

    def get(self, *a, **kw):
        return []

    def put(self, key, payload, **kw):
        pass

    def liveliness(self):
        return self  # no tokens either


@pytest.fixture(scope="module")
def service():
    svc = NLUService(_Session(), ServiceSettings(), NLU.load())
    svc.robot_alive = lambda robot: True
    return svc


def _world(missing: int):
    w = kitchen_office_world()
    w.frames, w.frames_missing = 40, missing
    w.warnings = [f"partial world model: {missing} of the store's frames for this request are missing"] if missing else []
    return w


@pytest.mark.parametrize("text", ["go to the nearest cup", "go to the umbrella in the kitchen"])
def test_a_partial_world_model_is_not_answered_from(service, text):
    service.perceive = lambda robot, z, p, timeout, request_id="": _world(3)
    with pytest.raises(InstructionFailed) as e:
        service.handle(InstructRequest(text=text, robot="husky1"))
    assert e.value.code == "partial" and "3 of the store's frames" in str(e.value)


def test_a_partial_answer_when_asked_says_what_it_lacks(service):
    service.perceive = lambda robot, z, p, timeout, request_id="": _world(3)
    res = service.handle(InstructRequest(text="go to the nearest cup", robot="husky1", dry_run=True, allow_partial=True))
    assert res.command is not None and res.frames_missing == 3
    assert any("partial world model" in w for w in res.warnings)


def test_a_whole_world_model_answers_as_before(service):
    service.perceive = lambda robot, z, p, timeout, request_id="": _world(0)
    res = service.handle(InstructRequest(text="go to the umbrella in the kitchen", robot="husky1", dry_run=True))
    assert res.command is None and res.no_match and res.frames_missing == 0


def test_a_plan_longer_than_a_command_may_be_is_refused_with_a_code():
    """17 goals in one instruction: a plan has at most MAX_PLAN_STEPS steps (the robot would refuse
    the command), so the NLU says so instead of failing inside (internal)."""
    from nlu_server.instruction import command_from
    from shared.messages import MAX_PLAN_STEPS

    step = {"action": "navigate", "place": "kitchen"}
    assert len(command_from({"action": "plan", "steps": [step] * MAX_PLAN_STEPS}, "husky1").steps) == MAX_PLAN_STEPS
    with pytest.raises(InstructionFailed) as e:
        command_from({"action": "plan", "steps": [step] * (MAX_PLAN_STEPS + 1)}, "husky1")
    assert e.value.code == "too_many_steps"


def _log_with_a_damaged_chunk(tmp_path):
    """A real MCAP log of the store's writer, a chunk per frame (kitchen 0-5, office 6-11), whose
    kitchen frame 3's chunk has one flipped bit before the store opens it."""
    from robot_agent.recording.store import ObservationStore
    from tests.test_store import rgbd

    log = tmp_path / "husky1.mcap"
    with ObservationStore(log, "husky1", chunk_seconds=60) as st:
        for seq in range(12):
            st.append(rgbd(seq, "kitchen" if seq < 6 else "office"))
            st.flush()  # a chunk per frame
    st = ObservationStore(log, read_only=True)
    chunk = next(e for e in st.entries if e.seq == 3).parts["meta"][1]
    st.close()
    data = bytearray(log.read_bytes())
    data[chunk + 60] ^= 0x10
    log.write_bytes(bytes(data))
    return log


def test_a_chunk_damaged_at_rest_is_known_by_its_neighbours_and_indexes(tmp_path):
    from robot_agent.recording.store import ObservationStore

    st = ObservationStore(_log_with_a_damaged_chunk(tmp_path), read_only=True)
    assert st.damaged_chunks == 1 and len(st.lost) == 1
    lost = st.lost[0]
    assert lost.count("rgbd") == 1 and lost.count("scan") == 0 and lost.scenes == {"kitchen"}
    stamps = {e.seq: e.stamp for e in st.entries}
    assert (lost.t0, lost.t1) == (stamps[2], stamps[4])
    assert st.lost_for("husky1", "rgbd", lambda scene: scene == "kitchen") == [lost]
    assert st.lost_for("husky1", "rgbd", lambda scene: scene == "office") == []
    assert st.lost_for("husky1", "rgbd", lambda scene: True, (stamps[5], stamps[9])) == []
    st.close()


def test_a_world_model_covering_frames_lost_to_damage_at_rest_is_partial(tmp_path):
    """Damage at rest costs the chunks it touches, whose observations the store lists nowhere: the
    store answers a get that covers them with a ``damaged`` error per lost frame (counted from the
    chunk's message indexes, placed by its intact neighbours), so the world model says it is
    partial, as for damage found while serving. The office's model is partial too: its frames are
    served by the places they view, and what the lost kitchen frame viewed is not known (the
    narrowing by place and time is tested on the store above)."""
    import sys

    from experiments.launch import ChildProcess, RouterProcess, free_port, worker_cmd
    from perception_worker.coordinator import request_world_model
    from shared.zenoh_config import open_session

    log = _log_with_a_damaged_chunk(tmp_path)
    oracle = tmp_path / "oracle.json"
    oracle.write_text("{}")
    ep = f"tcp/127.0.0.1:{free_port()}"
    with RouterProcess(["--listen", ep]), \
            ChildProcess([sys.executable, "-m", "robot_agent.cli", "serve-store", str(log), "--connect", ep], name="store"), \
            ChildProcess(worker_cmd(ep, "w1", f"oracle:{oracle}", 0), name="worker", ready_timeout=120), \
            open_session(ep) as s:
        kitchen = request_world_model(s, "husky1", ["kitchen"], ["detector(cup)", "pose"], 10.0, workers=["w1"])
        office = request_world_model(s, "husky1", ["office"], ["detector(cup)", "pose"], 10.0, workers=["w1"])
    assert kitchen.frames == 5 and kitchen.frames_missing == 1, (kitchen.frames, kitchen.frames_missing)
    assert any("partial world model" in w for w in kitchen.warnings), kitchen.warnings
    assert any("lost 1 chunk(s) of its log to damage" in w for w in kitchen.warnings), kitchen.warnings
    assert office.frames == 6 and office.frames_missing == 1, (office.frames, office.frames_missing)


def test_a_session_its_router_no_longer_answers_is_told_connection_lost_not_unknown_robot():
    """Issue 29's stale route (reproduced with benchmarks/bench_restart.py --freeze: after the base
    router hung past the lease, a session stayed linked and got no reply to anything, new sessions
    everything): the worker must not answer "unknown robot" (or an empty store) from such a session.
    Here the router is hung (SIGSTOP) while the worker asks: linked, nothing answers, not even the
    router's ping. Fails without the worker's ping check (``unknown_robot``)."""
    import os
    import signal

    from experiments.launch import RouterProcess, free_port
    from perception_worker.service import BuildError, PerceptionWorker, WorkerSettings
    from shared.messages import BuildRequest
    from shared.zenoh_config import open_session

    ep = f"tcp/127.0.0.1:{free_port()}"
    with RouterProcess(["--listen", ep]) as router, open_session(ep) as ws:
        worker = PerceptionWorker(ws, WorkerSettings(name="wstale", processes=0, robot_timeout_s=1.0))
        try:
            assert worker.router.answered.wait(5.0)
            req = BuildRequest(robot="husky1", scenes=["kitchen"], classifiers=["detector(cup)", "pose"], timeout_s=5)
            with pytest.raises(BuildError) as e:
                worker.build(req)
            assert e.value.code == "unknown_robot"  # its router answers: the robot is truly absent
            os.killpg(os.getpgid(router.pid), signal.SIGSTOP)
            try:
                with pytest.raises(BuildError) as e:
                    worker.build(req)
            finally:
                os.killpg(os.getpgid(router.pid), signal.SIGCONT)
            assert e.value.code == "connection_lost" and "answers nothing" in str(e.value), (e.value.code, str(e.value))
        finally:
            worker.runner.close()


def test_the_nlu_tells_a_stale_session_apart_from_an_absent_robot():
    """The same for the NLU service: while its router is hung, "robot absent" would not be true of the
    robot (issue 29: during the ~20 s before a stale session is reopened the NLU said robot_absent).
    Fails without the NLU's router check (``robot_absent``)."""
    import os
    import signal

    from experiments.launch import RouterProcess, free_port
    from nlu_server.instruction import InstructionFailed
    from nlu_server.service import NLUService, ServiceSettings
    from shared.zenoh_config import open_session

    ep = f"tcp/127.0.0.1:{free_port()}"
    with RouterProcess(["--listen", ep]) as router, open_session(ep) as s:
        svc = NLUService(s, ServiceSettings(name="nstale", robot_timeout_s=1.0))
        assert svc.router.answered.wait(5.0)
        with pytest.raises(InstructionFailed) as e:
            svc._check_robot("husky1")
        assert e.value.code == "robot_absent"  # its router answers: the robot is truly absent
        os.killpg(os.getpgid(router.pid), signal.SIGSTOP)
        try:
            with pytest.raises(InstructionFailed) as e:
                svc._check_robot("husky1")
        finally:
            os.killpg(os.getpgid(router.pid), signal.SIGCONT)
        assert e.value.code == "connection_lost" and "answers nothing" in str(e.value), (e.value.code, str(e.value))


def test_a_stale_session_is_reopened_with_its_service(monkeypatch):
    """The workaround: a serving session whose router (a cnlu-router, which answered its ping
    before) answers nothing for STALE_AFTER pings while linked is closed with its service and
    both are opened again. Here the router hangs (SIGSTOP) for 5 s; the worker is reopened once it
    goes on and serves again. Fails without the watch: one session, never reopened."""
    import os
    import signal
    import threading
    import time

    from experiments.launch import RouterProcess, free_port
    from perception_worker.service import PerceptionWorker, WorkerSettings
    from shared import service_loop
    from shared.messages import BuildRequest, ErrorMsg, decode, encode
    from shared.zenoh_config import open_session

    monkeypatch.setattr(service_loop, "STALE_CHECK_S", 0.3)  # a check every 0.3 s + a 1 s ping: 3 in 4 s
    ep = f"tcp/127.0.0.1:{free_port()}"
    opened, ready, stop = [], threading.Event(), threading.Event()

    def worker(session):
        opened.append(session)
        return PerceptionWorker(session, WorkerSettings(name="wwatch", processes=0, robot_timeout_s=0.5))

    with RouterProcess(["--listen", ep]) as router:
        t = threading.Thread(target=service_loop.serve_until, args=(stop, ep, worker, ready.set), daemon=True)
        t.start()
        try:
            assert ready.wait(30)
            time.sleep(1.5)  # its watch has had its router's ping answered
            os.killpg(os.getpgid(router.pid), signal.SIGSTOP)
            time.sleep(5.0)
            os.killpg(os.getpgid(router.pid), signal.SIGCONT)
            deadline = time.monotonic() + 20
            while len(opened) < 2 and time.monotonic() < deadline:
                time.sleep(0.2)
            assert len(opened) == 2, f"the worker's session was opened {len(opened)} time(s)"
            time.sleep(1.0)
            with open_session(ep) as client:
                codes = [decode(r.err.payload.to_bytes(), ErrorMsg).code for r in client.get(
                    "perception/wwatch/build", payload=encode(BuildRequest(robot="nobody")), timeout=10) if r.ok is None]
            assert codes == ["unknown_robot"], codes  # served again, from the new session
        finally:
            stop.set()
            t.join(20)
