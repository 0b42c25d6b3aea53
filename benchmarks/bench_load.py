"""Load: N instruction clients in parallel for a bounded time against a live deployment.

    python benchmarks/bench_load.py --self-contained --clients 4 --duration 60        # instruct, own deployment
    python benchmarks/bench_load.py --connect tcp/127.0.0.1:7447 --name nlu1 --clients 4 --duration 60
    python benchmarks/bench_load.py --target build --scene kitchen --clients 4 --duration 30
    python benchmarks/bench_load.py --target build --self-contained --clients 4 --duration 30

``--target instruct`` (default) sends the paper's instructions (corpus/paper_instructions.json,
``--dry-run`` by default so the robot is not driven) to ``nlu/<name>/instruct``; ``--target
build`` asks the perception workers for world models (the coordinator shards over every live
worker). Each client is its own process with its own Zenoh session and asks again as soon as
it has its answer. Every request ends in exactly one recorded outcome — ``ok``, an error code
from the service's ``reply_err``, ``timeout``, or ``no_reply`` — so no failure goes unreported.
Prints throughput and p50/p95/max latency, overall and per outcome.

``--self-contained`` starts its own deployment on loopback and stops it afterwards. For
``instruct``: a router, an observation store serving the simulator's recording of ``--site``'s
route (the frames ``nlu-server bench tables`` uses, rendered once and cached under
``data/bench/``), one perception worker (``--detector cnlu``, the trained detector, or
``oracle``, true boxes; ``--workers`` of them, default 1, ``--worker-processes`` frame processes
each) and the NLU service; the instructions are the site's six paper instructions. The workers
keep no per-frame results unless ``--result-cache`` (one SQLite file, shared: a repeated
instruction is then answered from it; the hits are counted from the world models the NLU service
publishes). The CPU seconds of every process of the deployment (router, store, workers and their
frame processes, NLU service; read from ``/proc``) over the run give the CPU seconds per answer and
the bound on throughput they set on this machine (cores ÷ CPU seconds per answer). For ``build``: a router, a stand-in store (``deploy.probe store``) and
``--workers`` perception workers with the oracle detector (a transport and scheduling load,
not a perception benchmark).
"""
from __future__ import annotations

import json
import multiprocessing as mp
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Annotated, Optional

import typer

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

app = typer.Typer(add_completion=False, help=__doc__)


def _instructions(sites: list[str]) -> list[dict]:
    d = json.loads((ROOT / "corpus" / "paper_instructions.json").read_text())
    return [i for site in sites for i in d.get(site, [])]


def _client(idx: int, cfg: dict, start_at: float, out: "mp.Queue") -> None:
    """One client process: ask, record, ask again until the end time."""
    from shared.messages import DecodeError, ErrorMsg, InstructRequest, InstructResult, decode, encode
    from shared.zenoh_config import open_session

    records = []
    texts = _instructions(cfg["sites"])
    with open_session(cfg["connect"]) as session:
        while time.time() < start_at:
            time.sleep(0.01)
        end = start_at + cfg["duration"]
        k = idx
        while time.time() < end:
            t0 = time.perf_counter()
            outcome = "no_reply"
            if cfg["target"] == "instruct":
                ins = texts[k % len(texts)]
                k += 1
                req = InstructRequest(text=ins["text"], robot=cfg["robot"], mode=cfg["mode"], dry_run=cfg["dry_run"],
                                      timeout_s=cfg["timeout"])
                for r in session.get(f"nlu/{cfg['name']}/instruct", payload=encode(req), timeout=cfg["timeout"]):
                    if r.ok is not None:
                        try:
                            res = decode(r.ok.payload.to_bytes(), InstructResult)
                            outcome = "ok" if res.ok else "no_match"
                        except DecodeError:
                            outcome = "bad_reply"
                    else:
                        try:
                            outcome = decode(r.err.payload.to_bytes(), ErrorMsg).code
                        except DecodeError:
                            outcome = "bad_error_reply"
                    break
                if outcome == "no_reply" and time.perf_counter() - t0 >= cfg["timeout"] - 0.05:
                    outcome = "timeout"
            else:
                from perception_worker.coordinator import PerceptionError, request_world_model

                try:
                    request_world_model(session, cfg["robot"], cfg["scenes"] or None, cfg["classifiers"] or None, cfg["timeout"])
                    outcome = "ok"
                except PerceptionError as e:
                    outcome = e.code
            records.append((t0, time.perf_counter() - t0, outcome))
    out.put((idx, records))


