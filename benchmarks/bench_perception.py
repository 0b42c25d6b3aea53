"""Perception benchmark: world-model quality, B / OF / AP / OF+AP runtime, cache and scale-out.

    python benchmarks/bench_perception.py --site site1 [--site site2] [--detector cnlu]

Frames come from the simulator driving the site's route (an RGB-D frame every
``--camera-every`` control steps, 10 Hz control), tagged with the true scene label and the
true map-frame pose, recorded once to ``data/bench/`` (git-ignored). Every reported figure
uses the trained detector (``--detector cnlu``); ``--detector oracle`` (ground-truth
boxes) exists to separate detector errors from pipeline errors and says so in its output.

Sections (medians over ``--repeats``):
1. quality of the baseline world model vs the site's true objects in the map frame:
   precision/recall (class correct, centre within 0.3 m in the plane), colour accuracy,
   mean centre error; recall over the observable objects (seen in a frame taken within
   3.5 m of them);
2. perception runtime (payload decode + stages + fusion, one process, single-threaded) of B,
   OF, AP, OF+AP on the six paper instructions, with object counts. Reported as the process's
   CPU time (robust to the other jobs on a shared machine, whose load swings wall time by
   several times within one run) and as wall time;
3. the incremental world model: a repeated and an overlapping instruction, cold vs cached;
4. scale-out: one B request over all frames through a real router with 1, 2, 4 worker
   processes (``--scale``; on a 2-core machine more than 2 cannot help).
"""
from __future__ import annotations

import os
import statistics
from collections import Counter
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import msgpack
import numpy as np
import typer
from rich.console import Console
from rich.table import Table

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from perception_worker.cache import DiskCache  # noqa: E402
from perception_worker.config import PipelineConfig  # noqa: E402
from perception_worker.frame import Frame  # noqa: E402
from perception_worker.fusion import fuse  # noqa: E402
from perception_worker.modes import MODES, paper_instructions, request_for  # noqa: E402
from simulator.oracle import OracleDetector  # noqa: E402
from experiments.route import observable, quality, record, true_objects_map  # noqa: E402
from perception_worker.pipeline import Pipeline  # noqa: E402
from perception_worker.plan import parse_classifiers  # noqa: E402
from shared.site import load_site, site_path  # noqa: E402

app = typer.Typer(add_completion=False, help=__doc__)
con = Console()


def make_detector(spec: str, oracle_labels: dict):
    if spec == "oracle":
        con.print("[bold red]ORACLE detector (ground-truth boxes): NOT a reported figure[/]")
        return OracleDetector({k: [(c, tuple(b)) for c, b in v] for k, v in oracle_labels.items()})
    from perception_worker.runner import load_detector_spec
    return load_detector_spec(spec)


def run(pipe: Pipeline, payloads: list[bytes], symbols: list[str], scenes: list[str] | None, scene_of: list[str]):
    """One world-model build in this process, timed: decode each fetched payload, the stages, fusion.
    Frames outside ``scenes`` are not touched (OF: in a deployment they never cross the network)."""
    plan = parse_classifiers(symbols)
    t0, c0 = time.perf_counter(), time.process_time()
    obs, stage = [], {}
    for p, sc in zip(payloads, scene_of):
        if scenes and sc not in scenes:
            continue
        r = pipe.process(Frame.from_payload(p), plan)
        obs += r.objects
        for k, v in r.timings.items():
            stage[k] = stage.get(k, 0.0) + v
    world = fuse(obs, pipe.cfg.fusion)
    stage["cpu"] = time.process_time() - c0
    return world, time.perf_counter() - t0, stage


