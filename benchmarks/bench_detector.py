"""Benchmark of the shipped detector: mAP@0.5 per class on held-apart renders, ms per frame on one core.

    .venv/bin/python benchmarks/bench_detector.py                 # both sites' routes + random scenes
    .venv/bin/python benchmarks/bench_detector.py --every 4       # every 4th route frame
    .venv/bin/python benchmarks/bench_detector.py --json out/bench_detector.json

Site frames are every second camera frame of each route (2.5 Hz; the camera runs at 5 Hz);
none of them is a training scene. They are evaluated at the camera's 640x480 (what the
perception worker gets; rendered by ``python -m training render-sites
--scale 1.0 --no-random``, cached under data/scene/) and at 320x240 (``render-sites``). A model
whose card has several passes (``detectors.cnlu``) is also evaluated with its base pass
alone. The pooled 640x480 route frames are scored a second time on the objects the perception
pipeline can place: ground truth and detections whose box could frame an object of its class
within the depth stage's 3.5 m (``within_reach``, the gate applied before depth is decoded);
the rest is ignored.
Random scenes are the held-apart ``val`` split of the training generator (320x240, base pass).
Timing: onnxruntime with one intra-op thread, a 640x480 frame in (letterbox, inference,
decoding), median of ``--repeats`` runs after warm-up, for every class (all passes), for the
base pass, and for each pass alone.
"""
from __future__ import annotations

import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import typer  # noqa: E402

from training.cli import SCENE_ROOT, SHIPPED, site_cache  # noqa: E402
from training.dataset import DEFAULT_ROOT, load_split  # noqa: E402
from training.evaluate import evaluate_detector, print_table  # noqa: E402
from training.site_frames import load_frames  # noqa: E402
from detectors import load_detector  # noqa: E402
from shared.vocabulary import OBJECT_CLASSES  # noqa: E402

app = typer.Typer(add_completion=False)


def _time(fn, images, repeats):
    for img in images[:5]:
        fn(img)
    wall, cpu = [], []
    for k in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn(images[k % len(images)])
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return 1000 * float(np.median(wall)), 1000 * float(np.median(cpu))


def time_per_frame(model: Path, repeats: int, frames: list[np.ndarray]) -> dict[str, float]:
    import cv2
    det = load_detector("cnlu", model, threads=1)
    base = load_detector("cnlu", model, threads=1, passes="base")
    images = [cv2.resize(f, (640, 480), interpolation=cv2.INTER_LINEAR) for f in frames] or \
        [np.random.default_rng(0).integers(0, 255, (480, 640, 3), np.uint8)]
    out = {}
    out["ms_per_frame_640x480"], out["cpu_ms_per_frame_640x480"] = _time(det.detect, images, repeats)
    out["base_ms_per_frame_640x480"], out["base_cpu_ms_per_frame_640x480"] = _time(base.detect, images, repeats)
    for part, _ in det.split(None):
        out[f"pass_{part.name}_ms"], _ = _time(part.detect, images, repeats)
    x = np.zeros((1, 3, base.height, base.width), np.float32)
    out["ms_network_only_base"], _ = _time(lambda _: base.session.run(None, {base.input_name: x}), images, repeats)
    return out