ANSWERS = ("ok", "no_match")  # every other outcome is a failed request


def cpu_seconds(roots: list[int]) -> float:
    """User + system CPU seconds of the processes ``roots`` and all their descendants (``/proc``;
    0.0 where it cannot be read). Processes that have exited are not counted."""
    from experiments.launch import process_stat

    stats: dict[int, tuple[int, float]] = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stats[int(d.name)] = process_stat(int(d.name))  # ppid, utime + stime
        except OSError:
            continue
    children: dict[int, list[int]] = {}
    for pid, (ppid, _) in stats.items():
        children.setdefault(ppid, []).append(pid)
    total, todo, seen = 0.0, list(roots), set()
    while todo:
        pid = todo.pop()
        if pid in seen or pid not in stats:
            continue
        seen.add(pid)
        total += stats[pid][1]
        todo += children.get(pid, [])
    return total


class _WorldModels:
    """Counts the per-frame cache hits and misses of the world models the NLU service publishes
    (``nlu/<name>/world/<robot>``, one per instruction)."""

    def __init__(self, connect: str, name: str, robot: str):
        from shared.keyspace import nlu_world_key
        from shared.zenoh_config import open_session

        self.hits = self.misses = self.models = 0
        self._cm = open_session(connect)
        session = self._cm.__enter__()
        self._sub = session.declare_subscriber(nlu_world_key(name, robot), self._on)

    def _on(self, sample) -> None:
        from shared.messages import WorldModelMsg, decode

        try:
            t = decode(sample.payload.to_bytes(), WorldModelMsg).timings
        except Exception:
            return
        self.models += 1
        self.hits += int(t.get("cache_hits", 0))
        self.misses += int(t.get("cache_misses", 0))

    def close(self) -> None:
        self._sub.undeclare()
        self._cm.__exit__(None, None, None)


def _pct(xs: list[float], q: float) -> float:
    if not xs:
        return float("nan")
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(round(q * (len(xs) - 1))))]


def run_load(cfg: dict) -> dict:
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    start_at = time.time() + 3.0 + 0.5 * cfg["clients"]  # every client opens its session first
    procs = [ctx.Process(target=_client, args=(i, cfg, start_at, q)) for i in range(cfg["clients"])]
    for p in procs:
        p.start()
    results = []
    for _ in procs:
        results.append(q.get(timeout=cfg["duration"] + cfg["timeout"] + 60))
    for p in procs:
        p.join(10)
    recs = [r for _, rs in results for r in rs]
    t_start = min((r[0] for r in recs), default=0.0)
    lat = [r[1] for r in recs if r[2] == "ok"]
    answered = [r[1] for r in recs if r[2] in ANSWERS]
    outcomes = Counter(r[2] for r in recs)
    return {
        "target": cfg["target"], "clients": cfg["clients"], "duration_s": cfg["duration"],
        "mode": cfg["mode"] if cfg["target"] == "instruct" else None, "detector": cfg.get("detector"),
        "requests": len(recs), "outcomes": dict(outcomes),
        "throughput_ok_per_s": len(lat) / cfg["duration"],
        # answers: a grounded command (ok) or the service's "no object matches" (no_match)
        "throughput_answered_per_s": len(answered) / cfg["duration"],
        "latency_answered_s": {"p50": _pct(answered, 0.5), "p95": _pct(answered, 0.95),
                               "max": max(answered) if answered else float("nan")},
        "latency_ok_s": {"p50": _pct(lat, 0.5), "p95": _pct(lat, 0.95), "max": max(lat) if lat else float("nan"),
                         "median": statistics.median(lat) if lat else float("nan")},
        "per_client_requests": sorted(len(rs) for _, rs in results),
        # every failed request: seconds after the start, seconds it took, outcome
        "failures": sorted((round(t0 - t_start, 3), round(dt, 3), o) for t0, dt, o in recs if o not in ANSWERS)[:50],
        "failed": sum(1 for r in recs if r[2] not in ANSWERS),
        # every request ends in one outcome: the counts add up to the requests
        "unaccounted": len(recs) - sum(outcomes.values()),
    }


