"""Real-room world models on 7-Scenes redkitchen: precision and recall of B's world model (every
project class asked, as ``deploy.demo --real`` builds it) against the hand-made object list, per
backend, with the fusion's real-room tools on and off, on frames the calibration did not see.

    .venv/bin/python benchmarks/bench_real_world.py                 # both backends, the held-out split
    .venv/bin/python benchmarks/bench_real_world.py --calibrate     # rewrite the per-class thresholds

The split: the per-class score thresholds are calibrated on the hand-labelled frames of the
sequence's first half (frames 0-450, :data:`TUNE_FRAMES`); the world model is measured on the
second half (frames 500-990) against the listed objects labelled there, and on the whole sequence
(which includes the tuning frames: said so in the output).

The calibration models the pipeline's weak-evidence floor (a detection scoring below
``PipelineConfig.class_weak_score``, else ``min_score``, is weak: fusion keeps it only when other
frames confirm it): per class, threshold, views and floor are chosen together.

Each backend's frames go through the agent and the pipeline once (the detections and their 3-D
placement cached under ``out/real_world/``); fusion variants are then evaluated on the cache.
"""
from __future__ import annotations

import argparse
import json
import pickle
import sys
import tempfile
import time
from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.bench_real import MODELS, OBJECTS, SEQ, score_model
from detectors import load_detector
from perception_worker.config import (
    CLASS_HEIGHT,
    CLASS_SIZE,
    CLASS_THICKNESS,
    ROOM_CLASS_EXTENT,
    ROOM_CLASS_HEIGHT,
    ROOM_CLASS_SIZE,
    ROOM_CLASS_THICKNESS,
    FusionConfig,
    PipelineConfig,
)
from perception_worker.fusion import fuse
from shared.vocabulary import OBJECT_CLASSES

CACHE = ROOT / "out" / "real_world"
TUNE_FRAMES = range(451)  # frame numbers whose labels tune the thresholds
TEST_FRAMES = range(500, 1000)  # the world model measured on these


def frame_number(name: str) -> int:
    return int(name.split("-")[1])


# how the detector looks at each frame (PipelineConfig fields): the plain single look, the mirrored image
# as a second look (stages.mirror), the whole frame and 2x2 tiles for every class (stages.tiles)
LOOKS: dict[str, dict] = {"plain": {}, "mirror-max": {"mirror": "max"}, "mirror-mean": {"mirror": "mean"},
                          "tiles2": {"tiles": 2}, "mirror-max+tiles2": {"mirror": "max", "tiles": 2},
                          "mirror-mean+tiles2": {"mirror": "mean", "tiles": 2}}


def observations(backend: str, path: Path, min_score: float = 0.2, look: str = "plain") -> list:
    """Every frame through the agent (dataset poses) and the pipeline (all project classes, B's
    stages, detections from ``min_score``, the detector's ``look`` of :data:`LOOKS`):
    [(frame number, [ObjectObservation])], cached."""
    CACHE.mkdir(parents=True, exist_ok=True)
    cache = CACHE / f"{backend}_{min_score}{'' if look == 'plain' else '_' + look}.pkl"
    if cache.exists():
        return pickle.loads(cache.read_bytes())
    from perception_worker.frame import Frame
    from perception_worker.pipeline import Pipeline
    from perception_worker.plan import parse_classifiers
    from robot_agent.agent import Agent, AgentConfig
    from robot_agent.recording.store import ObservationStore
    from robot_agent.rgbd_replay import RGBDReplaySource
    from shared.messages import encode

    out = []
    with tempfile.TemporaryDirectory() as tmp:
        store = ObservationStore(Path(tmp) / "real.mcap", "husky1")
        src = RGBDReplaySource(SEQ, poses="dataset", scenes="kitchen")
        Agent(AgentConfig(keyframes={"distance": 0.0, "angle_deg": 0.0}), store, None).run(src, rate=0)
        numbers = [frame_number(src.seq.frames[i].depth.name.split(".")[0]) for i, *_ in src.trajectory]
        det = load_detector(backend, path, score_threshold=min_score)
        pipe = Pipeline(det, PipelineConfig(min_score=min_score, class_min_score={}, **LOOKS[look]))
        plan = parse_classifiers(None)  # B: every classifier
        for n, e in zip(numbers, [e for e in store.entries if e.sensor == "rgbd"]):
            res = pipe.process(Frame.from_payload(encode(store.message(e))), plan)
            out.append((n, [o for o in res.objects if o.center is not None]))
        store.close()
    cache.write_bytes(pickle.dumps(out))
    return out


VIEWS = (2, 3, 4)
GRID = (0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5, 0.55, 0.6, 0.7, 0.8, 1.01)


