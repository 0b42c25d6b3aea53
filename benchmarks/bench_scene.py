"""Benchmark of the scene classifier with the trained detector: per-frame accuracy against the
true region along each site's route, and the confusion matrix.

    .venv/bin/python benchmarks/bench_scene.py              # every camera frame of both routes
    .venv/bin/python benchmarks/bench_scene.py --site-labels  # classifier restricted to the site's labels

Route frames come from ``python -m perception_worker.training render-sites`` (cached in
data/scene/, 320x240); the scene model (robot_agent/models/scene_model.json) was learned
from random-pose frames, not from these.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import typer  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

from perception_worker.training.cli import SCENE_ROOT, SHIPPED, site_cache  # noqa: E402
from perception_worker.training.scene import confusion, detect_frames, run_route  # noqa: E402
from perception_worker.training.site_frames import load_frames  # noqa: E402
from robot_agent.scene_classifier import DEFAULT_MODEL, SceneModel  # noqa: E402
from shared.detectors import load_detector  # noqa: E402
from shared.site import load_site, site_path  # noqa: E402

app = typer.Typer(add_completion=False)


def print_confusion(m: np.ndarray, labels: list[str], title: str, console: Console) -> None:
    t = Table(title=title)
    t.add_column("true \\ predicted")
    for lab in labels:
        t.add_column(lab[:11], justify="right")
    t.add_column("recall", justify="right")
    for i, lab in enumerate(labels):
        n = m[i].sum()
        if n == 0:
            continue
        t.add_row(lab, *[str(v) for v in m[i]], f"{m[i, i] / n:.3f}")
    console.print(t)


@app.command()
def main(sites: list[str] = typer.Option(["site1", "site2"], "--site"),
         model: Path = typer.Option(DEFAULT_MODEL, help="scene model"),
         detector: Path = typer.Option(SHIPPED, help="ONNX detector"),
         site_labels: bool = typer.Option(False, help="restrict the classifier to the labels of the site"),
         root: Path = typer.Option(SCENE_ROOT)) -> None:
    """Per-frame scene-label accuracy and confusion matrix along each site's route."""
    import json
    console = Console(width=200)
    scene_model = SceneModel.from_json(json.loads(model.read_text()))
    det = load_detector("cnlu", detector, threads=1)
    for s in sites:
        path = site_cache(s, "route", root)
        if not path.exists():
            console.print(f"{path} missing: run `python -m perception_worker.training render-sites --site {s}`")
            continue
        frames = [f for f in load_frames(path) if f.label]
        labels = load_site(site_path(s)).labels if site_labels else None
        pred = run_route(scene_model, detect_frames(det, frames), labels)
        truth = [f.label for f in frames]
        acc = float(np.mean([p == t for p, t in zip(pred, truth)]))
        names = sorted(set(truth) | set(pred))
        print_confusion(confusion(truth, pred, names), names,
                        f"{s}: {acc:.3f} per-frame accuracy over {len(frames)} route frames"
                        f"{' (site labels only)' if site_labels else ''}", console)


if __name__ == "__main__":
    app()
