"""Benchmark of the scene classifier with the trained detector: per-frame accuracy against the
true region along each site's route, and the confusion matrix.

    .venv/bin/python benchmarks/bench_scene.py              # every 2nd camera frame (2.5 Hz) of both routes
    .venv/bin/python benchmarks/bench_scene.py --site-labels  # classifier restricted to the site's labels
    .venv/bin/python benchmarks/bench_scene.py --plot out/scene_labels_route.png --json out/bench_scene.json

Route frames come from ``python -m training render-sites`` (cached in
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

from training.cli import SCENE_ROOT, SHIPPED, site_cache  # noqa: E402
from training.scene import confusion, detect_frames, run_route, simulate_scans  # noqa: E402
from training.site_frames import load_frames  # noqa: E402
from robot_agent.scene_classifier import DEFAULT_MODEL, SceneModel  # noqa: E402
from detectors import load_detector  # noqa: E402
from shared.site import load_site, site_path  # noqa: E402

app = typer.Typer(add_completion=False)


def plot_routes(results: list[dict], path: Path) -> None:
    """One panel per site: true and predicted scene label of every route frame, mismatches marked."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    labels = sorted({lab for r in results for lab in r["truth"] + r["pred"]})
    colours = {lab: plt.get_cmap("tab10")(i % 10) for i, lab in enumerate(labels)}
    fig, axes = plt.subplots(len(results), 1, figsize=(12, 1.9 * len(results) + 0.6), squeeze=False)
    for ax, r in zip(axes[:, 0], results):
        t = np.asarray(r["time_s"])
        dt = np.diff(t, append=t[-1] + (t[-1] - t[-2] if len(t) > 1 else 1.0))
        for row, key in ((1, "truth"), (0, "pred")):
            ax.bar(t, 0.8, width=dt, bottom=row - 0.4, align="edge", color=[colours[v] for v in r[key]], linewidth=0)
        wrong = [k for k, (a, b) in enumerate(zip(r["truth"], r["pred"])) if a != b]
        ax.scatter(t[wrong], np.full(len(wrong), -0.6), marker="|", color="k", s=30)
        ax.set_yticks([1, 0, -0.6], ["true", "predicted", "wrong"])
        ax.set_ylim(-0.9, 1.5)
        ax.set_xlim(t[0], t[-1] + dt[-1])
        ax.set_title(f"{r['site']}: {r['accuracy']:.1%} of {len(t)} route frames labelled right", fontsize=10)
    axes[-1, 0].set_xlabel("time along the route (s)")
    fig.legend(handles=[Patch(color=colours[lab], label=lab) for lab in labels], loc="lower center",
               ncol=len(labels), fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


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
         detector: Path = typer.Option(None, help="ONNX detector (default: the one the scene model names)"),
         site_labels: bool = typer.Option(False, help="restrict the classifier to the labels of the site"),
         objects_only: bool = typer.Option(False, help="leave out the model's appearance term (objects only)"),
         no_odometry: bool = typer.Option(False, help="give the classifier no odometry (no look-ahead correction)"),
         no_scan: bool = typer.Option(False, help="give the classifier no LIDAR scans (no room-shape term)"),
         plot: Path = typer.Option(None, help="write a PNG of true vs predicted labels along each route"),
         json_out: Path = typer.Option(None, "--json", help="write accuracy and confusion matrices as JSON"),
         root: Path = typer.Option(SCENE_ROOT),
         scale: float = typer.Option(None, help="route frames of this resolution (fraction of 640x480; default: "
                                     "the scene model's)")) -> None:
    """Per-frame scene-label accuracy and confusion matrix along each site's route."""
    import json
    console = Console(width=200)
    scene_model = SceneModel.from_json(json.loads(model.read_text()))
    passes = scene_model.meta.get("detector_passes", "base")
    if scale is None:
        scale = scene_model.meta.get("frame_size", [320, 240])[0] / 640
    from robot_agent.scene_classifier import scene_detector_path
    detector = detector or scene_detector_path(scene_model) or SHIPPED   # default: the model's own detector
    det = load_detector("cnlu", detector, threads=1, passes=passes)  # as the robot runs it
    results = []
    for s in sites:
        path = site_cache(s, "route", root, scale)
        if not path.exists():
            console.print(f"{path} missing: run `python -m training render-sites --site {s}`")
            continue
        frames = [f for f in load_frames(path) if f.label]
        labels = load_site(site_path(s)).labels if site_labels else None
        pred = run_route(scene_model, detect_frames(det, frames), labels,
                         images=None if objects_only else [f.image for f in frames],
                         poses=None if no_odometry else [f.pose for f in frames],
                         scans=None if no_scan or scene_model.room is None else simulate_scans(s, frames, seed=2))
        truth = [f.label for f in frames]
        acc = float(np.mean([p == t for p, t in zip(pred, truth)]))
        names = sorted(set(truth) | set(pred))
        m = confusion(truth, pred, names)
        print_confusion(m, names, f"{s}: {acc:.3f} per-frame accuracy over {len(frames)} route frames"
                        f"{' (site labels only)' if site_labels else ''}{' (objects only)' if objects_only else ''}"
                        f"{' (no odometry)' if no_odometry else ''}"
                        f"{' (no scans)' if no_scan and scene_model.room is not None else ''}",
                        console)
        results.append({"site": s, "accuracy": acc, "frames": len(frames), "labels": names,
                        "confusion": m.tolist(), "truth": truth, "pred": pred,
                        "time_s": [f.seq / 10.0 for f in frames]})  # seq: 10 Hz drive step
    if results:
        total = sum(r["frames"] for r in results)
        console.print(f"all sites: {sum(r['accuracy'] * r['frames'] for r in results) / total:.3f} "
                      f"per-frame accuracy over {total} frames")
    if plot and results:
        plot_routes(results, plot)
        console.print(f"wrote {plot}")
    if json_out and results:
        json_out.parent.mkdir(parents=True, exist_ok=True)
        json_out.write_text(json.dumps({"detector": str(detector), "scene_model": str(model), "site_labels": site_labels,
                                        "objects_only": objects_only, "odometry": not no_odometry,
                                        "scans": scene_model.room is not None and not no_scan,
                                        "sites": [{k: v for k, v in r.items() if k not in ("truth", "pred", "time_s")}
                                                  for r in results]}, indent=1))


if __name__ == "__main__":
    app()
