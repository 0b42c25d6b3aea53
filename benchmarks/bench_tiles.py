"""Small objects on tiles (issue 28): does ``PipelineConfig.tiles`` find what the whole frame misses?

    .venv/bin/python benchmarks/bench_tiles.py [--site site1] [--camera-every 40] [--tiles 2] [--classes cup]

For every frame of the site's route that shows an object of the asked classes, the trained
detector's detections of its class (IoU ≥ 0.3 with the object's true box) without and with the
tiles, per object: frames shown, frames found without tiles, frames found with them, and the
detector's milliseconds per frame either way (the cost OF+AP spends on the few frames it keeps).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_recall import gt_boxes, matched, raw_detections

from experiments.route import record, true_objects_map
from perception_worker.config import PipelineConfig
from perception_worker.frame import Frame
from perception_worker.pipeline import Pipeline
from perception_worker.plan import Plan
from perception_worker.runner import load_detector_spec


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--site", default="site1")
    ap.add_argument("--camera-every", type=int, default=40)
    ap.add_argument("--tiles", type=int, default=2)
    ap.add_argument("--classes", default="cup")
    ap.add_argument("--detector", default="cnlu")
    ap.add_argument("--reduced", action="store_true", help="tiles cut from the image decoded at the detector's size "
                    "(PipelineConfig.tile_full_resolution off), not from the camera's full-resolution image")
    args = ap.parse_args()
    classes = tuple(args.classes.split(","))
    payloads, labels, _, visible = record(args.site, args.camera_every)
    cls_of = {t[0]: t[1] for t in true_objects_map(args.site)}
    plan = Plan(classes)
    pipes = {n: Pipeline(load_detector_spec(args.detector), PipelineConfig(tiles=n, tile_full_resolution=not args.reduced),
                         detector_id=f"{args.detector}-t{n}") for n in (0, args.tiles)}
    per: dict[str, list[int]] = {}
    ms = {n: [] for n in pipes}
    for k, vis in enumerate(visible):
        shown = [(oid, px) for oid, px, _ in vis if cls_of.get(oid) in classes]
        if not shown:
            continue
        f = Frame.from_payload(payloads[k])
        boxes = gt_boxes(labels, f, vis)
        found = {}
        for n, pipe in pipes.items():
            t = time.perf_counter()
            found[n] = raw_detections(pipe, f, plan)
            ms[n].append(1000 * (time.perf_counter() - t))
        for oid, _px in shown:
            row = per.setdefault(oid, [0, 0, 0])
            row[0] += 1
            row[1] += bool(matched(found[0], cls_of[oid], boxes[oid], 0.3))
            row[2] += bool(matched(found[args.tiles], cls_of[oid], boxes[oid], 0.3))
    print(f"{args.site}, camera every {args.camera_every}, classes {classes}, detector {args.detector}: "
          f"frames shown / found on the whole frame / found with {args.tiles}x{args.tiles} tiles")
    for oid, (n, a, b) in sorted(per.items()):
        print(f"  {oid:<16} {n:3d} {a:3d} {b:3d}")
    for n, v in ms.items():
        v.sort()
        print(f"  tiles {n}: {v[len(v) // 2]:.0f} ms per frame (median of {len(v)})" if v else "")


if __name__ == "__main__":
    main()
