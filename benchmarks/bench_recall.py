"""Recall benchmark: which observable true objects the baseline (B) world model misses, and why.

    python benchmarks/bench_recall.py [--site site1 --site site2] [--camera-every 20]

Frames are the site's recorded route (``experiments.route.record``, cached under
``data/bench/``), perceived in this process with the trained detector (``cnlu``) under B
(every classifier on every frame), exactly as ``bench_perception.py`` does. An object is
*observable* when it shows ≥ 30 pixels in a frame whose camera sees it within 3.5 m (its
median true depth there: what the depth stage's range keeps; ``experiments.route.observable``);
a *near frame* of an object is such a frame. Every
observable object the B world model misses (``experiments.route.quality``: class correct,
centre within 0.3 m, one-to-one) gets the first cause that applies:

1. ``never near``: no near frame (cannot happen for an observable object; checked);
2. ``small``: no matching detection in any frame, and the object's largest visible pixel
   count over the frames showing it is below ``--small-px`` at the detector's input
   resolution (the pipeline decodes the 640x480 camera image at the network's 320x240, so
   the camera-resolution count is divided by the reduction factor squared);
3. ``detector miss``: no matching detection in any frame, though seen larger;
4. ``lost``: a matching detection exists in some frame (a B detection of the object's class
   whose box has IoU ≥ ``--iou`` with the object's ground-truth box, the oracle's box of that
   frame), but no B world object of its class lies within 0.3 m of the object; split into
   ``not placed`` (no matched detection became an observation: depth-range gate, denoise,
   size check; flagged when every matched detection is in a frame beyond 3.5 m),
   ``placed, not kept`` (an observation lies within 0.3 m, but fusion kept no object there: weak
   evidence left unconfirmed, or yielding to another class's object), ``placed off`` (placed, but
   every observation and fused object is more than 0.3 m off) and ``taken`` (a world object is
   within 0.3 m but the one-to-one matching gave it to another true object).

Each miss's row also counts its near frames whose ground-truth box touches the left or right
image edge (``PipelineConfig.border_margin``): an object passed by is often seen whole only
from beyond the depth range and, within it, only cut by the edge of the image.

B's detections are those scoring at least the detector's own decode threshold or the
pipeline's ``min_score``, whichever is higher (printed), placed and fused with the pipeline's
defaults (an open object's own cluster when the wall behind fills its box's middle,
``DenoiseConfig.open_objects``; the depth trim where the points crowd, ``trim_densest``; a weak
object yielding to another class's at its place, ``FusionConfig.compete_radius``). The mean
per-frame cost of B's stages after the detector is printed.
The oracle labels are used only as ground-truth boxes for this diagnosis; every world model
and every precision/recall figure comes from the trained detector.

Then one recall idea without retraining, measured: a lower detector score threshold, where a
fused object resting only on below-baseline scores must be confirmed in ≥ ``--confirm``
frames (kept: seen in ≥ ``--confirm`` frames, or noisy-or score at least the baseline's
threshold; a single-frame object therefore stands exactly when the baseline would keep it).
The detector runs once per frame at the lowest threshold asked; each threshold's detections are
those scoring at least it (the same set a detector run at that threshold reports: peaks, NMS
and cross-class suppression keep every higher-scoring box). Both the lowered threshold alone
and with confirmation are reported against B.
"""
from __future__ import annotations

import json
import os
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from detectors import load_detector  # noqa: E402
from detectors.boxes import iou_matrix  # noqa: E402
from experiments.route import observable, quality, record, true_objects_map  # noqa: E402
from perception_worker.config import PipelineConfig  # noqa: E402
from perception_worker.frame import Frame  # noqa: E402
from perception_worker.fusion import fuse  # noqa: E402
from perception_worker.observation import FrameResult  # noqa: E402
from perception_worker.pipeline import Pipeline, reduction_for  # noqa: E402
from perception_worker.plan import Plan, parse_classifiers  # noqa: E402
from perception_worker.runner import load_detector_spec  # noqa: E402
from perception_worker.stages.denoise import cut_by_edge  # noqa: E402
from shared.detection import Detection  # noqa: E402
from shared.vocabulary import ALL_CLASSIFIERS  # noqa: E402
from simulator.oracle import image_digest  # noqa: E402

