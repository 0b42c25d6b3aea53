"""Errors that say what happened, and the robot's own command checks.

- the robot executor refuses a command that names an unknown class, lies outside the site or
  is too far, whatever the transport let through (robot_agent/command_checks.py);
- the instruction client tells apart no service, a lost connection, a timeout and bad input,
  with distinct documented exit codes (nlu_server/instruct_cli.py), over a real router."""

import json
import math
import queue
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from robot_agent.command_checks import check_command
from robot_agent.executor import Executor
from shared.geometry import Pose2D
from shared.messages import Command, Target

ROOT = Path(__file__).resolve().parent.parent
PY = sys.executable
SITE = (-1.0, -1.0, 19.0, 9.0)  # (xmin, ymin, xmax, ymax)


def _cmd(x, y, cls="cup", z=0.4, **kw):
    return Command(id="c1", robot="husky1", target=Target(id="o1", cls=cls, center=[x, y, z], **kw))


@pytest.mark.parametrize(
    "cmd, why",
    [
        (_cmd(3, 4, cls="rocket"), "unknown class"),
        (_cmd(3, 4, color="ultraviolet"), "unknown colour"),
        (_cmd(3, 4, scene="moon_base"), "unknown scene"),
        (_cmd(float("nan"), 4), "non-finite"),
        (_cmd(1e308, 4), "outside the site"),
        (_cmd(25, 4), "outside the site"),
        (_cmd(3, 4, z=80), "above the floor"),
    ],
)
def test_command_checks_refuse_what_the_robot_must_not_do(cmd, why):
    assert why in (check_command(cmd, Pose2D(0, 0, 0), SITE) or "")


def test_command_checks_accept_a_sane_command_and_bound_the_trip():
    assert check_command(_cmd(3, 4), Pose2D(0, 0, 0), SITE) is None
    assert check_command(Command(id="s", robot="husky1", action="stop"), Pose2D(0, 0, 0), SITE) is None
    far = check_command(_cmd(150, 0), Pose2D(0, 0, 0), None)  # no site bounds: the trip length still bounded
    assert far is None  # 150 m < 200 m
    assert "more than" in check_command(_cmd(250, 0), Pose2D(0, 0, 0), None)
    assert "more than" in check_command(_cmd(3, 4), Pose2D(0, 0, 0), SITE, max_distance=2.0)


def test_the_executor_does_not_move_for_a_refused_command():
    pose = [Pose2D(1.0, 1.0, 0.0)]
    statuses: queue.Queue = queue.Queue()
    ex = Executor("husky1", lambda: pose[0], lambda p: pose.__setitem__(0, p), statuses.put, rate=50.0, bounds=SITE)
    try:
        ex.submit(_cmd(3, 4, cls="rocket"))
        st = statuses.get(timeout=10)
        assert st.state == "failed" and st.message.startswith("refused:") and "unknown class" in st.message
        ex.submit(Command(id="c2", robot="husky1", target=Target(id="o2", cls="cup", center=[3.0, 1.0, 0.4])))
        states = []
        while not states or states[-1] not in ("arrived", "failed"):
            states.append(statuses.get(timeout=20).state)
        assert states[0] == "accepted" and states[-1] == "arrived"
    finally:
        ex.close()
    assert math.hypot(pose[0].x - 1.0, pose[0].y - 1.0) > 1.0  # the sane command moved it; the refused one did not


# ---- the instruction client's errors, over a real router --------------------------------
zenoh = pytest.importorskip("zenoh")

from experiments.launch import RouterProcess, child_env, free_port
from nlu_server.client import InstructError, alive_services, send_instruction
from nlu_server.instruct_cli import EXIT_CODES
from shared.zenoh_config import TlsFiles, open_session

PLAIN = TlsFiles()


def _code(fn) -> tuple[str, float]:
    t0 = time.monotonic()
    with pytest.raises(InstructError) as e:
        fn()
    return e.value.code, time.monotonic() - t0


def test_no_service_timeout_and_lost_connection_are_told_apart():
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = RouterProcess(["--listen", ep]).start()
    try:
        with open_session(ep, tls=PLAIN) as s, open_session(ep, tls=PLAIN) as slow:
            code, _ = _code(lambda: send_instruction(s, "go to the cup", "husky1", timeout=1.0))
            assert code == "no_service"
            # a service that is alive but never answers: a timeout (still connected), after timeout + margin
            token = slow.liveliness().declare_token("nlu/slow/alive")  # kept: a dropped token is undeclared
            held: list = []
            slow.declare_queryable("nlu/slow/instruct", held.append)  # keeps the query, never replies
            deadline = time.monotonic() + 5
            while alive_services(s) != ["slow"]:  # the token reaches the router asynchronously
                assert time.monotonic() < deadline, "the liveliness token never arrived"
                time.sleep(0.1)
            code, took = _code(lambda: send_instruction(s, "go to the cup", "husky1", timeout=0.5))
            assert code == "timeout" and 3.0 < took < 6.0, (code, took)
            # the router goes away while the request waits: "connection_lost", quickly, not a timeout
            threading.Timer(1.0, router.stop).start()
            code, took = _code(lambda: send_instruction(s, "go to the cup", "husky1", service="slow", timeout=20.0))
            assert code == "connection_lost" and took < 8.0, (code, took)
            held.clear()
            token.undeclare()
    finally:
        router.stop()


@pytest.mark.parametrize(
    "args, code",
    [
        (["go to the cup", "--robot", "a/b"], "bad_request"),
        ([b"go to the \xff cup".decode("utf-8", "surrogateescape")], "bad_request"),
        (["   "], "bad_request"),
    ],
)
def test_instruct_rejects_bad_input_with_its_exit_code_and_no_traceback(args, code):
    r = subprocess.run(
        [PY, "-m", "nlu_server.instruct_cli", *args, "--connect", "tcp/127.0.0.1:1"],
        cwd=ROOT,
        env=child_env(),
        capture_output=True,
        timeout=60,
        check=False,
    )
    err = r.stderr.decode(errors="replace")
    assert r.returncode == EXIT_CODES[code] == 2 and code in err and "Traceback" not in err, err


def test_instruct_exit_codes_are_distinct_and_documented():
    import nlu_server.instruct_cli as cli

    assert len(set(EXIT_CODES.values())) == len(EXIT_CODES)
    for name, rc in EXIT_CODES.items():
        if rc:
            assert f"    {rc}  " in cli.__doc__, name
    r = subprocess.run(
        [PY, "-m", "nlu_server.instruct_cli", "go to the cup", "--json", "--connect", f"tcp/127.0.0.1:{free_port()}"],
        cwd=ROOT,
        env=child_env(),
        capture_output=True,
        text=True,
        check=False,
        timeout=60,
    )
    assert r.returncode == EXIT_CODES["no_router"] and json.loads(r.stdout)["error"] == "no_router"
