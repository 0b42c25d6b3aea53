"""Start the system's processes as children, wait until each serves, and always tear them down.

    with RouterProcess(["--listen", "tcp/127.0.0.1:0"]) as r: ...        # one router

    with Launcher() as L:                                                 # a whole deployment
        ep = f"tcp/127.0.0.1:{free_port()}"
        L.start("router", router_cmd(ep))
        L.start("worker", worker_cmd(ep, "w1"))
        L.start("nlu", nlu_cmd(ep, "nlu1"))
        ...                                                               # Ctrl-C / SIGTERM / errors: all stopped

Each child is started with ``subprocess.Popen`` (fork+exec without a ``preexec_fn``, so it
is safe in a parent that has Zenoh sessions and threads) in its own session and process
group, so stopping it (SIGTERM to the group, SIGKILL after a grace period) also stops the
processes it spawned (frame pools). A child is ready when it prints a line starting with
``READY``; its output is kept (last lines) and can be teed to a log file. The
:class:`Launcher` stops its children in reverse order on exit, on an exception, on Ctrl-C,
and — with :meth:`Launcher.handle_signals` — on SIGTERM/SIGHUP too.
"""
from __future__ import annotations

import collections
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import IO

ROOT = Path(__file__).resolve().parent.parent
PY = sys.executable


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def process_stat(pid: int) -> tuple[int, float]:
    """(parent pid, user + system CPU seconds so far) of a process, from Linux ``/proc``
    (``OSError`` when it has exited or ``/proc`` is absent)."""
    f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return int(f[1]), (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")


def child_env(extra: dict[str, str] | None = None) -> dict[str, str]:
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}",
           "OMP_WAIT_POLICY": os.environ.get("OMP_WAIT_POLICY", "PASSIVE"), "PYTHONUNBUFFERED": "1"}
    return {**env, **(extra or {})}


class ChildProcess:
    """One child in its own process group; ready once it prints ``READY``."""

    def __init__(self, cmd: list[str], name: str = "", ready_timeout: float = 60.0, log: IO[str] | None = None,
                 ready_marker: str | None = "READY", env: dict[str, str] | None = None, keep_lines: int = 400):
        self.cmd = list(cmd)
        self.name = name or Path(cmd[0]).name
        self.ready_timeout = ready_timeout
        self.ready_marker = ready_marker
        self.log = log
        self.env = env
        self.proc: subprocess.Popen | None = None
        self.output: collections.deque[str] = collections.deque(maxlen=keep_lines)
        self._ready = threading.Event()

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc else None

    def _pump(self) -> None:
        assert self.proc and self.proc.stdout
        for line in self.proc.stdout:
            line = line.rstrip("\n")
            self.output.append(line)
            if self.log is not None:
                try:
                    self.log.write(f"[{self.name}] {line}\n")
                    self.log.flush()
                except ValueError:  # log closed during teardown
                    pass
            if self.ready_marker and line.startswith(self.ready_marker):
                self._ready.set()

    def start(self) -> "ChildProcess":
        self.proc = subprocess.Popen(self.cmd, cwd=ROOT, env=child_env(self.env), stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                     start_new_session=True)
        self._ready.clear()
        threading.Thread(target=self._pump, name=f"pump-{self.name}", daemon=True).start()
        if self.ready_marker is None:
            return self
        deadline = time.monotonic() + self.ready_timeout
        while not self._ready.wait(0.05):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                why = "exited" if self.proc.poll() is not None else f"was not ready within {self.ready_timeout:.0f} s"
                self.stop()
                raise RuntimeError(f"{self.name} ({' '.join(self.cmd[:6])} …) {why}:\n" + "\n".join(list(self.output)[-30:]))
        return self

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self, sig: int = signal.SIGTERM, grace: float = 8.0) -> int | None:
        """Signal the child's process group, SIGKILL it after ``grace`` seconds; the exit code."""
        p = self.proc
        if p is None:
            return None
        if p.poll() is None:
            try:
                os.killpg(p.pid, sig)
            except ProcessLookupError:
                pass
            try:
                p.wait(grace)
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                p.wait(5)
        # the group may still hold grandchildren (a frame pool) after the leader exited
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        if p.stdin:
            try:
                p.stdin.close()
            except OSError:
                pass
        return p.returncode

    def __enter__(self) -> "ChildProcess":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


class RouterProcess(ChildProcess):
    """``python -m deploy.router ARGS`` (``cnlu-router``)."""

    def __init__(self, args: list[str], ready_timeout: float = 20.0, **kw):
        self.args = list(args)
        super().__init__([PY, "-m", "deploy.router", *self.args], name="router", ready_timeout=ready_timeout, **kw)


# --- command lines of the system's parts --------------------------------------------------
def router_cmd(listen: str, *extra: str) -> list[str]:
    return [PY, "-m", "deploy.router", "--listen", listen, *extra]


def worker_cmd(connect: str, name: str = "w1", detector: str = "cnlu", processes: int = 1,
               cache: str | Path | None = None, *extra: str) -> list[str]:
    cmd = [PY, "-m", "perception_worker.cli", "serve", "--name", name, "--connect", connect, "--detector", detector,
           "--processes", str(processes)]
    return cmd + (["--cache", str(cache)] if cache else []) + list(extra)


def nlu_cmd(connect: str, name: str = "nlu1", *extra: str) -> list[str]:
    return [PY, "-m", "nlu_server.cli", "serve", "--name", name, "--connect", connect, *extra]


def agent_cmd(connect: str, site: str = "site1", *extra: str) -> list[str]:
    return [PY, "-m", "robot_agent.cli", "sim", "--site", site, "--connect", connect, *extra]


class Launcher:
    """A set of children stopped together, last started first, whatever happens."""

    def __init__(self, log: IO[str] | None = None):
        self.log = log
        self.children: list[ChildProcess] = []
        self._old_handlers: dict[int, object] = {}

    def start(self, name: str, cmd: list[str], ready_timeout: float = 60.0, ready_marker: str | None = "READY",
              env: dict[str, str] | None = None) -> ChildProcess:
        c = ChildProcess(cmd, name=name, ready_timeout=ready_timeout, log=self.log, ready_marker=ready_marker, env=env)
        self.children.append(c)  # registered before starting: a half-started child is stopped too
        c.start()
        return c

    def __getitem__(self, name: str) -> ChildProcess:
        return next(c for c in self.children if c.name == name)

    def stop(self, name: str) -> None:
        self[name].stop()

    def stop_all(self) -> None:
        for c in reversed(self.children):
            c.stop()

    def handle_signals(self) -> "Launcher":
        """Turn SIGTERM/SIGHUP into KeyboardInterrupt in the main thread (Ctrl-C already is one)."""
        def raise_interrupt(signum, frame):
            raise KeyboardInterrupt(f"signal {signum}")
        for sig in (signal.SIGTERM, signal.SIGHUP):
            self._old_handlers[sig] = signal.signal(sig, raise_interrupt)
        return self

    def __enter__(self) -> "Launcher":
        return self

    def __exit__(self, *exc) -> None:
        # a second Ctrl-C while tearing down must not leave children behind
        old_int = signal.signal(signal.SIGINT, signal.SIG_IGN) if threading.current_thread() is threading.main_thread() else None
        try:
            self.stop_all()
        finally:
            if old_int is not None:
                signal.signal(signal.SIGINT, old_int)
            for sig, h in self._old_handlers.items():
                signal.signal(sig, h)
