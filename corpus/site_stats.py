"""``cnlu-sites``: check the simulated sites against the paper's yardsticks.

- ``stats``: share of route camera frames per scene label, and how many objects are *seen*
  from each label's frames (visible with at least ``--min-pixels`` pixels, counted at full
  D435 resolution, closer than ``--max-range`` in the ground-truth id image of at least one
  frame with that label), next to the targets of the paper's Tables 1-2;
- ``check``: grounds the paper's six instructions per site in the site's true world from the
  start pose (nearest/farthest by Euclidean distance among objects of the class [and
  colour] in the scene) and checks each picks exactly one object, and that ignoring the
  scene picks a different one (so observation filtering matters);
- ``validate``: validate site files, printing the problem if one is broken;
- ``plan``: draw a site's floor plan (walls, doors, regions, objects, route) to a PNG.
"""
from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

from shared.camera import D435
from shared.site import Site, SiteError, load_site, site_path
from shared.vocabulary import COLORS
from simulator.driver import route_trajectory
from simulator.rgbd import CameraConfig, RGBDCamera
from simulator.world import SimWorld

app = typer.Typer(help="Simulated sites: statistics against the paper's tables, instruction checks, validation, plans.",
                  no_args_is_help=True)
console = Console()

INSTRUCTIONS = Path(__file__).resolve().parent / "paper_instructions.json"

#: the paper's yardsticks: share of route frames per label and objects seen from them
TARGETS: dict[str, dict] = {
    "site1": {"objects": 37, "share": {"hallway": 0.15, "kitchen": 0.36}, "seen": {"hallway": 4, "kitchen": 29}},
    "site2": {"objects": 36, "share": {"parking_lot": 0.44, "office": 0.24, "laboratory": 0.22},
              "seen": {"parking_lot": 3, "office": 29, "laboratory": 7}},
}


@dataclass
class SiteStats:
    frames: int
    share: dict[str, float]           # label -> share of camera frames
    seen: dict[str, set[str]]         # label -> object ids seen from that label's frames
    objects: int


def route_stats(site: Site, camera_hz: float = 5.0, scale: float = 0.5, max_range: float = 6.0,
                min_pixels: int = 30) -> SiteStats:
    """Frame shares and objects seen per label along the site's route (camera frames at
    ``camera_hz``, id images rendered at ``scale`` of the D435 resolution)."""

    world = SimWorld.from_site(site)
    cam = RGBDCamera(D435.scaled(scale), config=CameraConfig.ideal())
    min_px = min_pixels * scale * scale
    poses = route_trajectory(site, camera_hz)
    counts: dict[str, int] = {}
    seen: dict[str, set[str]] = {}
    for pose in poses:
        _, truth = cam.render(world, pose, color=False)
        label = truth.label or "unknown"
        counts[label] = counts.get(label, 0) + 1
        near = truth.ids[(truth.depth <= max_range) & (truth.ids >= 0)]
        idx, n = np.unique(near, return_counts=True)
        seen.setdefault(label, set()).update(world.object_ids[i] for i in idx[n >= min_px])
    total = sum(counts.values())
    return SiteStats(frames=total, share={k: v / total for k, v in counts.items()}, seen=seen,
                     objects=len(site.objects))


def _box_distance(p: np.ndarray, pose, size) -> np.ndarray:
    """Distance from points (N,2) to an oriented rectangle (0 inside)."""
    x, y, yaw = pose
    c, sn = np.cos(yaw), np.sin(yaw)
    d = p - [x, y]
    local = np.column_stack([c * d[:, 0] + sn * d[:, 1], -sn * d[:, 0] + c * d[:, 1]])
    q = np.abs(local) - np.asarray(size[:2]) / 2
    return np.hypot(np.maximum(q[:, 0], 0), np.maximum(q[:, 1], 0))


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip(((p - a) @ ab) / max(ab @ ab, 1e-12), 0, 1)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