app = typer.Typer(add_completion=False, help=__doc__)
con = Console()
RADIUS, TOL = 3.5, 0.3  # the quality measure's observability radius and match tolerance (m)


@dataclass
class Miss:
    """One observable true object missing from the B world model, with what the route showed of it."""

    id: str
    cls: str
    max_px: int  # largest visible pixel count over the frames showing it (camera resolution)
    max_px_near: int  # ... over its near frames
    near_frames: int  # frames within RADIUS showing it with >= 30 px
    any_frames: int  # frames showing it with >= 30 px, at any distance
    cut_near: int  # near frames where its ground-truth box touches the left or right image edge
    det_near: int  # near frames with a matching B detection
    det_any: int  # any frames with a matching B detection
    best_near: float  # best score of a matching detection in a near frame, at the lowest threshold tried (0: none)
    best_any: float  # ... in any frame
    placed: int  # matching B detections (any frame) that became observations
    nearest_obs_m: float  # nearest such observation to the true centre (m; inf: none)
    nearest_world_m: float  # nearest B world object of its class (m; inf: none)
    cause: str


def detector_threshold(detector) -> float:
    """The detector's own decode threshold (the highest of its passes'; 0 when it has none)."""
    passes = getattr(detector, "passes", None)
    if passes:
        return max(float(p.score_threshold) for p in passes)
    return float(getattr(detector, "score_threshold", 0.0))


def raw_detections(pipe: Pipeline, frame: Frame, plan: Plan) -> list[Detection]:
    """The detect stage's output on one frame (every pass, image at the pass's size, boxes in
    camera pixels, cross-class suppression applied), as the pipeline computes it."""
    found = pipe._detections(frame, plan, FrameResult(frame.seq, frame.scene, frame.pose.as_tuple()))
    return [d for ds in found.values() for d in ds]


def gt_boxes(labels: dict, frame: Frame, visible: list) -> dict[str, np.ndarray]:
    """Site id → ground-truth box in this frame. The oracle's boxes and the frame's visible
    objects both come from the same id image with the same 30-pixel floor, in object order."""
    boxes = labels.get(image_digest(frame.rgb), [])
    if len(boxes) != len(visible):
        raise RuntimeError(f"frame {frame.seq}: {len(boxes)} oracle boxes but {len(visible)} visible objects")
    return {v[0]: np.asarray(b[1], float) for v, b in zip(visible, boxes)}


def matched(dets, cls: str, box: np.ndarray, iou: float) -> list:
    """Detections (``Detection`` or observations with ``cls``/``box``/``score``) of ``cls`` whose box
    overlaps ``box`` with IoU ≥ ``iou``."""
    same = [d for d in dets if d.cls == cls]
    if not same:
        return []
    ious = iou_matrix(np.array([d.box for d in same], float), box[None, :])[:, 0]
    return [d for d, v in zip(same, ious) if v >= iou]


def near_frames(truth, positions: np.ndarray, visible: list) -> dict[str, int]:
    """Observable object → its number of near frames (≥ 30 px, taken within RADIUS of it)."""
    where = {t[0]: np.asarray(t[3], float) for t in truth}
    out: dict[str, int] = {}
    for pos, vis in zip(positions, visible):
        for oid, _, depth in vis:
            if oid in where and float(depth) <= RADIUS:
                out[oid] = out.get(oid, 0) + 1
    return out


def keep_confirmed(world, base_thr: float, confirm: int):
    """Fused objects seen in ≥ ``confirm`` frames, or scoring at least the baseline threshold."""
    return [w for w in world if len(w.observations) >= confirm or w.score >= base_thr]


