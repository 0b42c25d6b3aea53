"""Bounded requests (issue 29): how fast each service refuses an over-limit request, and how much
memory the worst request it still accepts costs it, against its idle figure.

Real processes on loopback: a router, a stand-in store (``deploy.probe store``, synthetic frames
in every scene label), one perception worker (oracle detector: the fetch, decode and fusion are
real, there is nothing to detect) and the NLU service. The robot's command path (decode, checks,
the executor's refusal) is measured in this process: a :class:`robot_agent.service.CommandService`
with the simulated executor on the same router (its RSS is this process's).

Over-limit requests (each must be refused with a code, within 50 ms): the issue's ``scenes`` =
"hallway" × 1000, a 20 000-step plan, the place ``../../etc/passwd``, a 2 MB instruction, a
100-character robot name, and requests just under the routers' request filter
(``REQUEST_FILTER_BYTES``, 128 KiB: the largest over-limit request that reaches a service).
Requests over the filter (16 MB) and over the transport's message limit (50 MB,
``LINK_MESSAGE_BYTES``) never reach the service: ``dropped by the router``; the time printed for
them is when the sender's get ended (the filter ends it at once; a message over the link's limit
is dropped on receipt, unrouted, and the get ends at its timeout, 2 s here). Worst accepted: every scene label and every classifier
(B) with 16-entry lists and 64-character ids; an 8-goal plan of 36 words (the longest instruction the
NLU takes: 40 words, 600 characters); a 16-step plan.

    python benchmarks/bench_bounds.py [--repeat 5] [--json out.json]

Prints per request: accepted or the code, median time to the answer (ms), the service's RSS
(MB; with its frame processes) before and after, and after/idle.
"""
from __future__ import annotations

import json
import os
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Annotated

import msgpack
import typer

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from shared.zenoh_config import REQUEST_FILTER_BYTES

app = typer.Typer(add_completion=False, help=__doc__)


