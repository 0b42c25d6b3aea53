"""A contact sheet of a drive through a site: for ``frames`` moments spread along the route,
the colour image, the depth image (colour-mapped, no-return pixels black) and the scene label:
the true one (ground truth: the region the robot is in) and, when the trained detector
(``detectors/models/cnlu_detector.onnx``) and the scene model
(``robot_agent/models/scene_model.json``) exist, the scene classifier's. A floor plan marks
where each frame was taken.

    python -m experiments.contact_sheet --site corpus/sites/site1.json --out out/contact_sheet.png
    python -m experiments.contact_sheet --site site2 --frames 12 --no-classifier

The classifier is the robot's virtual sensor and smooths over time, so its label for a shown
frame is the one it holds after filtering the ``warmup`` camera frames (2.5 Hz, at the
detector's 320x240) leading up to it, starting from its prior: what the robot would report
after driving those seconds. From Python: :func:`make_contact_sheet`.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from detectors.cnlu import DEFAULT_MODEL as DETECTOR_MODEL
from robot_agent.scene_classifier import DEFAULT_MODEL, SceneClassifier, load_scene_detector
from shared.camera import D435
from shared.geometry import Pose2D
from shared.site import Site, load_site, site_path
from shared.vocabulary import SCENE_LABELS
from simulator.driver import route_trajectory
from simulator.rgbd import RGBDCamera
from simulator.world import SimWorld

CAMERA_HZ = 5.0            # the robot's camera rate along the route
CLASSIFIER_EVERY = 2       # the classifier sees every 2nd camera frame (2.5 Hz), as in its evaluation
CLASSIFIER_SCALE = 0.5     # ... at 320x240
DEPTH_MAX_MM = 10_000

console = Console(stderr=True)


@dataclass
class SheetFrame:
    index: int                 # camera frame index along the route (5 Hz)
    stamp: float               # seconds since the start of the drive
    pose: Pose2D               # true pose, site frame
    true_label: str | None
    predicted_label: str | None = None
    color: np.ndarray | None = field(default=None, repr=False)
    depth: np.ndarray | None = field(default=None, repr=False)


@dataclass
class ContactSheet:
    path: Path
    site: str
    frames: list[SheetFrame]
    classifier: str | None     # what labelled the frames besides the ground truth (None: nothing)

    @property
    def agreement(self) -> float | None:
        """Share of shown frames where the classifier's label equals the true one."""
        if self.classifier is None:
            return None
        return float(np.mean([f.predicted_label == f.true_label for f in self.frames]))


def load_scene_classifier(site: Site):
    """The trained detector and scene classifier restricted to the site's labels, or ``None``
    (and why) when the model files are missing."""

    for p in (DETECTOR_MODEL, DETECTOR_MODEL.with_suffix(".json"), DEFAULT_MODEL):
        if not p.exists():
            return None, f"{p.relative_to(Path(__file__).resolve().parents[1])} not found"

    try:
        clf = SceneClassifier.load(labels=site.labels)
    except (ValueError, KeyError):  # the model does not know one of the site's labels: use all it knows
        clf = SceneClassifier.load()
    clf.detector = load_scene_detector(clf.model)  # as the robot runs it
    return clf, f"scene classifier ({clf.detector.path.name} + {DEFAULT_MODEL.name})"