def diagnose(name: str, truth, frames: list[Frame], labels: dict, positions: np.ndarray, visible: list,
             b_dets: list, b_obs: list, low_dets: list, world, q: dict, iou: float, small_px_cam: float,
             margin: int) -> list[Miss]:
    """The cause of each of B's misses (see the module's note); stats over every frame showing the object."""
    where = {t[0]: (t[1], np.asarray(t[3], float)) for t in truth}
    boxes = [gt_boxes(labels, f, v) for f, v in zip(frames, visible)]
    near_ids = {t[0] for t in observable(truth, positions, visible, RADIUS)}
    out = []
    for oid in q["missed"]:
        if oid not in near_ids:
            raise RuntimeError(f"{name}: {oid} is reported missed but is not observable")
        cls, xy = where[oid]
        near, anyf, cut, det_near, det_any, placed, best_near, best_any, max_px, max_near, obs_d = \
            0, 0, 0, 0, 0, 0, 0.0, 0.0, 0, 0, []
        for k, vis in enumerate(visible):
            seen = next(((n, z) for i, n, z in vis if i == oid), None)
            if seen is None:
                continue
            px, depth = seen
            is_near = float(depth) <= RADIUS  # shown within the depth stage's range of the camera
            hit = bool(matched(b_dets[k], cls, boxes[k][oid], iou))
            anyf, near = anyf + 1, near + is_near
            det_any, det_near = det_any + hit, det_near + (hit and is_near)
            max_px = max(max_px, px)
            if is_near:
                cut += cut_by_edge(boxes[k][oid], frames[k].intrinsics, margin)[0]
                max_near = max(max_near, px)
            best = max((d.score for d in matched(low_dets[k], cls, boxes[k][oid], iou)), default=0.0)
            best_any, best_near = max(best_any, best), max(best_near, best) if is_near else best_near
            for o in matched(b_obs[k], cls, boxes[k][oid], iou):
                placed += 1
                obs_d.append(float(np.hypot(*(o.center[:2] - xy))))
        nearest_world = min((float(np.hypot(*(w.center[:2] - xy))) for w in world if w.cls == cls),
                            default=float("inf"))
        if near == 0:
            cause = "1 never near"
        elif det_any == 0:
            cause = "2 small" if max_px < small_px_cam else "3 detector miss"
        elif placed == 0:
            cause = "4 lost: not placed" + ("" if det_near else " (detected only beyond 3.5 m)")
        elif nearest_world <= TOL:
            cause = "4 lost: taken"
        elif min(obs_d, default=float("inf")) <= TOL:
            cause = "4 lost: placed, not kept"
        else:
            cause = "4 lost: placed off"
        out.append(Miss(oid, cls, max_px, max_near, near, anyf, cut, det_near, det_any, best_near, best_any, placed,
                        min(obs_d, default=float("inf")), nearest_world, cause))
    return out