def rss_mb(pid: int) -> float:
    """Resident memory of ``pid`` and its children (a worker's frame processes), MB."""
    total, todo = 0, [pid]
    while todo:
        p = todo.pop()
        try:
            for line in Path(f"/proc/{p}/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    total += int(line.split()[1])
            for task in Path(f"/proc/{p}/task").iterdir():
                todo += [int(c) for c in (task / "children").read_text().split()]
        except (FileNotFoundError, ProcessLookupError):
            continue
    return total / 1024


def raw(schema: str, **body) -> bytes:
    return msgpack.packb({"schema": schema, **body}, use_bin_type=True)


DROPPED = "dropped by the router"


def ask(session, key: str, payload: bytes, timeout: float = 30.0) -> tuple[str, float]:
    """``ok`` or the error code, and the seconds to the answer."""
    from shared.messages import ErrorMsg, decode

    t0 = time.perf_counter()
    for r in session.get(key, payload=payload, timeout=timeout):
        dt = time.perf_counter() - t0
        if r.ok is not None:
            return "ok", dt
        try:
            return decode(r.err.payload.to_bytes(), ErrorMsg).code, dt
        except Exception:
            return DROPPED if len(payload) > REQUEST_FILTER_BYTES else r.err.payload.to_bytes()[:40].decode(errors="replace"), dt
    return DROPPED if len(payload) > REQUEST_FILTER_BYTES else "no answer", time.perf_counter() - t0


def command_path(session, robot: str = "husky1"):
    """A robot's command subscriber and executor on ``session``; returns (service, statuses)."""
    from robot_agent.executor import Executor
    from robot_agent.service import CommandService
    from shared.geometry import Pose2D

    pose = [Pose2D(0.0, 0.0, 0.0)]
    statuses: list = []
    got = threading.Event()

    def factory(report):
        return Executor(robot, lambda: pose[0], lambda p: pose.__setitem__(0, p), report, rate=0,
                        bounds=(-50.0, -50.0, 50.0, 50.0))

    svc = CommandService(session, robot, factory)
    sub = session.declare_subscriber(f"robots/{robot}/status", lambda s: (statuses.append(s.payload.to_bytes()), got.set()))
    return svc, sub, statuses, got


def command(pub, statuses, got, payload: bytes, timeout: float = 5.0) -> tuple[str, float]:
    from shared.messages import Status, decode

    statuses.clear()
    got.clear()
    t0 = time.perf_counter()
    pub.put("robots/husky1/cmd", payload)
    if not got.wait(timeout):
        return DROPPED if len(payload) > REQUEST_FILTER_BYTES else "no status", time.perf_counter() - t0
    st = decode(statuses[0], Status)
    return ("failed: " + st.message[:30]) if st.state == "failed" else st.state, time.perf_counter() - t0


@app.command()
def main(repeat: Annotated[int, typer.Option(help="tries per request (medians)")] = 5,
         json_out: Annotated[Path | None, typer.Option("--json", help="write the rows here")] = None) -> None:
    """Refusal times and memory of the worst accepted request, per service."""
    from experiments.launch import ChildProcess, RouterProcess, child_env, free_port
    from shared.messages import BuildRequest, Command, InstructRequest
    from shared.vocabulary import SCENE_LABELS
    from shared.zenoh_config import open_session

    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    ep = f"tcp/127.0.0.1:{free_port()}"
    dropped_timeout = 2.0  # a request the transport drops is answered by nothing: the sender's get ends here
    py, env = sys.executable, child_env()
    target = {"id": "cup_1", "cls": "cup", "center": [1.0, 1.0, 0.5]}
    step = {"action": "navigate", "place": "kitchen"}
    labels = [*SCENE_LABELS, "unknown"]
    under = "x" * (REQUEST_FILTER_BYTES - 1024)  # the largest request the routers still deliver
    big = "x" * 16_000_000  # over the filter, under the link's limit
    build = {
        "over: scenes = hallway x 1000": raw(BuildRequest.SCHEMA, robot="husky1", scenes=["hallway"] * 1000),
        "over: a 50 MB request id": raw(BuildRequest.SCHEMA, robot="husky1", request_id="x" * 50_000_000),
        "over: a 16 MB request id": raw(BuildRequest.SCHEMA, robot="husky1", request_id=big),
        "over: a 127 KB request id (under the filter)": raw(BuildRequest.SCHEMA, robot="husky1", request_id=under),
        "over: a 100-character robot": raw(BuildRequest.SCHEMA, robot="r" * 100),
        "worst accepted: 16 labels (9 distinct), B": raw(BuildRequest.SCHEMA, robot="husky1",
                                                         scenes=(labels * 2)[:16], request_id="x" * 64),
    }
    instruct = {
        "over: a 2 MB instruction": raw(InstructRequest.SCHEMA, robot="husky1", text="go to the cup " * 150_000),
        "over: a 50 MB instruction": raw(InstructRequest.SCHEMA, robot="husky1", text="x" * 50_000_000),
        "over: a 16 MB instruction": raw(InstructRequest.SCHEMA, robot="husky1", text=big),
        "over: a 127 KB instruction (under the filter)": raw(InstructRequest.SCHEMA, robot="husky1", text=under),
        "over: a 100-character robot": raw(InstructRequest.SCHEMA, robot="r" * 100, text="go to the cup"),
        # (2000 characters of text would be refused: an instruction has at most 600 characters and 40 words)
        "worst accepted: an 8-goal plan (36 words)": raw(
            InstructRequest.SCHEMA, robot="husky1", dry_run=True, timeout_s=20,
            text="go to the kitchen, then the lab, then the office, then the hallway, then the storage room, then the "
                 "conference room, then the kitchen, then the lab"),
    }
    commands = {
        "over: a 50 MB command id": raw(Command.SCHEMA, id="x" * 50_000_000, robot="husky1", target=target),
        "over: a 16 MB command id": raw(Command.SCHEMA, id=big, robot="husky1", target=target),
        "over: a 127 KB command id (under the filter)": raw(Command.SCHEMA, id=under, robot="husky1", target=target),
        "over: a 20 000-step plan": raw(Command.SCHEMA, id="c1", robot="husky1", action="plan", steps=[step] * 20_000),
        "over: the place ../../etc/passwd": raw(Command.SCHEMA, id="c1", robot="husky1", place="../../etc/passwd"),
        "worst accepted: a 16-step plan": raw(Command.SCHEMA, id="c" * 64, robot="husky1", action="plan",
                                              steps=[step] * 16),
    }
    rows = []
    with tempfile.TemporaryDirectory() as d, \
            RouterProcess(["--listen", ep, "--no-shm"], env=env), \
            ChildProcess([py, "-m", "deploy.probe", "store", "--connect", ep, "--per-scene", "8", "--duration", "100000",
                          *[a for s in SCENE_LABELS for a in ("--scene", s)]],
                         name="store", ready_marker='{"event": "ready"', env=env):
        oracle = Path(d) / "oracle.json"
        oracle.write_text("{}")
        with ChildProcess([py, "-m", "perception_worker.cli", "serve", "--name", "w1", "--connect", ep, "--detector",
                           f"oracle:{oracle}", "--processes", "1"], name="worker", ready_timeout=120, env=env) as worker, \
                ChildProcess([py, "-m", "nlu_server.cli", "serve", "--name", "nlu1", "--connect", ep], name="nlu",
                             ready_timeout=120, env=env) as nlu, \
                open_session(ep) as session, open_session(ep) as robot_session:
            svc, sub, statuses, got = command_path(robot_session)
            time.sleep(1.0)
            for service, proc, requests, send in (
                    ("perception worker", worker, build, lambda p: ask(session, "perception/w1/build", p, timeout=dropped_timeout if len(p) > REQUEST_FILTER_BYTES else 30.0)),
                    ("NLU service", nlu, instruct, lambda p: ask(session, "nlu/nlu1/instruct", p, timeout=dropped_timeout if len(p) > REQUEST_FILTER_BYTES else 30.0)),
                    ("robot command path (this process)", None, commands, lambda p: command(session, statuses, got, p,
                                                                             timeout=dropped_timeout if len(p) > REQUEST_FILTER_BYTES else 5.0))):
                pid = proc.pid if proc is not None else os.getpid()
                send(next(iter(requests.values())))  # warm-up (first-use allocations)
                idle = rss_mb(pid)
                for what, payload in requests.items():
                    answers, times = [], []
                    for _ in range(repeat):
                        a, t = send(payload)
                        answers.append(a)
                        times.append(t)
                    after = rss_mb(pid)
                    rows.append({"service": service, "request": what, "answer": answers[-1],
                                 "median_ms": round(1000 * statistics.median(times), 1), "rss_idle_mb": round(idle, 1),
                                 "rss_after_mb": round(after, 1), "ratio": round(after / idle, 2)})
                    r = rows[-1]
                    ms = f"{r['median_ms']:.1f}"
                    print(f"{service:34s} {what:44s} {r['answer'][:28]:28s} {ms:>8s} ms "
                          f"{idle:7.1f} → {after:7.1f} MB ({r['ratio']:.2f}×)", flush=True)
            sub.undeclare()
            svc.close()
    if json_out:
        json_out.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    app()
