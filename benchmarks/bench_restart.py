"""The stale route after a base-router restart (issue 29): does every store come back whole through
the base router, and how long after the restart?

Two robots, each a real store (``robot-agent serve-store`` of a recorded site-1 route) behind its own
robot router, both linked to one base router; full-store gets through the base router run all
along (the base router is busy when it goes). The base router is restarted ``--restarts`` times,
SIGTERM and SIGKILL alternately; after each restart both stores are counted through the base
router, from a session opened before the restarts and from a new one, until both are whole again
(or ``--window`` s pass: a stale route). ``--secure``: the shipped configs with TLS, mutual TLS and
the access control for both robots (a worker certificate asks), as deployed; else plain loopback.
``--freeze S``: instead of a restart the base router hangs (SIGSTOP) for S seconds and goes on
(SIGCONT): past the shipped configs' 5 s lease its links are dropped and dialled again.

    python benchmarks/bench_restart.py [--restarts 6] [--secure] [--window 30] [--freeze 8]

Prints, per restart, the seconds until both stores were whole again (median at the end), and the
number of restarts after which they were not.
"""
from __future__ import annotations

import os
import signal
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Annotated

import typer

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

app = typer.Typer(add_completion=False, help=__doc__)
ROBOTS = ("husky1", "husky2")


def count(session, robot: str, timeout: float = 10.0) -> int:
    return sum(1 for r in session.get(f"robots/{robot}/obs/**", timeout=timeout) if r.ok is not None)


