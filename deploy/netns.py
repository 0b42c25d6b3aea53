"""``cnlu-netns``: the multi-host deployment on one Linux machine, one network namespace per host.

    robot  ──uplink (10.77.1.0/24, optional tc tbf limit)──  base  ──10.77.2.0/24──  compute
     robot router + robot agent                     base router  └──10.77.3.0/24──  client
                                                                  perception workers, NLU service;
                                                                  the instruction client on `client`

Hosts reach each other only over veth links (addresses exist only inside the namespaces); the
routers run with shared memory off (``/dev/shm`` would otherwise cross namespaces); multicast
scouting is off, so nothing is found except through the configured links. ``{router}`` in a
command is the endpoint of the host's router: the robot router (over loopback) on ``robot``,
the base router everywhere else.

    cnlu-netns up [--uplink-rate 2mbit]        bring the hosts and links up (stay up)
    cnlu-netns exec robot -- ip addr           run one command on a host
    cnlu-netns run-demo [--cmd HOST[&]:CMD]... up, routers, the commands, and down again
    cnlu-netns down                            remove everything this tag created

Needs root (``ip netns``). Everything created carries the prefix ``cnlu-<tag>-``, and only
that is ever removed.
"""
from __future__ import annotations

import atexit
import json
import os
import shlex
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Optional

import typer

ROOT = Path(__file__).resolve().parent.parent
HOSTS = ("robot", "base", "compute", "client")
PORT = 7447


@dataclass(frozen=True)
class Link:
    """A veth pair between two hosts; ``a`` holds ``<net>.1``, ``b`` holds ``<net>.2``."""
    a: str
    b: str
    ifname_a: str
    ifname_b: str
    net: str  # first three octets

    @property
    def addr_a(self) -> str:
        return f"{self.net}.1"

    @property
    def addr_b(self) -> str:
        return f"{self.net}.2"


LINKS = (
    Link("robot", "base", "uplink", "uplink", "10.77.1"),
    Link("base", "compute", "compute", "base", "10.77.2"),
    Link("base", "client", "client", "base", "10.77.3"),
)
UPLINK = LINKS[0]

#: address of the base router as seen from each host, and of the robot router from the robot
ROUTER_ADDR = {"robot": "127.0.0.1", "base": "127.0.0.1", "compute": LINKS[1].addr_a, "client": LINKS[2].addr_a}
BASE_ADDR_FROM_ROBOT = UPLINK.addr_b


class NetnsError(RuntimeError):
    pass


def netns_available() -> str | None:
    """``None`` when namespaces can be used here, else the reason they cannot."""
    if sys.platform != "linux":
        return "network namespaces need Linux"
    if os.geteuid() != 0:
        return "network namespaces need root (run as root to include the multi-host tests)"
    if not shutil.which("ip"):
        return "the `ip` command (iproute2) is missing"
    probe = f"cnlu-probe{os.getpid()}"
    r = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if r.returncode != 0:
        return f"`ip netns add` failed: {r.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


def _run(*argv: str, check: bool = True) -> subprocess.CompletedProcess:
    r = subprocess.run(list(argv), capture_output=True, text=True)
    if check and r.returncode != 0:
        raise NetnsError(f"{' '.join(argv)}: {r.stderr.strip() or r.stdout.strip()}")
    return r