def route_clearance(site: Site, rate_hz: float = 5.0) -> tuple[float, str]:
    """Smallest distance from the driven route to any obstacle footprint (objects,
    furniture, solid wall pieces), and what that obstacle is."""

    p = np.array([[q.x, q.y] for q in route_trajectory(site, rate_hz)])
    best, what = np.inf, ""
    for o in site.objects:
        d = _box_distance(p, o.pose, o.size).min()
        if d < best:
            best, what = d, f"object {o.id}"
    for f in site.furniture:
        d = _box_distance(p, f.pose, f.size).min()
        if d < best:
            best, what = d, f"furniture {f.kind} at {f.pose[:2]}"
    for w in site.walls:
        for a, b in w.solid_segments():
            d = _segment_distance(p, a, b).min() - w.thickness / 2
            if d < best:
                best, what = d, f"wall {w.a}->{w.b}"
    return float(best), what


# --- grounding the paper's instructions in the true world --------------------------------
@dataclass
class Query:
    text: str
    cls: str
    scenes: list[str]
    color: str | None
    relation: str | None  # nearest / farthest / None


def parse_instruction(entry: dict) -> Query:
    words = re.findall(r"[a-z_]+", entry["text"].lower())
    color = next((w for w in words if w in COLORS), None) if entry.get("color") else None
    rel = "nearest" if "nearest" in words else "farthest" if "farthest" in words else None
    return Query(entry["text"], entry["classes"][0], list(entry["scenes"]), color, rel)


def ground(site: Site, q: Query, use_scene: bool = True) -> list[str]:
    """Object ids the query picks in the true world, from the start pose."""
    start = np.array([site.start.x, site.start.y])
    cands = [o for o in site.objects if o.cls == q.cls and (q.color is None or o.color == q.color)
             and (not use_scene or site.object_scene(o) in q.scenes)]
    if not cands:
        return []
    if q.relation is None:
        return [o.id for o in cands]
    d = np.array([np.hypot(*(np.asarray(o.pose[:2]) - start)) for o in cands])
    best = d.min() if q.relation == "nearest" else d.max()
    return [o.id for o, di in zip(cands, d) if abs(di - best) < 1e-9]


def check_site(site: Site, entries: list[dict]) -> list[tuple[str, list[str], list[str], bool]]:
    """(instruction, picked with scene, picked without scene, ok) per instruction."""
    out = []
    for e in entries:
        q = parse_instruction(e)
        with_scene, without = ground(site, q, True), ground(site, q, False)
        ok = len(with_scene) == 1 and without != with_scene
        out.append((q.text, with_scene, without, ok))
    return out


def _load(name: str) -> Site:
    try:
        return load_site(site_path(name))
    except SiteError as e:
        console.print(f"[red]{e}[/red]")
        raise typer.Exit(1)


@app.command()
def stats(sites: list[str] = typer.Argument(None, help="site names or files (default: site1 site2)"),
          max_range: float = typer.Option(6.0, help="an object counts as seen only closer than this (m)"),
          min_pixels: int = typer.Option(30, help="visible pixels (at 640x480) for an object to count as seen"),
          scale: float = typer.Option(0.5, help="render the id images at this fraction of 640x480"),
          camera_hz: float = typer.Option(5.0, help="camera frame rate along the route")):
    """Per-label share of route frames and objects seen from each label's frames, vs the paper's targets."""
    for name in sites or ["site1", "site2"]:
        site = _load(name)
        st = route_stats(site, camera_hz, scale, max_range, min_pixels)
        tgt = TARGETS.get(site.name, {"share": {}, "seen": {}, "objects": None})
        t = Table(title=f"{site.name}: {st.objects} objects (target {tgt['objects']}), {st.frames} camera frames "
                        f"at {camera_hz:g} Hz")
        for col in ("label", "share of frames", "target", "objects seen", "target", "objects in region"):
            t.add_column(col, justify="right" if col != "label" else "left")
        for label in sorted(st.share, key=lambda l: -st.share[l]):
            in_region = sum(1 for o in site.objects if site.object_scene(o) == label)
            ts, to = tgt["share"].get(label), tgt["seen"].get(label)
            t.add_row(label, f"{st.share[label]:.3f}", "" if ts is None else f"{ts:.2f}", str(len(st.seen[label])),
                      "" if to is None else str(to), str(in_region))
        union = set().union(*st.seen.values()) if st.seen else set()
        clear, what = route_clearance(site)
        t.caption = (f"seen from any frame: {len(union)} of {st.objects}; seen = >= {min_pixels} px within "
                     f"{max_range:g} m; route clearance {clear:.2f} m ({what})")
        console.print(t)