@app.command()
def main(restarts: Annotated[int, typer.Option(min=1, max=50, help="base-router restarts")] = 6,
         secure: Annotated[bool, typer.Option(help="TLS + mutual TLS + ACL with the shipped configs")] = False,
         window: Annotated[float, typer.Option(help="seconds to wait for both stores to be whole again")] = 30.0,
         scans: Annotated[int, typer.Option(help="camera every N scans of the recorded route")] = 40,
         freeze: Annotated[float, typer.Option(min=0, help="hang the base router this long instead of restarting it "
                                               "(0: restart)")] = 0.0) -> None:
    from deploy.acl import AclPlan, config_text
    from deploy.tls.certs import generate
    from experiments.launch import ChildProcess, RouterProcess, child_env, free_port
    from experiments.route import write_route_log
    from shared.identity import worker_cn
    from shared.zenoh_config import TlsFiles, open_session, router_answers

    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        logs = {r: d / f"{r}.mcap" for r in ROBOTS}
        for r, log in logs.items():
            write_route_log(log, "site1", scans, r)
        proto = "tls" if secure else "tcp"
        base_ep = f"{proto}/127.0.0.1:{free_port()}"
        robot_eps = {r: f"{proto}/127.0.0.1:{free_port()}" for r in ROBOTS}
        asker, env = None, {r: child_env() for r in ROBOTS}
        plain_config = d / "router.json5"  # the shipped configs' lease, on plain loopback
        plain_config.write_text('{ mode: "router", transport: { link: { tx: { lease: 5000, keep_alive: 4 } } } }')
        base_args = ["--config", str(plain_config), "--listen", base_ep]
        robot_args = {r: ["--config", str(plain_config), "--listen", robot_eps[r], "--connect", base_ep] for r in ROBOTS}
        if secure:
            certs = generate(d / "certs", ["base-router:127.0.0.1", *(f"robot-router-{r}:127.0.0.1" for r in ROBOTS),
                                           *(f"robot-{r}" for r in ROBOTS), worker_cn("w1")])
            acl = d / "acl.json5"
            acl.write_text(config_text(AclPlan(robots=list(ROBOTS), worker_names=["w1"])))
            base_args = ["--config", str(ROOT / "deploy/router-base.json5"), "--listen", base_ep, "--tls-dir", str(certs),
                         "--tls-name", "base-router", "--acl", str(acl)]
            robot_args = {r: ["--config", str(ROOT / "deploy/router-robot.json5"), "--listen", robot_eps[r], "--connect",
                              base_ep, "--tls-dir", str(certs), "--tls-name", f"robot-router-{r}", "--acl", str(acl)]
                          for r in ROBOTS}
            env = {r: child_env(TlsFiles.from_dir(certs, f"robot-{r}").env()) for r in ROBOTS}
            asker = TlsFiles.from_dir(certs, worker_cn("w1"))
        base = RouterProcess(base_args).start()
        routers = [RouterProcess(robot_args[r]).start() for r in ROBOTS]
        stores = [ChildProcess([sys.executable, "-m", "robot_agent.cli", "serve-store", str(logs[r]), "--robot", r,
                                "--connect", robot_eps[r]], name=r, env=env[r]).start() for r in ROBOTS]
        stop, times, stale = threading.Event(), [], 0
        loaders = []
        try:
            time.sleep(3)
            with open_session(base_ep, tls=asker) as s:
                whole = {r: count(s, r) for r in ROBOTS}
            print(f"{'secure' if secure else 'plain'} topology, whole stores through the base router: {whole}", flush=True)
            loaders = [open_session(base_ep, tls=asker) for _ in ROBOTS]

            def load(session, robot):
                while not stop.is_set():
                    try:
                        count(session, robot, 5.0)
                    except Exception:  # noqa: BLE001 - the router is away: try again
                        time.sleep(0.2)

            for s, r in zip(loaders, ROBOTS):
                threading.Thread(target=load, args=(s, r), daemon=True).start()
            for k in range(restarts):
                time.sleep(1.5)  # full-store gets in flight
                sig = signal.SIGKILL if k % 2 else signal.SIGTERM
                if freeze:  # its process group: the router and nothing else
                    os.killpg(os.getpgid(base.pid), signal.SIGSTOP)
                    time.sleep(freeze)
                    os.killpg(os.getpgid(base.pid), signal.SIGCONT)
                else:
                    base.stop(sig=sig, grace=3)
                    time.sleep(0.5)
                    base = RouterProcess(base_args).start()
                t0, back, last = time.monotonic(), None, None
                while back is None and time.monotonic() - t0 < window:
                    try:
                        with open_session(base_ep, tls=asker) as fresh:
                            new = {r: count(fresh, r, 5.0) for r in ROBOTS}
                    except Exception as e:  # noqa: BLE001 - not linked yet
                        new = {"error": str(e)[:60]}
                    old = {r: count(loaders[0], r, 5.0) for r in ROBOTS}
                    last = (new, old)
                    if all(new.get(r) == whole[r] == old[r] for r in ROBOTS):
                        back = time.monotonic() - t0
                    else:
                        time.sleep(1.0)
                if back is None:
                    stale += 1
                    s0 = loaders[0]  # what the session that does not get them sees: its router links, the robots
                    t1 = time.monotonic()
                    n = count(s0, ROBOTS[0], 5.0)
                    alive = sorted(str(r.ok.key_expr) for r in s0.liveliness().get("robots/*/alive", timeout=2.0)
                                   if r.ok is not None)
                    ping = router_answers(s0, timeout=2.0, window=0.0)
                    print(f"  stale session: {n} observations in {time.monotonic() - t1:.2f} s, "
                          f"{len(list(s0.info.routers_zid()))} router link(s), robots alive {alive}, "
                          f"its router's ping {'answered' if ping else 'unanswered'}", flush=True)
                else:
                    times.append(back)
                what = f"freeze {k + 1} ({freeze:.0f} s)" if freeze else f"restart {k + 1} ({sig.name})"
                print(f"{what}: " + (f"both stores whole again after {back:.1f} s" if back is not None
                      else f"NOT whole after {window:.0f} s (new session, old session: {last})"), flush=True)
        finally:
            stop.set()
            for s in loaders:
                s.close()
            for p in [*stores, *routers, base]:
                p.stop()
    med = f"{statistics.median(times):.1f} s" if times else "—"
    print(f"stale after {stale} of {restarts} {'freezes' if freeze else 'restarts'}; whole again after a median {med} "
          f"(range {min(times, default=0):.1f}-{max(times, default=0):.1f} s)")


if __name__ == "__main__":
    app()