def calibrate(obs: list, truth: list[dict], frames: range, cfg: FusionConfig, penalty: float = 2.0,
              weak: bool = True, default: tuple[float, int] = (0.35, 2)
              ) -> tuple[dict[str, float], dict[str, int], dict[str, float]]:
    """Per class, the score threshold (of :data:`GRID`), the views (of :data:`VIEWS`) and the weak
    floor (``PipelineConfig.class_weak_score``, of the GRID values from the threshold up: a
    detection scoring between threshold and floor is weak evidence, kept only when other frames
    confirm it, as the worker's pipeline marks it) at which the world model of ``frames`` holds the
    most right objects less ``penalty`` x the false ones. Ties: the lowest threshold, then the fewest
    views, then the lowest floor (the floor acts only where it removes false objects). Classes are
    fused apart, so each is chosen alone. The labels are taken to list every project class in view:
    a class never labelled (a laptop in this kitchen) is calibrated against its false objects, and,
    with no object of it to gain, is never made more permissive than the worker's own threshold and
    views (``default``): its false objects can only tighten it (choosing its lowest threshold would
    loosen it for rooms where it stands, on no evidence).
    ``weak=False``: no floor (every kept detection strong, as the cache was made)."""
    scores, views, floors = {}, {}, {}
    for c in OBJECT_CLASSES:
        best, best_t, best_v, best_w = -np.inf, GRID[-1], cfg.min_observations, GRID[-1]
        listed = [g for g in truth if g["cls"] == c]
        mine = [(n, [o for o in os_ if o.cls == c]) for n, os_ in obs if n in frames]
        seen = any(frame_number(f) in frames for g in listed for f in g["frames"])
        for t in GRID if seen else [t for t in GRID if t >= default[0]]:
            for v in VIEWS if seen else [v for v in VIEWS if v >= default[1]]:
                c_cfg = cfg.model_copy(update={"class_min_observations": {c: v}})
                for w in [t] + [g for g in GRID if g > t] * weak:
                    r = evaluate(mine, listed, frames, c_cfg, {c: t}, only=c, weak_below={c: w})
                    gain = r["tp"] - penalty * (r["objects"] - r["tp"])
                    if gain > best + 1e-9:
                        best, best_t, best_v, best_w = gain, t, v, w
        scores[c], views[c], floors[c] = best_t, best_v, best_w
    return scores, views, floors


def evaluate(obs: list, truth: list[dict], frames: range, cfg: FusionConfig, class_min: dict[str, float],
             min_score: float = 0.35, only: str | None = None, weak_below: dict[str, float] | None = None) -> dict:
    """The world model fused from the observations of ``frames`` kept by ``class_min``, scored on the
    objects labelled there; ``weak_below``: per class, observations scoring below it are weak (the
    pipeline's floor, ``PipelineConfig.class_weak_score``)."""
    kept = [o for n, os_ in obs if n in frames for o in os_ if o.score >= class_min.get(o.cls, min_score)
            and (only is None or o.cls == only)]
    if weak_below is not None:
        kept = [replace(o, weak=True) if not o.weak and o.score < weak_below.get(o.cls, 0.0) else o for o in kept]
    model = fuse(kept, cfg)
    listed = [g for g in truth if any(frame_number(f) in frames for f in g["frames"])]
    r = score_model(model, listed, sorted({g["cls"] for g in truth}))
    r["tp"] = round(r["precision"] * r["objects"])
    return r


PRESETS = ROOT / "deploy" / "real"  # one PipelineConfig per COCO model file: deploy.demo --real loads it
# the looks a preset is written for: <model>.json (the default) and <model>.thorough.json (deploy.demo --thorough)
PRESET_LOOKS = {"plain": "", "mirror-max+tiles2": ".thorough"}


def preset_fusion(thickness: bool = True) -> FusionConfig:
    """The presets' fusion before calibration: objects seen twice, neighbours a frame tells apart kept apart, the
    room priors, one place one object."""
    return FusionConfig(min_observations=2, split_frames=True, class_size=ROOM_CLASS_SIZE, class_height=ROOM_CLASS_HEIGHT,
                        class_thickness=ROOM_CLASS_THICKNESS if thickness else {}, class_extent=ROOM_CLASS_EXTENT,
                        yield_radius=0.3)