class _LocalInstruct:
    """Router + store of the site's recorded route + one perception worker + the NLU service
    (:class:`experiments.tables.Deployment`), stopped by PID whatever happens."""

    name = "nlu1"

    def __init__(self, site: str, detector: str, processes: int, camera_every: int = 20, workers: int = 1,
                 cache: bool = False):
        from experiments.tables import Deployment, record_site

        payloads, labels, _ = record_site(site, camera_every)
        self.frames = len(payloads)
        self.dep = Deployment(site, camera_every, detector, processes, oracle_labels=labels, cache=cache,
                              workers=workers).__enter__()
        self.ep = self.dep.ep

    def pids(self) -> dict[str, int]:
        """The deployment's processes by name (router, store, worker…, nlu)."""
        return {c.name: c.proc.pid for c in self.dep.launcher.children if c.proc is not None}

    def warm_up(self, robot: str, mode: str) -> None:
        from nlu_server.client import send_instruction
        from shared.zenoh_config import open_session

        with open_session(self.ep) as s:  # first request loads the models and fills the pools
            send_instruction(s, "go to the nearest cup", robot, mode, timeout=120, dry_run=True)

    def close(self) -> None:
        self.dep.__exit__(None, None, None)


class _Local:
    """Router + stand-in store + workers on loopback, stopped by PID."""

    def __init__(self, workers: int, processes: int = 1):
        from experiments.launch import RouterProcess, free_port

        self.processes = processes
        self.ep = f"tcp/127.0.0.1:{free_port()}"
        self.router = RouterProcess(["--listen", self.ep]).start()
        self.tmp = tempfile.TemporaryDirectory(prefix="cnlu-load-")
        oracle = Path(self.tmp.name) / "oracle.json"
        oracle.write_text("{}")
        env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_WAIT_POLICY": "PASSIVE"}
        self.procs = [self._start([sys.executable, "-m", "deploy.probe", "store", "--connect", self.ep, "--per-scene", "20",
                                   "--duration", "100000"], '"ready"', env)]
        for i in range(workers):
            self.procs.append(self._start([sys.executable, "-m", "perception_worker.cli", "serve", "--name", f"load{i}",
                                           "--connect", self.ep, "--detector", f"oracle:{oracle}", "--processes", str(self.processes)], "READY", env))

    @staticmethod
    def _start(argv, token, env):
        p = subprocess.Popen(argv, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            line = p.stdout.readline()
            if token in line:
                # keep draining its output, or the child blocks once the pipe is full
                threading.Thread(target=lambda: [None for _ in p.stdout], daemon=True).start()
                return p
            if not line and p.poll() is not None:
                break
        p.kill()
        raise RuntimeError(f"{argv} did not start")

    def close(self):
        for p in reversed(self.procs):
            p.terminate()
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
        self.router.stop()
        self.tmp.cleanup()


@app.command()
def main(
    connect: Annotated[str, typer.Option("--connect", "-e", help="router endpoint of the deployment")] = "tcp/127.0.0.1:7447",
    target: Annotated[str, typer.Option(help="instruct | build")] = "instruct",
    name: Annotated[str, typer.Option(help="NLU service name (nlu/<name>/instruct); --self-contained: nlu1")] = "nlu1",
    robot: Annotated[str, typer.Option(help="robot name")] = "husky1",
    clients: Annotated[int, typer.Option(help="parallel clients (one process each)")] = 4,
    duration: Annotated[float, typer.Option(help="seconds of load")] = 60.0,
    timeout: Annotated[float, typer.Option(help="seconds per request")] = 10.0,
    dry_run: Annotated[bool, typer.Option("--dry-run/--drive", help="instruct: do not send commands to the robot")] = True,
    mode: Annotated[str, typer.Option(help="instruct: b | of | ap | of+ap")] = "of+ap",
    site: Annotated[list[str], typer.Option("--site", help="instruct: the sites whose paper instructions are sent (--self-contained: the first is deployed)")] = ["site1"],
    detector: Annotated[str, typer.Option(help="--self-contained instruct: cnlu (trained) | oracle (true boxes)")] = "cnlu",
    scene: Annotated[list[str], typer.Option("--scene", help="build: scene labels (none: all)")] = [],
    classifier: Annotated[list[str], typer.Option("--classifier", help="build: classifiers (none: all)")] = [],
    self_contained: Annotated[bool, typer.Option("--self-contained", help="build: start router, stand-in store and workers here")] = False,
    workers: Annotated[Optional[int], typer.Option(help="--self-contained: number of perception workers (default: "
                                                   "build 2, instruct 1)")] = None,
    worker_processes: Annotated[int, typer.Option(help="--self-contained: frame processes per worker (0: in the worker)")] = 1,
    result_cache: Annotated[bool, typer.Option("--result-cache/--no-result-cache",
                                               help="--self-contained instruct: the workers keep per-frame results")] = False,
    as_json: Annotated[Optional[Path], typer.Option("--json", help="also write the summary to this file")] = None,
) -> None:
    """Run the load and print throughput and latency percentiles."""
    if target not in ("instruct", "build"):
        raise typer.BadParameter("--target is instruct or build")
    local = watch = None
    cpu0: dict[str, float] = {}
    if mode not in ("b", "of", "ap", "of+ap"):
        raise typer.BadParameter("--mode is b, of, ap or of+ap")
    cfg = dict(connect=connect, target=target, name=name, robot=robot, clients=clients, duration=duration,
               timeout=timeout, dry_run=dry_run, scenes=scene, classifiers=classifier, mode=mode, sites=site[:1] if self_contained else site,
               detector=detector if self_contained and target == "instruct" else None)
    try:
        if self_contained:
            if target == "build":
                local = _Local(2 if workers is None else workers, worker_processes)
            else:
                n = 1 if workers is None else workers
                print(f"starting a deployment for {site[0]} (detector {detector}, {n} worker(s) × {worker_processes} "
                      f"frame process(es), result cache {'on' if result_cache else 'off'})", file=sys.stderr)
                local = _LocalInstruct(site[0], detector, worker_processes, workers=n, cache=result_cache)
                local.warm_up(robot, mode)
                watch = _WorldModels(local.ep, local.name, robot)
                cpu0 = {k: cpu_seconds([pid]) for k, pid in local.pids().items()}
            cfg["connect"] = local.ep
        s = run_load(cfg)
        if watch is not None:
            by_process = {k: round(cpu_seconds([pid]) - cpu0.get(k, 0.0), 2) for k, pid in local.pids().items()}
            cpu = sum(by_process.values())
            answers = sum(v for k, v in s["outcomes"].items() if k in ANSWERS)
            per = cpu / answers if answers else float("nan")
            s["deployment"] = {"workers": n, "worker_processes": worker_processes, "result_cache": result_cache,
                               "cores": os.cpu_count(), "cpu_s": round(cpu, 2),
                               "cpu_s_per_answer": round(per, 4), "cpu_s_by_process": by_process,
                               # the most answers per second these cores could give at that cost
                               "cpu_bound_answers_per_s": round(os.cpu_count() / per, 2) if answers else None,
                               "world_models": watch.models, "cache_hits": watch.hits, "cache_misses": watch.misses}
    finally:
        if watch is not None:
            watch.close()
        if local:
            local.close()
    lat = s["latency_ok_s"]
    failed = {k: v for k, v in s["outcomes"].items() if k not in ANSWERS}
    s["load_avg_1m_after"] = round(os.getloadavg()[0], 2)
    ans = s["latency_answered_s"]
    print(f"{target}: {clients} clients × {duration:.0f} s → {s['requests']} requests {s['outcomes']}; "
          f"{s['throughput_ok_per_s']:.2f} ok/s, latency p50 {lat['p50'] * 1e3:.0f} ms, p95 {lat['p95'] * 1e3:.0f} ms, "
          f"max {lat['max'] * 1e3:.0f} ms; all answers {s['throughput_answered_per_s']:.2f}/s, p50 {ans['p50'] * 1e3:.0f} ms, "
          f"p95 {ans['p95'] * 1e3:.0f} ms; failed {sum(failed.values())} {failed or ''} (load avg {s['load_avg_1m_after']})")
    if "deployment" in s:
        d = s["deployment"]
        print(f"deployment: {d['workers']} worker(s) × {d['worker_processes']} process(es), result cache "
              f"{'on' if d['result_cache'] else 'off'}: {d['cpu_s_per_answer']:.3f} CPU s per answer → CPU bound "
              f"{d['cpu_bound_answers_per_s']} answers/s on {d['cores']} cores; per-frame results {d['cache_hits']} "
              f"from the cache, {d['cache_misses']} computed ({d['world_models']} world models); CPU s by process "
              f"{d['cpu_s_by_process']}")
    print(json.dumps(s))
    if as_json:
        as_json.write_text(json.dumps(s, indent=1))


if __name__ == "__main__":
    app()
