"""The detector's data set: randomised simulator scenes rendered to compressed shards.

``render_dataset`` renders ``samples`` images with
``simulator.training_data.random_training_sample`` in a pool of spawned, nice'd
worker processes and writes ``<out>/<split>/shard_XXXX.npz`` (images uint8 N x H x W x 3,
per-image box counts, class indices and x0,y0,x1,y1 boxes). Every shard has its own seed
``(seed, split, shard)``, so a data set is reproduced exactly whatever the worker count.
"""
from __future__ import annotations

import json
import multiprocessing as mp
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from shared.camera import D435
from shared.site import load_site, site_path
from shared.vocabulary import OBJECT_CLASSES
from simulator.training_data import random_training_sample

SPLITS = {"train": 0, "val": 1, "test": 2, "train_sites": 3, "val_sites": 4, "pass_sites": 5}
SITE_LAYOUT_SPLITS = ("train_sites", "val_sites", "pass_sites")
LAYOUT_SITES = ("site1", "site2")
VIEWS_PER_LAYOUT = 5
GENERATORS = {"random": "simulator.training_data.random_training_sample",
              "site_layout": "simulator.site_layouts.layout_views"}
DEFAULT_ROOT = Path(__file__).resolve().parents[1] / "data" / "detector"


@dataclass
class Sample:
    image: np.ndarray  # H x W x 3 uint8 RGB
    boxes: np.ndarray  # N x 4 float32, x0,y0,x1,y1 pixels
    labels: np.ndarray  # N int64, index into OBJECT_CLASSES


def _init_worker(niceness: int) -> None:
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    try:
        os.nice(niceness)
    except OSError:
        pass


def render_shard(task: tuple[int, int, int, int, str, float]) -> tuple[int, int, float]:
    """Render one shard; returns (shard, images, seconds)."""
    seed, split_id, shard, n, out_dir, scale = task
    rng = np.random.default_rng([seed, split_id, shard])
    images, counts, labels, boxes = [], [], [], []
    t0 = time.perf_counter()
    for rgb, objs in _samples(split_id, n, rng, scale):
        images.append(rgb)
        counts.append(len(objs))
        for cls, box in objs:
            labels.append(OBJECT_CLASSES.index(cls))
            boxes.append(box)
    path = Path(out_dir) / f"shard_{shard:04d}.npz"
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, images=np.stack(images), counts=np.asarray(counts, np.int32),
                        labels=np.asarray(labels, np.int16), boxes=np.asarray(boxes, np.float32).reshape(-1, 4))
    tmp.rename(path)
    return shard, n, time.perf_counter() - t0


def _samples(split_id: int, n: int, rng: np.random.Generator, scale: float):
    """``n`` (image, boxes) pairs of a split: random scenes, or views of shuffled site layouts."""
    if split_id in (SPLITS[s] for s in SITE_LAYOUT_SPLITS):
        from simulator.site_layouts import layout_views  # the simulator, imported in the worker
        sites = [load_site(site_path(s)) for s in LAYOUT_SITES]
        made = 0
        while made < n:
            for view in layout_views(sites[int(rng.integers(len(sites)))], rng, min(VIEWS_PER_LAYOUT, n - made), scale):
                made += 1
                yield view
        return
    intr = D435.scaled(scale)
    for _ in range(n):
        yield random_training_sample(rng, intr)


def render_dataset(root: Path, split: str, samples: int, seed: int = 0, shard_size: int = 100, workers: int = 2,
                   niceness: int = 10, scale: float = 0.5) -> Path:
    """Render ``samples`` images of ``split`` under ``root/split`` (existing shards are kept)."""
    out = Path(root) / split
    out.mkdir(parents=True, exist_ok=True)
    n_shards = (samples + shard_size - 1) // shard_size
    tasks = [(seed, SPLITS[split], s, min(shard_size, samples - s * shard_size), str(out), scale)
             for s in range(n_shards) if not (out / f"shard_{s:04d}.npz").exists()]
    generator = GENERATORS["site_layout" if split in SITE_LAYOUT_SPLITS else "random"]
    (out / "recipe.json").write_text(json.dumps({"generator": generator,
                                                 "seed": seed, "split": split, "samples": samples,
                                                 "shard_size": shard_size, "scale": scale,
                                                 "classes": list(OBJECT_CLASSES)}, indent=1))
    columns = [TextColumn(f"render {split}"), BarColumn(), TextColumn("{task.completed}/{task.total} images"),
               TimeElapsedColumn(), TimeRemainingColumn()]
    with Progress(*columns) as progress:
        bar = progress.add_task("render", total=samples, completed=samples - sum(t[3] for t in tasks))
        if workers <= 1:
            _init_worker(niceness)
            for t in tasks:
                progress.advance(bar, render_shard(t)[1])
        else:
            with mp.get_context("spawn").Pool(workers, initializer=_init_worker, initargs=(niceness,)) as pool:
                for _, n, _ in pool.imap_unordered(render_shard, tasks):
                    progress.advance(bar, n)
    return out


def load_split(root: Path, split: str, limit: int | None = None) -> list[Sample]:
    """All samples of a rendered split, in shard order."""
    out: list[Sample] = []
    for path in sorted((Path(root) / split).glob("shard_[0-9][0-9][0-9][0-9].npz")):
        with np.load(path) as z:
            images, counts, labels, boxes = z["images"], z["counts"], z["labels"], z["boxes"]
        starts = np.concatenate([[0], np.cumsum(counts)])
        for i in range(len(images)):
            a, b = starts[i], starts[i + 1]
            out.append(Sample(images[i], boxes[a:b].copy(), labels[a:b].astype(np.int64)))
            if limit is not None and len(out) >= limit:
                return out
    return out