def pick_frames(world: SimWorld, poses: list[Pose2D], frames: int, warmup: int, every: int = 8) -> list[int]:
    """Camera-frame indices of the shown frames: at least one per scene label the route passes
    through (while ``frames`` allows), the rest spread along the route; within its stretch each
    pick is the frame that shows the most objects (a cheap low-resolution id render of every
    ``every``-th frame decides), not a blank wall. Each leaves room for the classifier's warm-up."""
    first = min(warmup * CLASSIFIER_EVERY, len(poses) - 1)
    cand = np.arange(first, len(poses), every)
    probe = RGBDCamera(D435.scaled(0.1))
    score, labels = np.zeros(len(cand)), []
    for i, k in enumerate(cand):
        _, truth = probe.render(world, poses[k], color=False)
        ids, n = np.unique(truth.ids[truth.ids >= 0], return_counts=True)
        score[i] = np.count_nonzero(n >= 2) + 1e-4 * n.sum()
        labels.append(truth.label)
    chosen: list[int] = []
    gap = max(len(cand) // (2 * max(frames, 1)), 1)  # keep picks apart

    def take(idx: np.ndarray, apart: int) -> None:
        idx = np.array([i for i in idx if all(abs(i - j) >= apart for j in chosen)], int)
        if len(idx) and len(chosen) < frames:
            chosen.append(int(idx[np.argmax(score[idx])]))

    for lab in dict.fromkeys(labels):  # each label, in the order the route meets them
        take(np.flatnonzero(np.array([x == lab for x in labels])), 1)
    for seg in np.array_split(np.arange(len(cand)), max(frames, 1)):
        if not any(c in seg for c in chosen):
            take(seg, gap)
    for seg in np.array_split(np.arange(len(cand)), max(frames, 1)):  # spacing may leave slots free
        take(seg, gap)
    return sorted(int(cand[i]) for i in chosen)


def make_contact_sheet(site: str | Path | Site = "site1", out: str | Path = "out/contact_sheet.png",
                       frames: int = 8, classifier: bool | None = None, warmup: int = 12, scale: float = 1.0,
                       seed: int = 0, progress: bool = True) -> ContactSheet:
    """Render ``frames`` camera frames spread along ``site``'s route and save the contact sheet
    PNG at ``out``. ``classifier``: ``None`` uses the scene classifier when its model files
    exist, ``False`` never, ``True`` requires it (``FileNotFoundError`` otherwise). ``scale``
    shrinks the shown frames (1.0 = 640x480). Returns what was drawn."""
    s = site if isinstance(site, Site) else load_site(site_path(str(site)))
    out = Path(out)
    world = SimWorld.from_site(s)
    poses = route_trajectory(s, CAMERA_HZ)
    shown = pick_frames(world, poses, frames, warmup)
    clf, what = (None, "disabled") if classifier is False else load_scene_classifier(s)
    if classifier and clf is None:
        raise FileNotFoundError(f"the scene classifier is not available: {what}")
    camera = RGBDCamera(D435.scaled(scale))
    small = RGBDCamera(D435.scaled(CLASSIFIER_SCALE)) if clf is not None else None
    rng = np.random.default_rng(seed)
    # the classifier frames leading up to each shown frame (2.5 Hz, ending at the shown one)
    windows = {k: (list(range(k, -1, -CLASSIFIER_EVERY))[:warmup][::-1] if clf is not None else []) for k in shown}
    total = len(shown) + sum(len(w) for w in windows.values())
    result: list[SheetFrame] = []
    with Progress(TextColumn("[bold]contact sheet[/bold] {task.description}"), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), console=console, disable=not progress, transient=False) as bar:
        task = bar.add_task(s.name, total=total)
        for k in shown:
            pose = poses[k]
            sf = SheetFrame(index=k, stamp=k / CAMERA_HZ, pose=pose, true_label=s.label_at((pose.x, pose.y)))
            if clf is not None:
                clf.reset()
                for j in windows[k]:
                    frame, _ = small.render(world, poses[j], rng)
                    sf.predicted_label = clf.label_frame(frame.color)
                    bar.advance(task)
            frame, truth = camera.render(world, pose, rng)
            sf.color, sf.depth = frame.color, frame.depth
            result.append(sf)
            bar.advance(task)
    sheet = ContactSheet(path=out, site=s.name, frames=result, classifier=what if clf is not None else None)
    draw(sheet, s)
    return sheet


def _label_colours() -> dict[str, tuple]:
    import matplotlib.pyplot as plt
    cmap = plt.get_cmap("tab10")
    return {lab: cmap(i) for i, lab in enumerate(SCENE_LABELS)}


