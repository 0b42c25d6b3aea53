"""Benchmark of the shipped detector: mAP@0.5 per class on held-apart renders, ms per frame on one core.

    .venv/bin/python benchmarks/bench_detector.py                 # both sites' routes + random scenes
    .venv/bin/python benchmarks/bench_detector.py --every 4       # every 4th route frame
    .venv/bin/python benchmarks/bench_detector.py --json out/bench_detector.json

Site frames are every second camera frame of each route (2.5 Hz; the camera runs at 5 Hz), rendered at 320x240 by
``python -m perception_worker.training render-sites`` (cached under data/scene/); none of
them is a training scene. Random scenes are the held-apart ``val`` split of the training
generator. Timing: onnxruntime with one intra-op thread, a 640x480 frame in (letterbox,
inference, decoding), median of ``--repeats`` runs after warm-up.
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

from perception_worker.training.cli import SCENE_ROOT, SHIPPED, site_cache  # noqa: E402
from perception_worker.training.dataset import DEFAULT_ROOT, load_split  # noqa: E402
from perception_worker.training.evaluate import evaluate_detector, print_table  # noqa: E402
from perception_worker.training.site_frames import load_frames  # noqa: E402
from shared.detectors import load_detector  # noqa: E402
from shared.vocabulary import OBJECT_CLASSES  # noqa: E402

app = typer.Typer(add_completion=False)


def time_per_frame(model: Path, repeats: int, frames: list[np.ndarray]) -> dict[str, float]:
    det = load_detector("cnlu", model, threads=1)
    import cv2
    images = [cv2.resize(f, (640, 480), interpolation=cv2.INTER_LINEAR) for f in frames] or \
        [np.random.default_rng(0).integers(0, 255, (480, 640, 3), np.uint8)]
    for img in images[:5]:
        det.detect(img)
    total, net, cpu = [], [], []
    for k in range(repeats):
        img = images[k % len(images)]
        t0, c0 = time.perf_counter(), time.process_time()
        det.detect(img)
        total.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        x = np.zeros((1, 3, det.height, det.width), np.float32)
        t0 = time.perf_counter()
        det.session.run(None, {det.input_name: x})
        net.append(time.perf_counter() - t0)
    return {"ms_per_frame_640x480": 1000 * float(np.median(total)), "ms_network_only": 1000 * float(np.median(net)),
            "cpu_ms_per_frame_640x480": 1000 * float(np.median(cpu))}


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
    sample_images, report, pooled = [], {"model": str(model), "steps_trained": det.meta.get("steps_trained")}, []

    def keep(name: str, res: dict) -> None:
        report[name] = {"frames": res["frames"], "map_nav": round(res["map_nav"], 4), "map": round(res["map"], 4),
                        "ap": {c: round(v["ap"], 4) for c, v in res["per_class"].items()},
                        "objects": {c: v["n_gt"] for c, v in res["per_class"].items()}}

    for s in sites:
        path = site_cache(s, "route", root)
        if not path.exists():
            typer.echo(f"{path} missing: run `python -m perception_worker.training render-sites --site {s}`")
            continue
        frames = load_frames(path)[::every]
        sample_images += [f.image for f in frames[:: max(1, len(frames) // 50)]]
        res = evaluate_detector(det, [(f.image, f.boxes) for f in frames], ignores=[f.ignore for f in frames])
        print_table(res, f"{s} route frames (every {every})")
        keep(f"{s}_route", res)
        pooled += frames
    if len(sites) > 1 and pooled:
        res = evaluate_detector(det, [(f.image, f.boxes) for f in pooled], ignores=[f.ignore for f in pooled])
        print_table(res, f"{' + '.join(sites)} route frames together (every {every})")
        keep("sites_route", res)
    if random_scenes:
        val = load_split(DEFAULT_ROOT, "val", random_scenes)
        if val:
            res = evaluate_detector(det, [(v.image, [(OBJECT_CLASSES[l], tuple(b)) for l, b in zip(v.labels, v.boxes)])
                                          for v in val])
            print_table(res, "held-apart random scenes")
            keep("random_val", res)
    t = time_per_frame(model, repeats, sample_images)
    typer.echo(f"one core (onnxruntime, 1 thread): {t['ms_per_frame_640x480']:.1f} ms/frame median for a 640x480 "
               f"frame (letterbox + network + decoding); network alone {t['ms_network_only']:.1f} ms; CPU time "
               f"{t['cpu_ms_per_frame_640x480']:.1f} ms/frame (what one free core takes; the wall time counts "
               f"waiting for a busy machine)")
    report["timing_one_core"] = {k: round(v, 2) for k, v in t.items()}
    if json_out:
        json_out.parent.mkdir(parents=True, exist_ok=True)
        json_out.write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    app()
