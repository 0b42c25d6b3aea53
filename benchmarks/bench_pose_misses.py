"""Why the objects B misses from poses along the route are missing from its world model.

    python benchmarks/bench_pose_misses.py POSES_JSON [--camera-every 20]

``POSES_JSON``: the report of ``nlu-server bench tables --poses N --json --out FILE``. For every
object its ``missing`` rows name (the true target, or a relation's landmark, that B's world
model lacks: ``experiments.pose_causes``), every frame of the route showing it (≥ 30 px) is
perceived in this process under B (the trained detector, every classifier), and the frame's
evidence is printed: pixels, median true depth, whether its ground-truth box touches the image's
left or right edge, the best score of a detection of its class overlapping that box (IoU ≥ 0.3)
at a threshold of 0.2, whether B's detector reports it (its own threshold), whether the depth
stage placed it (within 3.5 m, or beyond as weak evidence) and how far from the true centre.
The last column sums it up: ``never detected``, ``below threshold``, ``detected, not placed``,
``placed off`` or ``placed`` (then fusion dropped or moved it). The oracle boxes only sort the
evidence; the detections are the trained detector's.
"""
from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from bench_recall import detector_threshold, gt_boxes, matched, raw_detections  # noqa: E402

from detectors import load_detector  # noqa: E402
from experiments.route import record, true_objects_map  # noqa: E402
from perception_worker.config import PipelineConfig  # noqa: E402
from perception_worker.frame import Frame  # noqa: E402
from perception_worker.pipeline import Pipeline  # noqa: E402
from perception_worker.plan import parse_classifiers  # noqa: E402
from perception_worker.runner import load_detector_spec  # noqa: E402
from perception_worker.stages.denoise import cut_by_edge  # noqa: E402
from shared.vocabulary import ALL_CLASSIFIERS  # noqa: E402

app = typer.Typer(add_completion=False, help=__doc__)
con = Console(width=160)
LOW, IOU = 0.2, 0.3


def missing_objects(report: dict) -> dict[str, dict[str, int]]:
    """Site → {object id: rows} of the poses report's ``missing`` causes."""
    out: dict[str, dict[str, int]] = {}
    for r in report["poses"]:
        m = r.get("miss")
        if m and m["cause"] == "missing" and m["object"]:
            d = out.setdefault(r["site"], {})
            d[m["object"]] = d.get(m["object"], 0) + 1
    return out


def verdict(best: float, reported: bool, placed: list[float]) -> str:
    if best <= 0.0:
        return "never detected"
    if not reported:
        return "below threshold"
    if not placed:
        return "detected, not placed"
    return "placed off" if min(placed) > 0.5 else "placed"


@app.command()
def main(poses_json: Path = typer.Argument(..., help="bench tables --poses … --json report"),
         camera_every: int = typer.Option(20, help="the report's --camera-every"),
         tiles: int = typer.Option(0, min=0, max=4, help="the report's --tiles (PipelineConfig.tiles)"),
         tile_classes: str = typer.Option("", help="the report's --tile-class classes, comma-separated"),
         mirror: str = typer.Option("", help="the report's --mirror (PipelineConfig.mirror)")) -> None:
    report = json.loads(poses_json.read_text())
    cfg = PipelineConfig(tiles=tiles, tile_classes=tile_classes.split(",") if tile_classes else None,
                         mirror=mirror or None)
    det = load_detector_spec("cnlu")
    low = load_detector("cnlu", None, score_threshold=LOW)
    pipe, pipe_low = Pipeline(det, cfg, detector_id="cnlu"), Pipeline(low, cfg.model_copy(update={"min_score": LOW}),
                                                                       detector_id="cnlu-low")
    plan = parse_classifiers(ALL_CLASSIFIERS)
    con.print(f"B's detector threshold {max(cfg.min_score, detector_threshold(det)):.3f}; depth range "
              f"{cfg.denoise.max_range} m, weak to {cfg.far_range} m (≥ {cfg.fusion.weak_min_observations} frames, "
              f"noisy-or ≥ {cfg.fusion.weak_min_confidence})")
    summary: dict = {}
    for site, objs in missing_objects(report).items():
        payloads, labels, _, visible = record(site, camera_every)
        truth = {t[0]: t for t in true_objects_map(site)}
        for oid, n_rows in objs.items():
            cls, xy = truth[oid][1], np.asarray(truth[oid][3], float)
            t = Table(title=f"{site} {oid} ({cls}): missing from B in {n_rows} pose rows")
            for c in ("frame", "px", "depth m", "edge", f"best ≥{LOW}", "B detects", "placed (m off)", "frame verdict"):
                t.add_column(c)
            verdicts = []
            for k, vis in enumerate(visible):
                seen = next(((px, z) for i, px, z in vis if i == oid), None)
                if seen is None:
                    continue
                f = Frame.from_payload(payloads[k])
                box = gt_boxes(labels, f, vis)[oid]
                best = max((d.score for d in matched(raw_detections(pipe_low, f, plan), cls, box, IOU)), default=0.0)
                reported = bool(matched(raw_detections(pipe, f, plan), cls, box, IOU))
                obs = matched(pipe.process(f, plan).objects, cls, box, IOU)
                off = [float(np.hypot(*(np.asarray(o.center[:2]) - xy))) for o in obs]
                edge, _ = cut_by_edge(box, f.intrinsics, cfg.border_margin)
                v = verdict(best, reported, off)
                verdicts.append(v)
                t.add_row(str(k), str(seen[0]), f"{seen[1]:.2f}", "cut" if edge else "", f"{best:.2f}",
                          "yes" if reported else "", ", ".join(f"{d:.2f}{' weak' if o.weak else ''}"
                                                               for d, o in zip(off, obs)), v)
            con.print(t)
            summary.setdefault(site, {})[oid] = {v: verdicts.count(v) for v in dict.fromkeys(verdicts)}
    con.print("per object, frames by verdict:", json.dumps(summary))


if __name__ == "__main__":
    app()