def preset(obs: list, truth: list[dict], look: str = "plain", floors: bool = True, thickness: bool = True) -> PipelineConfig:
    """The real-room worker config of a backend: the fusion's real-room tools, thresholds and views
    per class calibrated on :data:`TUNE_FRAMES` (on observations made with the detector's ``look``,
    which the config then keeps); ``floors``: the weak floors too, else the worker's ``min_score``; ``thickness``:
    the thickness priors (``FusionConfig.class_thickness``) in the fusion calibrated and kept. The priors cover
    the COCO backends' other indoor classes too (``ROOM_CLASS_*``), which the kitchen cannot calibrate."""
    fusion = preset_fusion(thickness)
    th, mv, wk = calibrate(obs, truth, TUNE_FRAMES, fusion, weak=floors)
    wk = wk if floors else {}
    return PipelineConfig(detector_score=min(th.values()), class_min_score=th, class_weak_score=wk, geometry_always=True,
                          fusion=fusion.model_copy(update={"class_min_observations": mv}), **LOOKS[look])


def product(backend: str, path: Path, cfg: PipelineConfig, truth: list[dict]) -> dict:
    """The preset as a worker runs it: every frame through ``Pipeline(cfg)``, fused with ``cfg.fusion``."""
    from perception_worker.frame import Frame
    from perception_worker.pipeline import Pipeline
    from perception_worker.plan import parse_classifiers
    from robot_agent.agent import Agent, AgentConfig
    from robot_agent.recording.store import ObservationStore
    from robot_agent.rgbd_replay import RGBDReplaySource
    from shared.messages import encode

    per_frame = []
    with tempfile.TemporaryDirectory() as tmp:
        store = ObservationStore(Path(tmp) / "real.mcap", "husky1")
        src = RGBDReplaySource(SEQ, poses="dataset", scenes="kitchen")
        Agent(AgentConfig(keyframes={"distance": 0.0, "angle_deg": 0.0}), store, None).run(src, rate=0)
        numbers = [frame_number(src.seq.frames[i].depth.name.split(".")[0]) for i, *_ in src.trajectory]
        pipe = Pipeline(load_detector(backend, path), cfg)
        t = time.perf_counter()
        for n, e in zip(numbers, [e for e in store.entries if e.sensor == "rgbd"]):
            res = pipe.process(Frame.from_payload(encode(store.message(e))), parse_classifiers(None))
            per_frame.append((n, [o for o in res.objects if o.center is not None]))
        ms = 1000 * (time.perf_counter() - t) / max(len(per_frame), 1)
        store.close()
    out = {}
    for part, frames in (("held-out 500-990", TEST_FRAMES), ("all frames", range(1000))):
        out[part] = evaluate(per_frame, truth, frames, cfg.fusion, {}, min_score=0.0) | {"ms_per_frame": ms}
    return out


def cost(backend: str, path: Path, looks: list[str], every: int = 5) -> dict[str, dict]:
    """B's perception per frame (every project class, every stage) for each look of :data:`LOOKS`, the
    looks taking turns on each of every ``every``-th frame (so that the machine's load falls on all
    alike): median ms per frame and the ratio to the first look's, in one process."""
    from perception_worker.frame import Frame
    from perception_worker.pipeline import Pipeline
    from perception_worker.plan import parse_classifiers
    from robot_agent.agent import Agent, AgentConfig
    from robot_agent.recording.store import ObservationStore
    from robot_agent.rgbd_replay import RGBDReplaySource
    from shared.messages import encode

    ms: dict[str, list[float]] = {k: [] for k in looks}
    with tempfile.TemporaryDirectory() as tmp:
        store = ObservationStore(Path(tmp) / "real.mcap", "husky1")
        src = RGBDReplaySource(SEQ, poses="dataset", scenes="kitchen")
        Agent(AgentConfig(keyframes={"distance": 0.0, "angle_deg": 0.0}), store, None).run(src, rate=0)
        pipes = {k: Pipeline(load_detector(backend, path, score_threshold=0.2),
                             PipelineConfig(min_score=0.2, class_min_score={}, **LOOKS[k])) for k in looks}
        for e in [e for e in store.entries if e.sensor == "rgbd"][::every]:
            payload = encode(store.message(e))
            for k, pipe in pipes.items():
                frame = Frame.from_payload(payload)
                t = time.perf_counter()
                pipe.process(frame, parse_classifiers(None))
                ms[k].append(1000 * (time.perf_counter() - t))
        store.close()
    base = float(np.median(ms[looks[0]]))
    return {k: {"ms_per_frame": round(float(np.median(v)), 1), "ratio": round(float(np.median(v)) / base, 2),
                "frames": len(v)} for k, v in ms.items()}