@app.command()
def check(sites: list[str] = typer.Argument(None, help="site names (default: site1 site2)")):
    """Ground the paper's instructions in each site's true world; exit 1 if one is not unique or OF would not matter."""
    entries = json.loads(INSTRUCTIONS.read_text())
    bad = 0
    for name in sites or ["site1", "site2"]:
        site = _load(name)
        t = Table(title=f"{site.name}: paper instructions grounded from the start pose")
        for col in ("instruction", "picks", "ignoring the scene", "ok"):
            t.add_column(col)
        for text, w, wo, ok in check_site(site, entries[site.name]):
            bad += not ok
            t.add_row(text, ", ".join(w) or "-", ", ".join(wo) or "-", "[green]yes[/green]" if ok else "[red]NO[/red]")
        console.print(t)
    raise typer.Exit(1 if bad else 0)


@app.command()
def validate(files: list[Path] = typer.Argument(..., help="site files to validate")):
    """Validate site files; print what is wrong with a broken one (exit 1)."""
    bad = 0
    for f in files:
        try:
            s = load_site(f)
            console.print(f"[green]ok[/green] {f}: {s.name}, {len(s.regions)} regions, {len(s.objects)} objects")
        except SiteError as e:
            bad += 1
            console.print(f"[red]{e}[/red]")
    raise typer.Exit(1 if bad else 0)


@app.command()
def plan(site: str = typer.Argument("site1", help="site name or file"),
         out: Path = typer.Option(Path("out/sites/plan.png"), help="PNG to write")):
    """Draw the site's floor plan: regions by label, walls and doors, objects, route and start pose."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon

    s = _load(site)
    fig, ax = plt.subplots(figsize=(14, 10))
    cmap = plt.get_cmap("Pastel1")
    for i, label in enumerate(s.labels):
        for r in s.regions:
            if r.label == label:
                ax.add_patch(Polygon(r.polygon, closed=True, fc=cmap(i), ec="none", alpha=0.8))
                c = np.mean(r.polygon, axis=0)
                ax.text(c[0], c[1], f"{r.name}\n({label})", ha="center", va="center", fontsize=9, alpha=0.6)
    for w in s.walls:
        for a, b in w.solid_segments():
            ax.plot([a[0], b[0]], [a[1], b[1]], "k-", lw=2.5)
    wp = np.array([s.start_pose[:2]] + s.route.waypoints)
    ax.plot(wp[:, 0], wp[:, 1], "--", color="tab:blue", lw=1)
    ax.plot(*s.start_pose[:2], "b^", ms=10)
    for o in s.objects:
        ax.plot(o.pose[0], o.pose[1], "o", color="k", ms=3)
        ax.text(o.pose[0], o.pose[1], f" {o.id}:{o.color[:3]} {o.cls}", fontsize=6)
    for f in s.furniture:
        ax.add_patch(Polygon(_footprint(f.pose, f.size), closed=True, fc="tan", ec="brown", alpha=0.5))
    ax.set_aspect("equal")
    ax.set_xlim(s.bounds[0] - 1, s.bounds[2] + 1)
    ax.set_ylim(s.bounds[1] - 1, s.bounds[3] + 1)
    ax.set_title(f"{s.name}: {len(s.objects)} objects")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110, bbox_inches="tight")
    console.print(f"wrote {out}")


def _footprint(pose, size) -> np.ndarray:
    x, y, yaw = pose
    c, sn = np.cos(yaw), np.sin(yaw)
    pts = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * np.array(size[:2]) / 2
    return pts @ np.array([[c, sn], [-sn, c]]) + [x, y]


if __name__ == "__main__":
    app()