@dataclass
class Topology:
    """The four hosts and three links; a context manager that always tears down what it made."""
    tag: str = "demo"
    uplink_rate: Optional[str] = None  # tc rate, e.g. "2mbit"
    procs: list["Proc"] = field(default_factory=list)

    def ns(self, host: str) -> str:
        if host not in HOSTS:
            raise NetnsError(f"unknown host {host!r}; hosts are {', '.join(HOSTS)}")
        return f"cnlu-{self.tag}-{host}"

    def router_endpoint(self, host: str, proto: str = "tcp") -> str:
        return f"{proto}/{ROUTER_ADDR[host]}:{PORT}"

    # ---- bring up / tear down -------------------------------------------------------------
    def up(self) -> "Topology":
        existing = set(_run("ip", "netns", "list").stdout.split())
        clash = [self.ns(h) for h in HOSTS if self.ns(h) in existing]
        if clash:
            raise NetnsError(f"namespaces already exist: {', '.join(clash)} (cnlu-netns down --tag {self.tag})")
        try:
            for h in HOSTS:
                _run("ip", "netns", "add", self.ns(h))
                _run("ip", "-n", self.ns(h), "link", "set", "lo", "up")
            for ln in LINKS:
                _run("ip", "link", "add", ln.ifname_a, "netns", self.ns(ln.a), "type", "veth",
                     "peer", "name", ln.ifname_b, "netns", self.ns(ln.b))
                for host, ifname, addr in ((ln.a, ln.ifname_a, ln.addr_a), (ln.b, ln.ifname_b, ln.addr_b)):
                    _run("ip", "-n", self.ns(host), "addr", "add", f"{addr}/24", "dev", ifname)
                    _run("ip", "-n", self.ns(host), "link", "set", ifname, "up")
            if self.uplink_rate:
                self.limit_uplink(self.uplink_rate)
        except Exception:
            self.down()
            raise
        return self

    def limit_uplink(self, rate: str) -> None:
        """Token-bucket limit on both ends of the robot uplink (``tc tbf``; netem is not available)."""
        for host in (UPLINK.a, UPLINK.b):
            _run("tc", "-n", self.ns(host), "qdisc", "replace", "dev", UPLINK.ifname_a, "root", "tbf",
                 "rate", rate, "burst", "32kbit", "latency", "400ms")

    def set_uplink(self, up: bool) -> None:
        """Cut or restore the robot uplink (the link goes down on the robot side)."""
        _run("ip", "-n", self.ns(UPLINK.a), "link", "set", UPLINK.ifname_a, "up" if up else "down")

    def kill_all(self) -> None:
        for p in reversed(self.procs):
            p.stop()
        self.procs.clear()

    def down(self) -> None:
        self.kill_all()
        existing = set(_run("ip", "netns", "list", check=False).stdout.split())
        for h in HOSTS:
            if self.ns(h) in existing:
                for pid in _run("ip", "netns", "pids", self.ns(h), check=False).stdout.split():
                    _kill_pid(int(pid))  # only processes inside our own namespaces
                _run("ip", "netns", "del", self.ns(h), check=False)

    def __enter__(self) -> "Topology":
        self.up()
        atexit.register(self.down)
        return self

    def __exit__(self, *exc) -> None:
        self.down()
        atexit.unregister(self.down)

    # ---- processes ------------------------------------------------------------------------
    def argv(self, host: str, argv: list[str]) -> list[str]:
        return ["ip", "netns", "exec", self.ns(host), *argv]

    def spawn(self, host: str, argv: list[str], env: dict | None = None) -> "Proc":
        """Start ``argv`` on ``host`` in its own process group; stopped by :meth:`down`."""
        full_env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}",
                    "OMP_WAIT_POLICY": "PASSIVE", "PYTHONUNBUFFERED": "1", **(env or {})}
        p = Proc(host, subprocess.Popen(self.argv(host, argv), cwd=ROOT, env=full_env, start_new_session=True,
                                        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
        self.procs.append(p)
        return p

    def run(self, host: str, argv: list[str], timeout: float = 30.0) -> "Proc":
        """Run ``argv`` on ``host`` to completion (bounded by ``timeout``); returns the finished process."""
        p = self.spawn(host, argv)
        try:
            p.wait(timeout)
        except subprocess.TimeoutExpired:
            p.stop()
            raise NetnsError(f"{host}: {' '.join(argv)} did not finish in {timeout:.0f} s\n{p.stderr[-2000:]}")
        finally:
            if p in self.procs:
                self.procs.remove(p)
        return p

    def start_router(self, host: str, extra: list[str] = (), wait: float = 15.0) -> "Proc":
        """The robot router (``robot``) or the base router (``base``), with shared memory off."""
        if host not in ("robot", "base"):
            raise NetnsError("routers run on the robot and the base hosts")
        cfg = ROOT / "deploy" / f"router-{host}.json5"
        p = self.spawn(host, [sys.executable, "-m", "deploy.router", "--config", str(cfg), "--no-shm", *extra])
        p.wait_for("READY", wait, f"{host} router")
        return p


class Proc:
    """A process on a host: its output is collected line by line by reader threads."""

    def __init__(self, host: str, popen: subprocess.Popen):
        self.host, self.popen = host, popen
        self.lines: list[str] = []
        self._err: list[str] = []
        self._cv = threading.Condition()
        self._readers = [threading.Thread(target=self._pump, args=(popen.stdout, self.lines), daemon=True),
                         threading.Thread(target=self._pump, args=(popen.stderr, self._err), daemon=True)]
        for t in self._readers:
            t.start()

    def _pump(self, stream, into: list[str]) -> None:
        for line in stream:
            with self._cv:
                into.append(line.rstrip("\n"))
                self._cv.notify_all()

    @property
    def pid(self) -> int:
        return self.popen.pid

    @property
    def returncode(self) -> int | None:
        return self.popen.poll()

    @property
    def stdout(self) -> str:
        return "\n".join(self.lines)

    @property
    def stderr(self) -> str:
        return "\n".join(self._err)

    def events(self, name: str | None = None) -> list[dict]:
        """The JSON lines the process printed (``deploy.probe`` output), optionally one event type."""
        out = []
        for line in list(self.lines):
            try:
                ev = json.loads(line)
            except ValueError:
                continue
            if isinstance(ev, dict) and (name is None or ev.get("event") == name):
                out.append(ev)
        return out

    def wait_for(self, token: str, timeout: float, what: str = "") -> None:
        """Wait until a stdout line contains ``token`` (``READY`` for routers, ``"ready"`` for probes)."""
        deadline = time.monotonic() + timeout
        with self._cv:
            while not any(token in ln for ln in self.lines):
                left = deadline - time.monotonic()
                if left <= 0 or self.popen.poll() is not None:
                    raise NetnsError(f"{what or self.host}: no {token!r} within {timeout:.0f} s "
                                     f"(exit {self.popen.poll()}): {self.stdout[-500:]} {self.stderr[-1500:]}")
                self._cv.wait(min(left, 0.1))

    def wait(self, timeout: float | None = None) -> int:
        rc = self.popen.wait(timeout)
        for t in self._readers:
            t.join(2)
        return rc

    def stop(self, grace: float = 3.0, sig: int = signal.SIGTERM) -> None:
        """Signal the process group we started (SIGTERM, SIGKILL after ``grace`` seconds)."""
        if self.popen.poll() is None:
            try:
                os.killpg(self.popen.pid, sig)
            except ProcessLookupError:
                pass
            try:
                self.popen.wait(grace)
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(self.popen.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                self.popen.wait(5)
        for t in self._readers:
            t.join(2)

    def kill9(self) -> None:
        """``kill -9`` the process group (a crash, for fault tests)."""
        self.stop(grace=0.0, sig=signal.SIGKILL)


def _kill_pid(pid: int, sig: int = signal.SIGKILL) -> None:
    try:
        os.kill(pid, sig)
    except ProcessLookupError:
        pass


# ---- command sets ----------------------------------------------------------------------------

@dataclass(frozen=True)
class Step:
    """``HOST[&]:COMMAND``: ``&`` runs it in the background for the whole demo."""
    host: str
    command: str
    background: bool

    @classmethod
    def parse(cls, spec: str) -> "Step":
        host, sep, command = spec.partition(":")
        if not sep or not command.strip():
            raise typer.BadParameter(f"{spec!r}: expected HOST[&]:COMMAND")
        bg = host.endswith("&")
        host = host.rstrip("&").strip()
        if host not in HOSTS:
            raise typer.BadParameter(f"{spec!r}: unknown host {host!r} ({', '.join(HOSTS)})")
        return cls(host, command.strip(), bg)

    def argv(self, topo: Topology) -> list[str]:
        text = self.command.format(router=topo.router_endpoint(self.host), py=sys.executable, root=ROOT)
        return shlex.split(text)


#: the built-in demo: a robot-side queryable and subscriber, fetched and commanded from the
#: client host through the robot router ⇄ base router chain
PROBE_DEMO = (
    "robot&:{py} -m deploy.probe queryable robots/husky1/obs/kitchen/rgbd/000001 --connect {router} --replies 3",
    "robot&:{py} -m deploy.probe sub robots/husky1/cmd --connect {router} --count 3 --timeout 20",
    "client:{py} -m deploy.probe get robots/husky1/obs/kitchen/** --connect {router} --expect 3 --retry-for 10",
    "compute:{py} -m deploy.probe pub robots/husky1/cmd --connect {router} --count 3 --wait-matching 10",
)


def run_steps(topo: Topology, steps: list[Step], timeout: float, log=print) -> int:
    """Run the steps in order (background ones stay up); returns the first failing exit code."""
    bg: list[tuple[Step, Proc]] = []
    for st in steps:
        argv = st.argv(topo)
        log(f"[{st.host}] {'&' if st.background else '$'} {' '.join(argv)}")
        if st.background:
            p = topo.spawn(st.host, argv)
            try:
                p.wait_for("ready", 20)
            except NetnsError as e:
                if p.returncode is not None:
                    log(f"[{st.host}] background step failed: {e}")
                    return p.returncode or 1
            bg.append((st, p))
            continue
        r = topo.run(st.host, argv, timeout=timeout)
        for line in r.lines[-20:]:
            log(f"    {line}")
        if r.returncode != 0:
            log(f"[{st.host}] exit {r.returncode}: {r.stderr[-1500:]}")
            return r.returncode
    for st, p in bg:  # background steps that exit on their own must have succeeded
        try:
            p.wait(5)
        except subprocess.TimeoutExpired:
            continue
        if p.returncode not in (0, None):
            log(f"[{st.host}] background step exited {p.returncode}: {p.stderr[-1500:]}")
            return p.returncode
    return 0


# ---- CLI ---------------------------------------------------------------------------------------

app = typer.Typer(add_completion=False, help=__doc__, no_args_is_help=True)
TagOpt = Annotated[str, typer.Option("--tag", help="name part of every namespace: cnlu-<tag>-<host>")]
RateOpt = Annotated[Optional[str], typer.Option("--uplink-rate", help="tc tbf rate on the robot uplink, e.g. 2mbit")]


def _need_netns() -> None:
    why = netns_available()
    if why:
        typer.echo(f"cnlu-netns: {why}", err=True)
        raise typer.Exit(2)


@app.command()
def up(tag: TagOpt = "demo", uplink_rate: RateOpt = None) -> None:
    """Create the four hosts and their links, and leave them up (``cnlu-netns down`` removes them)."""
    _need_netns()
    try:
        topo = Topology(tag, uplink_rate).up()
    except NetnsError as e:
        typer.echo(f"cnlu-netns up: {e}", err=True)
        raise typer.Exit(1)
    for ln in LINKS:
        typer.echo(f"{topo.ns(ln.a)} {ln.ifname_a} {ln.addr_a}  <->  {topo.ns(ln.b)} {ln.ifname_b} {ln.addr_b}")


@app.command()
def down(tag: TagOpt = "demo") -> None:
    """Stop every process inside the tag's namespaces and delete them."""
    Topology(tag).down()
    typer.echo(f"removed cnlu-{tag}-*")


@app.command(name="exec", context_settings={"allow_extra_args": True, "ignore_unknown_options": True})
def exec_(ctx: typer.Context, host: Annotated[str, typer.Argument(help=f"one of {', '.join(HOSTS)}")], tag: TagOpt = "demo") -> None:
    """Run a command on a host of a topology brought up with ``up``."""
    topo = Topology(tag)
    raise typer.Exit(subprocess.call(topo.argv(host, ctx.args), cwd=ROOT))


@app.command(name="run-demo")
def run_demo(
    cmd: Annotated[list[str], typer.Option("--cmd", help="HOST[&]:COMMAND, repeatable; {router} = the host's router endpoint, {py} = this Python")] = [],
    tag: TagOpt = "demo",
    uplink_rate: RateOpt = None,
    timeout: Annotated[float, typer.Option(help="seconds each foreground command may take")] = 120.0,
) -> None:
    """Bring the topology up, start both routers, run the commands across the hosts, tear down.

    Without --cmd it runs the probe demo: the client fetches observations from a robot-side
    queryable and the compute host commands a robot-side subscriber, across both routers."""
    _need_netns()
    steps = [Step.parse(c) for c in cmd] or [Step.parse(c) for c in PROBE_DEMO]
    rc = 1
    with Topology(tag, uplink_rate) as topo:
        signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
        topo.start_router("base")
        topo.start_router("robot")
        rc = run_steps(topo, steps, timeout, log=typer.echo)
    typer.echo("demo " + ("passed" if rc == 0 else f"FAILED (exit {rc})") + f"; cnlu-{tag}-* removed")
    raise typer.Exit(rc)


@app.command(name="bench-uplink")
def bench_uplink(
    uplink_rate: Annotated[str, typer.Option("--uplink-rate", help="tc tbf rate on the robot uplink")] = "8mbit",
    scene: Annotated[list[str], typer.Option("--scene", help="labels the stand-in store holds frames for")] = ["kitchen", "hallway", "office", "laboratory"],
    per_scene: Annotated[int, typer.Option(help="frames per label")] = 6,
    size: Annotated[str, typer.Option(help="frame size WxH (noise images: about real JPEG sizes)")] = "320x240",
    repeats: Annotated[int, typer.Option(help="requests per mode; the median is printed")] = 3,
    tag: TagOpt = "bench",
) -> None:
    """What observation filtering saves on a thin robot uplink: one world-model request for
    every label (B) and for one label (OF), from the client host, through a perception worker
    on the compute host, fetching from a stand-in store on the robot across a tc-limited uplink."""
    import statistics

    _need_netns()
    py = sys.executable
    with Topology(tag, uplink_rate) as topo:
        topo.start_router("base")
        topo.start_router("robot")
        oracle = Path(f"/tmp/cnlu-{tag}-oracle.json")
        oracle.write_text("{}")
        try:
            store = topo.spawn("robot", [py, "-m", "deploy.probe", "store", "--connect", topo.router_endpoint("robot"),
                                         *sum((["--scene", s] for s in scene), []), "--per-scene", str(per_scene),
                                         "--size", size, "--noise", "--duration", "100000"])
            store.wait_for('"ready"', 60, "store")
            w = topo.spawn("compute", [py, "-m", "perception_worker.cli", "serve", "--name", "w1", "--connect",
                                       topo.router_endpoint("compute"), "--detector", f"oracle:{oracle}", "--processes", "0"])
            w.wait_for("READY", 60, "worker")
            rows = []
            for mode, labels in (("B (all labels)", []), (f"OF ({scene[0]})", [scene[0]])):
                walls, last = [], {}
                for _ in range(repeats):
                    r = topo.run("client", [py, "-m", "perception_worker.cli", "build", "--robot", "husky1",
                                            *sum((["--scene", s] for s in labels), []), "--connect",
                                            topo.router_endpoint("client"), "--timeout", "120", "--json"], timeout=180)
                    if r.returncode != 0:
                        typer.echo(f"{mode}: failed: {r.stderr[-500:]}", err=True)
                        raise typer.Exit(1)
                    last = json.loads(r.stdout)
                    walls.append(last["timings"].get("request_wall", last["timings"].get("wall", float("nan"))))
                rows.append((mode, last["frames"], last["bytes_fetched"], statistics.median(walls)))
        finally:
            oracle.unlink(missing_ok=True)
    typer.echo(f"robot uplink limited to {uplink_rate} (tc tbf); medians of {repeats}")
    for mode, frames, nbytes, wall in rows:
        typer.echo(f"  {mode:<22} {frames:4d} frames  {nbytes / 1e6:7.2f} MB  {wall:7.2f} s")
    (_, fb, bb, wb), (_, fo, bo, wo) = rows
    typer.echo(f"  OF / B: bytes {bo / max(bb, 1):.2f}, time {wo / max(wb, 1e-9):.2f}")


if __name__ == "__main__":
    app()