def visibility(backend: str, path: Path, truth: list[dict]) -> list[dict]:
    """A diagnostic for a confirmation rule not built: per object of the committed preset's world model
    (from the cache, all frames), its views against the frames whose camera sees its centre (inside the
    image by 15 px, 0.4-3.5 m ahead, not behind a surface nearer by 0.3 m), and the nearest listed object."""
    from robot_agent.rgbd_replay import RGBDReplaySource

    cfg = PipelineConfig.model_validate_json((PRESETS / f"{path.stem}.json").read_text())
    src = RGBDReplaySource(SEQ, poses="dataset", scenes="kitchen")
    cams = []
    for k, f in enumerate(src):
        img = f.capture()
        cams.append((np.linalg.inv(f.pose.matrix4() @ img.extrinsics), img.intrinsics[2:], img.depth.astype(float) * 0.001))

    def seen_in(c) -> int:
        n = 0
        for w2c, (fx, fy, cx, cy), d in cams:
            p = w2c[:3, :3] @ np.asarray(c) + w2c[:3, 3]
            if not 0.4 < p[2] < 3.5:
                continue
            u, v = fx * p[0] / p[2] + cx, fy * p[1] / p[2] + cy
            if not (15 <= u < d.shape[1] - 15 and 15 <= v < d.shape[0] - 15):
                continue
            patch = d[int(v) - 2:int(v) + 3, int(u) - 2:int(u) + 3]
            n += not (patch[patch > 0].size and np.median(patch[patch > 0]) < p[2] - 0.3)
        return n

    obs = observations(backend, path)
    kept = [o for _, os_ in obs for o in os_ if o.score >= cfg.class_min_score.get(o.cls, cfg.min_score)]
    kept = [replace(o, weak=True) if not o.weak and o.score < cfg.min_score else o for o in kept]
    out = []
    for m in fuse(kept, cfg.fusion):
        near = min(((float(np.linalg.norm(np.subtract(m.center[:2], g["center"][:2]))), g["id"]) for g in truth
                    if g["cls"] == m.cls), default=(float("inf"), "-"))
        seen = seen_in(m.center)
        out.append({"cls": m.cls, "center": [round(float(v), 2) for v in m.center], "views": len(m.observations),
                    "seen_in": seen, "ratio": round(len(m.observations) / max(seen, 1), 2), "nearest": near[1],
                    "nearest_m": round(near[0], 2)})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--calibrate", action="store_true", help="print the per-class thresholds of each backend")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--write-presets", action="store_true", help=f"calibrate and write each backend's real-room "
                    f"worker config to {PRESETS.relative_to(ROOT)}/<model>.json")
    ap.add_argument("--floors", action="store_true", help="with --write-presets: calibrate the weak floors too "
                    "(PipelineConfig.class_weak_score; else the worker's min_score 0.35 is every class's floor)")
    ap.add_argument("--product", action="store_true", help="run each backend's preset as a worker does (slow)")
    ap.add_argument("--tiles", type=int, default=0, help="with --product: also the preset with cups detected on NxN "
                    "tiles (PipelineConfig.tiles, tile_classes=[cup]), and the cost per frame")
    ap.add_argument("--backend", choices=sorted(MODELS), help="only this backend")
    ap.add_argument("--look", choices=list(LOOKS), default="plain", help="how the detector looks at each frame "
                    "(the observations, the calibration and the preset: mirror = the mirrored image as a second "
                    "look, tiles2 = 2x2 tiles for every class); with --product also the committed preset, same process")
    ap.add_argument("--cost", action="store_true", help="only the cost of each look: B's ms per frame, the looks "
                    "taking turns on every 5th frame, medians and ratios to the plain look (one process)")
    ap.add_argument("--visibility", action="store_true", help="only a diagnostic: per object of each committed "
                    "preset's world model (all frames), its views over the frames whose camera sees its place")
    args = ap.parse_args()
    if args.visibility:
        truth = json.loads(OBJECTS.read_text())["objects"]
        for backend, path in MODELS.items():
            if path.exists() and (not args.backend or backend == args.backend):
                for r in visibility(backend, path, truth):
                    print(f"{backend:<8} {r['cls']:<9} {r['center']}  views {r['views']:3d} / seen in {r['seen_in']:3d} "
                          f"frames = {r['ratio']:.2f}   nearest listed {r['nearest']} {r['nearest_m']} m")
        return
    if args.cost:
        for backend, path in MODELS.items():
            if path.exists() and (not args.backend or backend == args.backend):
                for k, r in cost(backend, path, list(LOOKS)).items():
                    print(f"{backend:<8} {k:<18} {r['ms_per_frame']:7.1f} ms/frame  x{r['ratio']:.2f}  ({r['frames']} frames)")
        return
    truth = json.loads(OBJECTS.read_text())["objects"]
    out = {}
    for backend, path in MODELS.items():
        if not path.exists() or (args.backend and backend != args.backend):
            continue
        t = time.perf_counter()
        obs = observations(backend, path, look=args.look)
        print(f"{backend}: {sum(len(o) for _, o in obs)} observations ({time.perf_counter() - t:.0f} s)")
        rows = {}
        low = {"sink": 0.2}
        base = FusionConfig(min_observations=2)
        split = base.model_copy(update={"split_frames": True})
        priors = split.model_copy(update={"class_size": CLASS_SIZE, "class_height": CLASS_HEIGHT})
        yields = priors.model_copy(update={"yield_radius": 0.3})
        thick = yields.model_copy(update={"class_thickness": CLASS_THICKNESS})
        agree = yields.model_copy(update={"agree_views": 2})
        variants = [("min views 2", base, low, None), ("+ split frames", split, low, None),
                    ("+ size/height priors", priors, low, None), ("+ one place one object", yields, low, None),
                    ("+ thickness priors", thick, low, None), ("one place one object + 3-D agreement", agree, low, None)]
        for name, cfg, _, _ in list(variants):
            th, mv, _ = calibrate(obs, truth, TUNE_FRAMES, cfg, weak=False)
            variants.append((f"{name} + calibrated", cfg.model_copy(update={"class_min_observations": mv}), th, None))
        # the preset's tools: calibrated without the weak floor but run with the worker's (min_score 0.35), and
        # calibrated with it (thresholds, views and floors together): the worker's own world model, from the cache
        tools = preset_fusion()
        th, mv, _ = calibrate(obs, truth, TUNE_FRAMES, tools, weak=False)
        variants.append(("presets' tools, floor 0.35 not calibrated", tools.model_copy(
            update={"class_min_observations": mv}), th, dict.fromkeys(OBJECT_CLASSES, 0.35)))
        th, mv, wk = calibrate(obs, truth, TUNE_FRAMES, tools)
        variants.append(("presets' tools, floor calibrated too", tools.model_copy(
            update={"class_min_observations": mv}), th, wk))
        for name, cfg, cm, wk in variants:
            for part, frames in (("held-out 500-990", TEST_FRAMES), ("all frames", range(1000))):
                r = evaluate(obs, truth, frames, cfg, cm, weak_below=wk)
                rows[f"{name} / {part}"] = r
                print(f"  {name:<40} {part:<18} P {r['precision']:.2f} R {r['recall']:.2f} "
                      f"({r['objects']} objects: {Counter(m['cls'] for m in r['model'])}; missed {r['missed']})")
        name = f"{path.stem}{PRESET_LOOKS.get(args.look, '')}.json"
        if args.write_presets:
            if args.look not in PRESET_LOOKS:
                sys.exit(f"--write-presets: presets are written for the looks {', '.join(PRESET_LOOKS)}")
            (PRESETS / name).write_text(preset(obs, truth, args.look, floors=args.floors).model_dump_json(indent=1) + "\n")
            print(f"  preset → {PRESETS / name}")
        if args.product:
            cfg = PipelineConfig.model_validate_json((PRESETS / f"{path.stem}.json").read_text())
            runs = [("preset as a worker runs it", cfg)]
            if (PRESETS / name).exists() and name != f"{path.stem}.json":
                runs.append((f"{args.look}: its preset ({name})", PipelineConfig.model_validate_json(
                    (PRESETS / name).read_text())))
            elif args.look != "plain" and not args.write_presets:
                runs += [(f"{args.look}: calibrated, floor 0.35", preset(obs, truth, args.look, floors=False)),
                         (f"{args.look}: calibrated with floors", preset(obs, truth, args.look))]
            if args.tiles:
                runs.append((f"preset + cups on {args.tiles}x{args.tiles} tiles",
                             cfg.model_copy(update={"tiles": args.tiles, "tile_classes": ["cup"]})))
            for tag, c in runs:
                for part, r in product(backend, path, c, truth).items():
                    rows[f"{tag} / {part}"] = r
                    print(f"  {tag:<40} {part:<18} P {r['precision']:.2f} R {r['recall']:.2f} "
                          f"({r['objects']} objects: {Counter(m['cls'] for m in r['model'])}; missed {r['missed']}); "
                          f"{r['ms_per_frame']:.0f} ms/frame")
        out[backend] = {"thresholds": {n: cm for n, _, cm, _ in variants}, "weak_floors": {n: w for n, *_, w in variants},
                        "views": {n: c.class_min_observations for n, c, *_ in variants}, "rows": rows}
    if args.json:
        args.json.write_text(json.dumps(out, indent=1, default=str))


if __name__ == "__main__":
    main()