def draw(sheet: ContactSheet, site: Site) -> Path:
    """Lay the frames out (colour over depth, labels under each) with a floor plan; write the PNG."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch, Polygon

    colours = _label_colours()
    n = len(sheet.frames)
    cols = min(4, n)
    groups = -(-n // cols)
    cell_w, cell_h, plan_h = 4.0, 3.0, 5.0  # inches; frames are 4:3
    height = groups * (2 * cell_h + 0.9) + plan_h + 1.2
    fig = plt.figure(figsize=(cols * cell_w + 1.0, height))
    outer = fig.add_gridspec(groups + 1, 1, height_ratios=[2 * cell_h] * groups + [plan_h], left=0.01,
                             right=1 - 0.9 / (cols * cell_w + 1.0), top=1 - 0.9 / height, bottom=0.02,
                             hspace=0.9 * (groups + 1) / (groups * 2 * cell_h + plan_h))
    inner = [outer[g].subgridspec(2, cols, hspace=0.03, wspace=0.04) for g in range(groups)]
    depth_cmap = plt.get_cmap("turbo").with_extremes(bad="black")
    for i, f in enumerate(sheet.frames):
        g, c = divmod(i, cols)
        ax_rgb = fig.add_subplot(inner[g][0, c])
        ax_rgb.imshow(f.color)
        ax_rgb.set_axis_off()
        ax_rgb.set_title(f"#{i + 1}  t = {f.stamp:.0f} s   ({f.pose.x:.1f}, {f.pose.y:.1f}, "
                         f"{np.degrees(f.pose.yaw):.0f}°)", fontsize=9)
        ax_d = fig.add_subplot(inner[g][1, c])
        d = np.ma.masked_equal(f.depth, 0).astype(float) / 1000.0
        im = ax_d.imshow(d, cmap=depth_cmap, vmin=0.2, vmax=DEPTH_MAX_MM / 1000.0)
        ax_d.set_axis_off()
        text = f"true: {f.true_label}"
        if sheet.classifier is not None:
            ok = f.predicted_label == f.true_label
            text += f"   classifier: {f.predicted_label} {'✓' if ok else '✗'}"
        ax_d.text(0.5, -0.02, text, transform=ax_d.transAxes, ha="center", va="top", fontsize=9,
                  bbox=dict(boxstyle="round,pad=0.25", fc=colours.get(f.true_label, (0.8, 0.8, 0.8)), alpha=0.35,
                            ec="none"))
    top = inner[0][1, -1].get_position(fig)
    cax = fig.add_axes([top.x1 + 0.01, top.y0, 0.012, top.height])
    fig.colorbar(im, cax=cax, label="depth (m); black: none")
    # floor plan: regions by label, walls, route, where each frame was taken
    ax = fig.add_subplot(outer[-1])
    for r in site.regions:
        ax.add_patch(Polygon(r.polygon, closed=True, fc=colours.get(r.label, (0.8, 0.8, 0.8)), alpha=0.25, ec="none"))
    for w in site.walls:
        for a, b in w.solid_segments():
            ax.plot([a[0], b[0]], [a[1], b[1]], "k-", lw=2)
    route = np.array([site.start_pose[:2]] + site.route.waypoints)
    ax.plot(route[:, 0], route[:, 1], "--", color="0.4", lw=1)
    for o in site.objects:
        ax.plot(o.pose[0], o.pose[1], ".", color="0.2", ms=3)
    for i, f in enumerate(sheet.frames):
        ax.annotate("", xy=(f.pose.x + 0.9 * np.cos(f.pose.yaw), f.pose.y + 0.9 * np.sin(f.pose.yaw)),
                    xytext=(f.pose.x, f.pose.y), arrowprops=dict(arrowstyle="->", color="k", lw=1.2))
        ax.text(f.pose.x, f.pose.y, f" {i + 1}", fontsize=10, fontweight="bold", va="bottom")
    ax.set_aspect("equal")
    ax.set_xlim(site.bounds[0] - 0.5, site.bounds[2] + 0.5)
    ax.set_ylim(site.bounds[1] - 0.5, site.bounds[3] + 0.5)
    ax.tick_params(labelsize=8)
    ax.legend(handles=[Patch(color=colours[lab], alpha=0.5, label=lab) for lab in site.labels], loc="upper left",
              bbox_to_anchor=(1.0, 1.0), fontsize=8, frameon=False)
    title = f"{sheet.site}: {n} frames of the drive along the route (RGB, depth, scene label)"
    if sheet.classifier is not None:
        title += f" — {sheet.classifier}: {sheet.agreement:.0%} of shown frames right"
    else:
        title += " — ground-truth labels only (no trained scene classifier found)"
    fig.suptitle(title, fontsize=12)
    sheet.path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(sheet.path, dpi=80, bbox_inches="tight")
    plt.close(fig)
    return sheet.path


app = typer.Typer(add_completion=False, help=__doc__.split("\n\n")[0])


@app.command()
def cli(site: str = typer.Option("site1", help="site name (corpus/sites) or site file"),
        out: Path = typer.Option(Path("out/contact_sheet.png"), help="PNG to write"),
        frames: int = typer.Option(8, min=1, max=32, help="frames to show, spread along the route"),
        classifier: bool = typer.Option(True, help="label frames with the scene classifier too, when its model "
                                        "files exist"),
        warmup: int = typer.Option(12, min=1, help="classifier frames (2.5 Hz) filtered before each shown frame"),
        scale: float = typer.Option(1.0, min=0.1, max=1.0, help="resolution of the shown frames (1.0 = 640x480)"),
        seed: int = typer.Option(0, help="sensor-noise seed")):
    """Render a drive through a site and save a contact sheet of RGB, depth and scene labels."""
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    sheet = make_contact_sheet(site, out, frames, None if classifier else False, warmup, scale, seed)
    for i, f in enumerate(sheet.frames):
        pred = f"  classifier {f.predicted_label}" if sheet.classifier else ""
        console.print(f"  #{i + 1} t={f.stamp:6.1f} s  true {f.true_label}{pred}")
    extra = f"; {sheet.classifier}: {sheet.agreement:.0%} right" if sheet.classifier else \
        "; ground-truth labels only (no trained scene classifier found)"
    console.print(f"wrote {sheet.path} ({len(sheet.frames)} frames of {sheet.site}{extra})")


def main() -> None:
    app()


if __name__ == "__main__":
    main()