@app.command()
def main(
    site: list[str] = typer.Option(["site1", "site2"], help="sites (repeatable)"),
    detector: str = typer.Option("cnlu", help="cnlu (the shipped model) | cnlu:<onnx> | yolo:<onnx> | "
                                 "oracle (ground-truth boxes: diagnosis only, never a reported figure)"),
    camera_every: int = typer.Option(10, help="an RGB-D frame every n-th 10 Hz step"),
    repeats: int = typer.Option(3, help="runs of B (half before, half after the rows) and of each OF+AP (median)"),
    mode_repeats: int = typer.Option(1, help="runs of each OF and AP build (median)"),
    scale: str = typer.Option("1,2,4", help="worker-process counts for the scale-out run ('' to skip)"),
    scale_repeats: int = typer.Option(1, help="requests per worker count (median)"),
    out: Path = typer.Option(None, help="also write every figure to this JSON file"),
) -> None:
    """Run all four sections for each site and print the tables."""
    import json

    report: dict = {"detector": detector, "camera_every": camera_every, "sites": {}}
    for name in site:
        payloads, labels, positions, visible = record(name, camera_every)
        scene_of = [Frame.from_payload(p).scene for p in payloads]
        det = make_detector(detector, labels)
        pipe = Pipeline(det, PipelineConfig(), detector_id=detector)
        con.rule(f"{name}: {len(payloads)} frames, {sum(map(len, payloads)) / 1e6:.1f} MB, detector {detector}")
        rep = report["sites"][name] = {"frames": len(payloads), "scenes": dict(Counter(scene_of))}
        B = request_for(paper_instructions(name)[0], "B")
        b_runs = [run(pipe, payloads, B[1], B[0], scene_of) for _ in range((repeats + 1) // 2)]
        # 1. quality
        world = b_runs[0][0]
        q = quality(world, true_objects_map(name), positions, visible)
        rep["quality_B"] = q
        con.print("quality (B world model):", {k: round(v, 3) if isinstance(v, float) else v for k, v in q.items()})
        # 2. runtime table
        rows = []
        for ins in paper_instructions(name):
            row = {"instruction": ins["text"], "runtime": {}, "cpu": {}, "objects": {}}
            for mode in MODES[1:]:
                scenes, symbols = request_for(ins, mode)
                runs = [run(pipe, payloads, symbols, scenes, scene_of) for _ in range(repeats if mode == "OF+AP" else mode_repeats)]
                row["runtime"][mode] = statistics.median(r[1] for r in runs)
                row["cpu"][mode] = statistics.median(r[2]["cpu"] for r in runs)
                row["objects"][mode] = len(runs[0][0])
                if mode == "OF+AP":
                    row["stages_OF+AP"] = {k: round(v, 4) for k, v in runs[0][2].items()}
            rows.append(row)
        b_runs += [run(pipe, payloads, B[1], B[0], scene_of) for _ in range(repeats // 2)]
        tb = statistics.median(r[1] for r in b_runs)
        cb = statistics.median(r[2]["cpu"] for r in b_runs)
        rep["B_runtime_runs"] = [r[1] for r in b_runs]
        rep["B_cpu_runs"] = [r[2]["cpu"] for r in b_runs]
        rep["B_stages"] = {k: round(v, 4) for k, v in b_runs[0][2].items()}
        t = Table(title=f"{name}: perception CPU time s (objects); B median of {len(b_runs)} (one request for every "
                  f"row), OF+AP of {repeats}, OF and AP of {mode_repeats}; ratios on CPU time and on wall time")
        for c in ["instruction", *MODES, "OF+AP/B cpu", "wall"]:
            t.add_column(c)
        ratios, wall_ratios = [], []
        for row in rows:
            row["runtime"]["B"], row["cpu"]["B"], row["objects"]["B"] = tb, cb, len(world)
            row["ratio"] = row["cpu"]["OF+AP"] / cb
            row["ratio_wall"] = row["runtime"]["OF+AP"] / tb
            ratios.append(row["ratio"])
            wall_ratios.append(row["ratio_wall"])
            t.add_row(row["instruction"], *(f"{row['cpu'][m]:.2f} ({row['objects'][m]})" for m in MODES),
                      f"{row['ratio']:.3f}", f"{row['ratio_wall']:.3f}")
        con.print(t)
        con.print(f"B stages {rep['B_stages']}")
        con.print(f"OF+AP/B (CPU time) median {statistics.median(ratios):.3f}, range {min(ratios):.3f}–{max(ratios):.3f}; "
                  f"wall time median {statistics.median(wall_ratios):.3f}")
        rep["rows"], rep["ratio_median"], rep["ratio_wall_median"] = rows, statistics.median(ratios), statistics.median(wall_ratios)
        # 3. cache
        ins = paper_instructions(name)
        with tempfile.TemporaryDirectory() as tmp:
            cached = Pipeline(det, PipelineConfig(), DiskCache(Path(tmp) / "c.sqlite"), detector_id=detector)
            first = request_for(ins[0], "OF+AP")
            j = next((k for k, i in enumerate(ins[1:], 1) if i["classes"] == ins[0]["classes"] and i["scenes"] == ins[0]["scenes"]), 1)
            overl = request_for(ins[j], "OF+AP")
            cold = run(cached, payloads, first[1], first[0], scene_of)[2]["cpu"]
            warm = statistics.median(run(cached, payloads, first[1], first[0], scene_of)[2]["cpu"] for _ in range(repeats))
            cold_o = statistics.median(run(pipe, payloads, overl[1], overl[0], scene_of)[2]["cpu"] for _ in range(repeats))
            warm_o = run(cached, payloads, overl[1], overl[0], scene_of)[2]["cpu"]
        rep["cache"] = {"repeated": {"instruction": ins[0]["text"], "cold_s": cold, "cached_s": warm},
                        "overlapping": {"instruction": ins[j]["text"], "after": ins[0]["text"], "cold_s": cold_o,
                                        "cached_s": warm_o}}
        con.print(f"cache (CPU s): repeated {ins[0]['text']!r} {cold:.3f} s → {warm:.3f} s (×{cold / warm:.1f}); "
                  f"overlapping {ins[j]['text']!r} after it {cold_o:.3f} s → {warm_o:.3f} s (×{cold_o / warm_o:.1f})")
        # 4. scale-out
        if scale:
            rep["scale_out"] = scale_out(name, payloads, labels, detector, [int(n) for n in scale.split(",")], scale_repeats)
        if out:
            out.write_text(json.dumps(report, indent=1, default=float))


def scale_out(name, payloads, labels, detector, counts, repeats):
    """Real processes: router, a store serving the recorded frames, N workers (one frame process each)."""
    import socket

    from perception_worker.coordinator import alive_workers, request_world_model
    from shared.keyspace import obs_key
    from shared.messages import RGBD, decode
    from shared.zenoh_config import open_session
    from tests.test_perception_helpers import write_store

    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_WAIT_POLICY="PASSIVE")
    with tempfile.TemporaryDirectory() as tmp, socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        ep = f"tcp/127.0.0.1:{s.getsockname()[1]}"
        s.close()
        items = []
        for p in payloads:
            m = decode(p, RGBD)
            items.append((obs_key(m.robot, m.scene, "rgbd", m.seq), p))
        write_store(Path(tmp) / "store", items)
        spec = detector
        if detector == "oracle":
            OracleDetector({k: [(c, tuple(b)) for c, b in v] for k, v in labels.items()}).save(Path(tmp) / "o.json")
            spec = f"oracle:{Path(tmp) / 'o.json'}"
        procs = []

        def start(args):
            p = subprocess.Popen(args, cwd=ROOT, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                 stderr=subprocess.DEVNULL, text=True)
            if "READY" not in p.stdout.readline():
                raise RuntimeError(f"{args[:4]} did not start")
            procs.append(p)
            return p

        try:
            start([sys.executable, "-m", "deploy.router", "--listen", ep])
            start([sys.executable, "-m", "experiments.route", "store", str(Path(tmp) / "store"), "husky1", ep])
            t = Table(title=f"{name}: scale-out, one B request over {len(payloads)} frames")
            for c in ("workers", "wall s", "speed-up", "objects", "frames", "fetch s (slowest shard)"):
                t.add_column(c)
            base = None
            running: list = []
            result: list[dict] = []
            with open_session(ep) as ses:
                for n in counts:
                    while len(running) < n:
                        running.append(start([sys.executable, "-m", "perception_worker.cli", "serve", "--name",
                                              f"w{len(running) + 1}", "--connect", ep, "--detector", spec,
                                              "--processes", "1"]))
                    names = [f"w{i + 1}" for i in range(n)]
                    deadline = time.monotonic() + 30
                    while not set(names) <= set(alive_workers(ses)) and time.monotonic() < deadline:
                        time.sleep(0.2)  # READY is printed before the router has spread the declarations
                    runs = [request_world_model(ses, "husky1", None, None, 600.0, workers=names) for _ in range(repeats)]
                    wall = statistics.median(r.timings["request_wall"] for r in runs)
                    base = base or wall
                    t.add_row(str(n), f"{wall:.2f}", f"{base / wall:.2f}", str(len(runs[0])), str(runs[0].frames),
                              f"{statistics.median(r.timings.get('fetch_wall', 0.0) for r in runs):.2f}")
                    result.append({"workers": n, "wall_s": wall, "speed_up": base / wall, "objects": len(runs[0]),
                                   "frames": runs[0].frames,
                                   "fetch_wall_s": statistics.median(r.timings.get("fetch_wall", 0.0) for r in runs)})
            con.print(t)
            return result
        finally:
            for p in reversed(procs):
                p.terminate()
                try:
                    p.stdin.close()
                    p.wait(10)
                except Exception:
                    p.kill()


if __name__ == "__main__":
    app()