@app.command()
def main(
    site: list[str] = typer.Option(["site1", "site2"], help="sites (repeatable)"),
    camera_every: int = typer.Option(20, help="an RGB-D frame every n-th 10 Hz step (the tables' default)"),
    small_px: int = typer.Option(300, help="'small': largest visible pixel count below this at the detector's "
                                 "input resolution"),
    iou: float = typer.Option(0.3, help="a detection matches an object when its box has at least this IoU "
                              "with the object's ground-truth box"),
    thresholds: str = typer.Option("0.30,0.25,0.20", help="lowered detector score thresholds to try"),
    confirm: int = typer.Option(2, help="frames an object resting on below-baseline scores must be seen in"),
    out: Path = typer.Option(None, help="also write every figure to this JSON file"),
    detector: str = typer.Option("cnlu", help="cnlu | cnlu:<onnx> (a card with its passes beside it)"),
    far_range: float = typer.Option(None, help="PipelineConfig.far_range (default: the pipeline's; 0: no weak "
                                    "placement beyond the depth range)"),
    before_placement: bool = typer.Option(False, help="place and fuse by the rules before the open-object "
                                          "fallback, the densest depth trim and competition"),
) -> None:
    """Per site: the B world model's misses by cause, then the lowered-threshold idea."""
    lows = sorted({float(t) for t in thresholds.split(",") if t.strip()}, reverse=True)
    plan = parse_classifiers(ALL_CLASSIFIERS)  # B: every classifier, every frame
    cfg = PipelineConfig() if far_range is None else PipelineConfig(far_range=far_range)
    if before_placement:
        dn = cfg.denoise.model_copy(update={"open_objects": False, "trim_densest": False})
        cfg = cfg.model_copy(update={"denoise": dn, "fusion": cfg.fusion.model_copy(update={"compete_radius": 0.0})})
    det_b = load_detector_spec(detector)
    base_thr = max(cfg.min_score, detector_threshold(det_b))
    det_low = load_detector("cnlu", detector.partition(":")[2] or None, score_threshold=min(lows))
    pipe_b = Pipeline(det_b, cfg, detector_id="cnlu")
    pipe_low = Pipeline(det_low, cfg.model_copy(update={"min_score": min(lows)}), detector_id="cnlu-low")
    report: dict = {"camera_every": camera_every, "baseline_threshold": base_thr, "small_px": small_px, "iou": iou,
                    "confirm": confirm, "far_range": cfg.far_range, "sites": {}}
    con.print(f"detector cnlu: B threshold {base_thr:.3f} (pipeline min_score {cfg.min_score}, detector's own "
              f"{detector_threshold(det_b):.3f}); tried thresholds {lows}; depth range {cfg.denoise.max_range} m, "
              f"weak placement to {cfg.far_range} m (confirmed: ≥ {cfg.fusion.weak_min_observations} frames, "
              f"noisy-or ≥ {cfg.fusion.weak_min_confidence})")
    for name in site:
        t0 = time.perf_counter()
        payloads, labels, positions, visible = record(name, camera_every)
        truth = true_objects_map(name)
        frames = [Frame.from_payload(p) for p in payloads]
        k = frames[0].intrinsics
        factor = reduction_for(det_b, k.width, k.height)
        small_cam = small_px * factor * factor
        # B, as bench_perception builds it; the detect stage's output kept per frame for the diagnosis
        b_dets, b_obs, low_dets, variant_obs = [], [], [], {t: [] for t in lows}
        stage_ms: dict[str, float] = {}
        for f in frames:
            r = pipe_b.process(f, plan)
            for st, sec in r.timings.items():
                stage_ms[st] = stage_ms.get(st, 0.0) + sec * 1000 / len(frames)
            b_obs.append(r.objects)
            b_dets.append(raw_detections(pipe_b, f, plan))
            low = raw_detections(pipe_low, f, plan)
            low_dets.append(low)
            if r.detections != sum(d.score >= base_thr for d in low):
                raise RuntimeError(f"{name} frame {f.seq}: the low-threshold detector does not reproduce B's detections")
            for t in lows:
                dets = {c: [[d.score, list(d.box)] for d in low if d.cls == c and d.score >= t] for c in plan.classes}
                variant_obs[t] += pipe_low.process(f, plan, detections=dets).objects
        world = fuse([o for obs in b_obs for o in obs], cfg.fusion)
        q = quality(world, truth, positions, visible)
        misses = diagnose(name, truth, frames, labels, positions, visible, b_dets, b_obs, low_dets, world, q, iou,
                          small_cam, cfg.border_margin)
        con.rule(f"{name}: {len(frames)} frames, {len(truth)} true objects, {q['observable']} observable, "
                 f"detector cnlu ({time.perf_counter() - t0:.0f} s)")
        con.print(f"B: {q['objects']} world objects, {q['matched']} matched, precision {q['precision']:.3f}, "
                  f"recall {q['recall']:.3f} ({q['observable'] - len(q['missed'])}/{q['observable']} observable)")
        after = {st: v for st, v in stage_ms.items() if st != "detect"}
        con.print(f"B's stages after the detector: {sum(after.values()):.1f} ms per frame (mean; "
                  + ", ".join(f"{st} {v:.1f}" for st, v in sorted(after.items())) + f"; detect {stage_ms.get('detect', 0):.1f})")
        t = Table(title=f"{name}: observable objects missing from B (small: < {small_px} px at the detector's "
                  f"input = {small_cam} px at {k.width}x{k.height}; match IoU ≥ {iou})")
        for c in ("object", "class", "max px near/any", "frames near/any", "edge-cut near", "det near/any", f"best ≥{min(lows)} near/any", "placed",
                  "obs m", "world m", "cause"):
            t.add_column(c)
        for m in misses:
            t.add_row(m.id, m.cls, f"{m.max_px_near}/{m.max_px}", f"{m.near_frames}/{m.any_frames}", str(m.cut_near),
                      f"{m.det_near}/{m.det_any}",
                      f"{m.best_near:.2f}/{m.best_any:.2f}", str(m.placed), f"{m.nearest_obs_m:.2f}", f"{m.nearest_world_m:.2f}",
                      m.cause)
        con.print(t)
        totals: dict[str, int] = {}
        for m in misses:
            totals[m.cause] = totals.get(m.cause, 0) + 1
        near_n = near_frames(truth, positions, visible)
        found = [near_n[i] for i in near_n if i not in q["missed"]]
        con.print(f"near frames per observable object: found {np.median(found) if found else 0:.0f} (median, "
                  f"range {min(found, default=0)}–{max(found, default=0)}), missed "
                  f"{' '.join(str(near_n[i]) for i in q['missed'])}")
        con.print("causes:", ", ".join(f"{c}: {n}" for c, n in sorted(totals.items())) or "none")
        # the idea
        v = Table(title=f"{name}: lowered detector threshold (B threshold {base_thr:.3f}); 'confirmed': an "
                  f"object needs ≥ {confirm} frames unless it scores ≥ {base_thr:.3f}")
        for c in ("threshold", "rule", "objects", "matched", "precision", "recall", "recovered", "newly missed"):
            v.add_column(c)
        v.add_row(f"{base_thr:.3f}", "B", str(q["objects"]), str(q["matched"]), f"{q['precision']:.3f}",
                  f"{q['recall']:.3f}", "", "")
        ideas = []
        for thr in lows:
            w_all = fuse(variant_obs[thr], cfg.fusion)
            for rule, w in (("all", w_all), ("confirmed", keep_confirmed(w_all, base_thr, confirm))):
                qi = quality(w, truth, positions, visible)
                rec = sorted(set(q["missed"]) - set(qi["missed"]))
                lost = sorted(set(qi["missed"]) - set(q["missed"]))
                ideas.append({"threshold": thr, "rule": rule, **{k2: qi[k2] for k2 in
                              ("objects", "matched", "precision", "recall", "missed")}, "recovered": rec,
                              "newly_missed": lost})
                v.add_row(f"{thr:.2f}", rule, str(qi["objects"]), str(qi["matched"]), f"{qi['precision']:.3f}",
                          f"{qi['recall']:.3f}", " ".join(rec), " ".join(lost))
        con.print(v)
        report["sites"][name] = {"frames": len(frames), "quality_B": q, "stage_ms_per_frame": stage_ms, "misses": [asdict(m) for m in misses],
                                 "cause_totals": totals, "near_frames": near_n, "idea": ideas}
        if out:
            out.write_text(json.dumps(report, indent=1, default=float))


if __name__ == "__main__":
    app()