@app.command()
def main(model: Path = typer.Option(SHIPPED, help="ONNX detector"),
         sites: list[str] = typer.Option(["site1", "site2"], "--site"),
         every: int = typer.Option(1, help="use every n-th route frame"),
         random_scenes: int = typer.Option(600, help="held-apart random scenes (0: skip)"),
         repeats: int = typer.Option(200, help="timed runs"),
         json_out: Path = typer.Option(None, "--json", help="write the figures as JSON"),
         root: Path = typer.Option(SCENE_ROOT)) -> None:
    """mAP@0.5 per class on held-apart site-route renders and random scenes; ms/frame on one core."""
    import json
    det = load_detector("cnlu", model, threads=1)
    base = load_detector("cnlu", model, threads=1, passes="base")
    passes = {p.name: sorted(p.classes) for p in det.passes}
    report = {"model": str(model), "steps_trained": det.meta.get("steps_trained"), "passes": passes}
    sample_images: list = []

    def keep(name: str, res: dict) -> None:
        report[name] = {"frames": res["frames"], "map_nav": round(res["map_nav"], 4), "map": round(res["map"], 4),
                        "ap": {c: round(v["ap"], 4) for c, v in res["per_class"].items()},
                        "objects": {c: v["n_gt"] for c, v in res["per_class"].items()}}

    runs = [("", det, 1.0, "640x480" + (", deployed passes" if len(det.passes) > 1 else ""))]
    if len(det.passes) > 1:
        runs.append(("_base", base, 1.0, "640x480, base pass alone"))
    runs.append(("_320", base, 0.5, "320x240"))
    for suffix, d, scale, what in runs:
        pooled = []
        for s in sites:
            path = site_cache(s, "route", root, scale)
            if not path.exists():
                flag = "" if scale == 0.5 else f" --scale {scale} --no-random"
                typer.echo(f"{path} missing: run `python -m training render-sites --site {s}{flag}`")
                continue
            frames = load_frames(path)[::every]
            if suffix == "":
                sample_images += [f.image for f in frames[:: max(1, len(frames) // 50)]]
            res = evaluate_detector(d, [(f.image, f.boxes) for f in frames], ignores=[f.ignore for f in frames])
            print_table(res, f"{s} route frames (every {every}), {what}")
            keep(f"{s}_route{suffix}", res)
            pooled += frames
            del frames
        if len(sites) > 1 and pooled:
            res = evaluate_detector(d, [(f.image, f.boxes) for f in pooled], ignores=[f.ignore for f in pooled])
            print_table(res, f"{' + '.join(sites)} route frames together (every {every}), {what}")
            keep(f"sites_route{suffix}", res)
        if suffix == "" and pooled:
            # what the world model is built from: the objects the pipeline's range gate lets
            # through (a box that could frame its class within 3.5 m), detections likewise
            from perception_worker.config import DenoiseConfig
            from perception_worker.stages.denoise import within_reach
            from shared.camera import D435
            dn = DenoiseConfig()
            in_reach = lambda c, b: within_reach(b, D435, dn.class_extent.get(c), dn.max_range, dn.gate_ratio)  # noqa: E731
            res = evaluate_detector(d, [(f.image, f.boxes) for f in pooled], ignores=[f.ignore for f in pooled],
                                    keep=in_reach)
            print_table(res, f"{' + '.join(sites)} route frames, objects within the depth stage's reach "
                             f"({dn.max_range} m), {what}")
            keep("sites_route_in_reach", res)
    if random_scenes:
        val = load_split(DEFAULT_ROOT, "val", random_scenes)
        if val:
            res = evaluate_detector(base, [(v.image, [(OBJECT_CLASSES[l], tuple(b)) for l, b in zip(v.labels, v.boxes)])
                                           for v in val])
            print_table(res, "held-apart random scenes (320x240, base pass)")
            keep("random_val", res)
    t = time_per_frame(model, repeats, sample_images)
    typer.echo(f"passes: " + "; ".join(f"{n}: {', '.join(c)}" for n, c in passes.items()))
    typer.echo(f"one core (onnxruntime, 1 thread), a 640x480 frame (letterbox + network + decoding), median: every "
               f"class {t['ms_per_frame_640x480']:.1f} ms (CPU {t['cpu_ms_per_frame_640x480']:.1f} ms); base pass "
               f"alone {t['base_ms_per_frame_640x480']:.1f} ms; " +
               "; ".join(f"pass {k[5:-3]} {v:.1f} ms" for k, v in t.items() if k.startswith("pass_")))
    report["timing_one_core"] = {k: round(v, 2) for k, v in t.items()}
    if json_out:
        json_out.parent.mkdir(parents=True, exist_ok=True)
        json_out.write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    app()
