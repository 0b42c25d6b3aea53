"""Figures of the paper's results (matplotlib, Agg, PNG).

- :func:`world_figure`: as the paper's Fig. 4, over the site's floor plan: (a) the exhaustive
  world model Υ (B), (b) the scene label of every stored observation along the route, (c) the
  compact world model Υ* (OF+AP) for one instruction, with its grounded target.
- :func:`table_bar_chart`: Table 1-2 as bars: perception runtime per instruction and mode.
"""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from shared.geometry import Pose2D  # noqa: E402
from shared.modes import TABLE_NAMES, Mode  # noqa: E402
from shared.site import load_site, site_path

LABEL_COLORS = {"hallway": "#8dd3c7", "kitchen": "#ffffb3", "laboratory": "#bebada", "office": "#fb8072",
                "parking_lot": "#80b1d3", "lobby": "#fdb462", "conference_room": "#b3de69", "storage": "#fccde5",
                "unknown": "#d9d9d9"}
OBJECT_COLORS = {"red": "#d62728", "blue": "#1f77b4", "green": "#2ca02c", "yellow": "#e6c000", "orange": "#ff7f0e",
                 "white": "#f0f0f0", "black": "#202020", "gray": "#8c8c8c", "brown": "#8c564b", "purple": "#9467bd",
                 "pink": "#e377c2", None: "#7f7f7f"}
MODE_COLORS = {Mode.B.table_name: "#4c4c4c", Mode.OF.table_name: "#6baed6", Mode.AP.table_name: "#fd8d3c",
               Mode.OF_AP.table_name: "#31a354"}


def floor_plan(ax, site) -> None:
    for r in site.regions:
        poly = np.asarray(r.polygon)
        ax.fill(poly[:, 0], poly[:, 1], color=LABEL_COLORS.get(r.label, "#eeeeee"), alpha=0.35, lw=0)
        c = poly.mean(axis=0)
        ax.text(c[0], c[1], r.label.replace("_", " "), ha="center", va="center", fontsize=6, color="#555555")
    for w in site.walls:
        for a, b in w.solid_segments():
            ax.plot([a[0], b[0]], [a[1], b[1]], color="#333333", lw=1.2)
    x0, y0, x1, y1 = site.bounds
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.tick_params(labelsize=6)


def _objects(ax, world, map_to_site: Pose2D, target=None) -> None:
    if not world.objects:
        return
    xy = map_to_site.transform_points(np.array([o.center[:2] for o in world.objects]))
    cols = [OBJECT_COLORS.get(o.color, "#7f7f7f") for o in world.objects]
    ax.scatter(xy[:, 0], xy[:, 1], s=18, c=cols, edgecolors="black", linewidths=0.5, zorder=3)
    for (x, y), o in zip(xy, world.objects):
        ax.text(x + 0.15, y + 0.15, o.cls, fontsize=4.5, zorder=4)
    if target is not None:
        t = map_to_site.transform_points(np.asarray(target[:2], float)[None, :])[0]
        ax.scatter([t[0]], [t[1]], s=160, facecolors="none", edgecolors="#d62728", linewidths=1.8, zorder=5)


def world_figure(site_name: str, exhaustive, compact, instruction: str, route: list[tuple[float, float, str]],
                 out_dir: Path, map_to_site: Pose2D | None = None, target=None) -> Path:
    """Fig. 4-style three panels for one site; ``route`` is (x, y, label) per stored observation (map frame)."""

    site = load_site(site_path(site_name))
    m2s = map_to_site if map_to_site is not None else site.start
    fig, axes = plt.subplots(1, 3, figsize=(15, 5.2), dpi=110)
    for ax in axes:
        floor_plan(ax, site)
    _objects(axes[0], exhaustive, m2s)
    axes[0].set_title(f"(a) exhaustive world model Υ (B): {len(exhaustive)} objects, {exhaustive.frames} frames", fontsize=8)
    if route:
        xy = m2s.transform_points(np.array([(x, y) for x, y, _ in route]))
        labels = [lab for _, _, lab in route]
        for lab in dict.fromkeys(labels):
            sel = np.array([lb == lab for lb in labels])
            axes[1].scatter(xy[sel, 0], xy[sel, 1], s=10, color=LABEL_COLORS.get(lab, "#999999"), edgecolors="#444444",
                            linewidths=0.3, label=lab.replace("_", " "), zorder=3)
        axes[1].legend(fontsize=5, loc="lower right", markerscale=1.2)
    axes[1].set_title(f"(b) scene label of each stored observation ({len(route)})", fontsize=8)
    _objects(axes[2], compact, m2s, target)
    axes[2].set_title(f"(c) compact Υ* (OF+AP) for “{instruction}”:\n{len(compact)} objects, {compact.frames} frames",
                      fontsize=8)
    fig.tight_layout()
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"fig4_{site_name}.png"
    fig.savefig(path)
    plt.close(fig)
    return path


def table_bar_chart(report: dict, out_dir: Path, modes=TABLE_NAMES, name: str = "table1_runtime.png") -> Path:
    """Perception runtime per instruction (rows of both sites) and mode, log scale."""
    rows = report["rows"]
    fig, ax = plt.subplots(figsize=(12, 4.5), dpi=110)
    x = np.arange(len(rows))
    w = 0.8 / len(modes)
    for i, m in enumerate(modes):
        ax.bar(x + (i - (len(modes) - 1) / 2) * w, [r["runtime"][m] for r in rows], w, label=m, color=MODE_COLORS[m])
    ax.set_yscale("log")
    ax.set_ylabel("perception runtime (s, log)")
    ax.set_xticks(x)
    ax.set_xticklabels([f"{r['site']}: {r['instruction']}" for r in rows], rotation=35, ha="right", fontsize=6)
    ratios = [r["runtime"][Mode.OF_AP.table_name] / r["runtime"][Mode.B.table_name] for r in rows]
    ax.set_title(f"perception runtime by mode (OF+AP/B median {np.median(ratios):.3f})", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / name
    fig.savefig(path)
    plt.close(fig)
    return path


def write_all(report: dict, out_dir: Path) -> list[Path]:
    return [table_bar_chart(report, out_dir)]
