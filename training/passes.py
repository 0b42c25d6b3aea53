"""The detector's passes: which input size reports which class.

The network is fully convolutional, so one checkpoint runs at several input sizes. At 320x240
(what it was trained at) far and small objects are a few pixels; at 640x480 (the camera's
resolution) they are resolved, while other classes fare no better or worse. The choice is made
per class on held-apart views of shuffled site layouts rendered at 640x480 from poses of the
sites' drive routes (split ``pass_sites``: never trained on, and not the sites' own object
arrangements, which are the benchmark): a class moves to a larger pass when its AP@0.5 there beats the base pass by more
than ``margin``. The base pass keeps its score threshold; every other pass gets the one with
the best F1 on its own classes. The result, ``RUN/passes.json``, is merged into the card by
``ship-model`` (``detectors.cnlu`` reads it).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from detectors import load_detector
from shared.site import load_site, site_path
from shared.vocabulary import OBJECT_CLASSES
from simulator.driver import route_trajectory
from simulator.ground_truth import ground_truth_boxes, site_camera
from simulator.site_layouts import shuffled_site
from simulator.world import SimWorld
from training.dataset import LAYOUT_SITES, SPLITS, VIEWS_PER_LAYOUT
from training.metrics import ap_per_class, f1_threshold

CANDIDATES: tuple[tuple[int, int], ...] = ((320, 240), (640, 480))
MARGIN = 0.02
PASS_SPLIT = "pass_sites"


def pass_file(run: Path, size: tuple[int, int]) -> Path:
    return Path(run) / f"best_{size[0]}x{size[1]}.onnx"


def export_pass(run: Path, size: tuple[int, int]) -> Path:
    """Export ``run/best.pt`` at input ``size`` (torch needed)."""
    import torch

    from training.export import export_onnx  # needs torch (the train extra)
    from training.model import CenterNetLite  # needs torch (the train extra)
    from training.train import TrainConfig  # needs torch (the train extra)

    ck = torch.load(Path(run) / "best.pt", weights_only=False)
    cfg = TrainConfig(**ck["config"])
    card = json.loads((Path(run) / "best.json").read_text())
    for k in ("input_size", "stride", "onnx_max_abs_diff_vs_torch", "onnx_heat_peak_flips_vs_torch", "passes"):
        card.pop(k, None)
    model = CenterNetLite(len(card["classes"]), cfg.width, cfg.neck, cfg.blocks)
    model.load_state_dict(ck["model"])
    return export_onnx(model, pass_file(run, size), size[0], size[1], card)


def selection_views(views: int, seed: int = 0) -> list[tuple[np.ndarray, list]]:
    """Held-apart 640x480 views with their boxes (split ``pass_sites``): each site's building
    with its objects shuffled (``shuffled_site``: none of the site's own objects, colours or
    places) seen from random camera poses of the site's drive route, so the objects appear at
    the distances and angles a driving robot sees them (many far, many at the image edge)."""

    rng = np.random.default_rng([seed, SPLITS[PASS_SPLIT], 0])
    sites = [load_site(site_path(s)) for s in LAYOUT_SITES]
    routes = [route_trajectory(s)[::2] for s in sites]
    camera = site_camera(1.0)
    out: list = []
    while len(out) < views:
        k = int(rng.integers(len(sites)))
        layout = shuffled_site(sites[k], rng)
        world = SimWorld.from_site(layout)
        for i in rng.choice(len(routes[k]), min(VIEWS_PER_LAYOUT, views - len(out)), replace=False):
            frame, truth = camera.render(world, routes[k][int(i)], rng)
            boxes, _ = ground_truth_boxes(world, camera, routes[k][int(i)], truth.ids)
            out.append((frame.color, boxes))
    return out


def assign(ap: dict[str, dict[str, dict]], names: list[str], margin: float = MARGIN) -> dict[str, str]:
    """Class → pass name: the base pass (``names[0]``) unless another beats it by more than ``margin``."""
    out = {}
    for cls in OBJECT_CLASSES:
        best = names[0]
        if ap[names[0]].get(cls, {}).get("n_gt", 0):
            for n in names[1:]:
                if ap[n][cls]["ap"] > ap[best][cls]["ap"] + (margin if best == names[0] else 0.0):
                    best = n
        out[cls] = best
    return out


def choose_passes(run: Path, views: int = 800, seed: int = 0, sizes: tuple[tuple[int, int], ...] = CANDIDATES,
                  margin: float = MARGIN, progress: bool = True) -> dict:
    """Measure every class at every size on the selection views; write and return ``run/passes.json``."""
    from rich.progress import track

    run = Path(run)
    card = json.loads((run / "best.json").read_text())
    base = tuple(card["input_size"])
    sizes = (base,) + tuple(s for s in sizes if tuple(s) != base)
    frames = selection_views(views, seed)
    frames = [(img, boxes) for img, boxes in frames if boxes] or frames   # views with objects
    truths = [boxes for _, boxes in frames]
    names = [f"{w}x{h}" for w, h in sizes]
    dets, ap = {}, {}
    for size, name in zip(sizes, names):
        file = run / "best.onnx" if size == base else export_pass(run, size)
        det = load_detector("cnlu", file, passes="base")
        images = (img for img, _ in frames)
        dets[name] = [det.detect(img, score_threshold=0.05)
                      for img in (track(images, total=len(frames), description=f"pass {name}") if progress else images)]
        ap[name] = ap_per_class(dets[name], truths, classes=OBJECT_CLASSES)
    chosen = assign(ap, names, margin)
    passes = []
    for size, name in zip(sizes, names):
        classes = [c for c in OBJECT_CLASSES if chosen[c] == name]
        if not classes and size != base:
            continue
        spec = {"input_size": list(size), "classes": classes}
        if size != base:
            spec["file"] = pass_file(run, size).name
            mine = set(classes)
            thr = f1_threshold([[d for d in ds if d.cls in mine] for ds in dets[name]],
                               [[(c, b) for c, b in t if c in mine] for t in truths])
            spec["score_threshold"] = round(thr["threshold"], 3)
        passes.append(spec)
    result = {"passes": passes,
              "pass_choice": {"rule": f"per class, AP@0.5 on {len(frames)} held-apart 640x480 views of shuffled site "
                                      f"layouts with objects, from random poses of the sites' routes (split "
                                      f"{PASS_SPLIT}, seed {seed}); a larger pass when it beats the base by more "
                                      f"than {margin}",
                              "ap": {c: {n: round(ap[n][c]["ap"], 3) for n in names} for c in OBJECT_CLASSES
                                     if ap[names[0]][c]["n_gt"]},
                              "objects": {c: ap[names[0]][c]["n_gt"] for c in OBJECT_CLASSES}}}
    (run / "passes.json").write_text(json.dumps(result, indent=1))
    return result
