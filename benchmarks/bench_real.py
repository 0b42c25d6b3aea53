"""Benchmark of the real-data path on 7-Scenes redkitchen (``../shared/data/rgbd/7scenes-redkitchen``).

    .venv/bin/python benchmarks/bench_real.py                       # everything below
    .venv/bin/python benchmarks/bench_real.py --skip-icp --json out/bench_real.json
    .venv/bin/python benchmarks/bench_real.py --make-objects        # rewrite tests/data/redkitchen_objects.json

1. **Detectors**: mAP@0.5 per backend (``nanodet``, ``yolo`` on ``../shared/data/models``) on the 30
   hand-labelled frames (``tests/data/redkitchen_labels.json``), per class and mean, and ms per
   frame (median, onnxruntime, one thread, a 640x480 frame in).
2. **Depth odometry**: kiss-icp on the depth point clouds of all frames (``RGBDReplaySource``,
   poses ``icp``), ATE against the dataset's poses (rigidly aligned), ms per frame.
3. **World model**: the sequence through the robot (``Agent`` into an observation store, poses from
   the dataset, scene ``kitchen``), every stored frame through the perception pipeline (all
   classes, ``Pipeline.process``) and fused (``fusion.fuse``); precision / recall against the
   object list (``tests/data/redkitchen_objects.json``: the labelled boxes placed in 3D with the
   depth and the dataset's poses, merged per class) and centre error of the matches.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from detectors import load_detector  # noqa: E402
from robot_agent.rgbd_replay import RGBDReplaySource  # noqa: E402
from shared.detection import Detection  # noqa: E402
from training.metrics import ap_per_class, mean_ap  # noqa: E402

DATA = ROOT.parent / "shared" / "data"
SEQ = DATA / "rgbd" / "7scenes-redkitchen"
MODELS = {"nanodet": DATA / "models" / "nanodet-m-416-coco.onnx", "yolo": DATA / "models" / "yolov8n-int8-coco.onnx"}
LABELS = ROOT / "tests" / "data" / "redkitchen_labels.json"
OBJECTS = ROOT / "tests" / "data" / "redkitchen_objects.json"
MERGE_RADIUS = {"cup": 0.25, "chair": 0.6, "monitor": 0.6, "keyboard": 0.4}
MATCH_RADIUS = {"cup": 0.3, "chair": 0.6, "monitor": 0.6, "keyboard": 0.5}


def labelled_frames(labels: dict) -> list[tuple[str, list]]:
    return [(name, [(b["cls"], tuple(b["box"])) for b in boxes]) for name, boxes in labels["frames"].items()]


def load_rgb(name: str) -> np.ndarray:
    import cv2

    bgr = cv2.imread(str(SEQ / f"{name}.color.jpg"))
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def detection_map(backend: str, path: Path, labels: dict, score: float = 0.05) -> dict:
    """mAP@0.5 on the labelled frames (over the labelled classes) and ms per frame."""
    det = load_detector(backend, path, score_threshold=score)
    classes = labels["classes"]
    frames = labelled_frames(labels)
    dets, ms = [], []
    for name, _ in frames:
        img = load_rgb(name)
        t = time.perf_counter()
        got = det.detect(img, classes=classes)
        ms.append(1000 * (time.perf_counter() - t))
        dets.append(got)
    per = ap_per_class(dets, [g for _, g in frames], 0.5, classes)
    return {"backend": backend, "map50": round(mean_ap(per), 3),
            "per_class": {c: {k: round(v, 3) if isinstance(v, float) else v for k, v in d.items()} for c, d in per.items()},
            "ms_per_frame": round(float(np.median(ms)), 1), "frames": len(frames)}


def box_centre_3d(depth: np.ndarray, box, intr, cam_to_level: np.ndarray) -> np.ndarray | None:
    """The box's centre pixel at the median depth of the box's middle, in the level (map) frame."""
    x0, y0, x1, y1 = box
    cu, cv, hw, hh = (x0 + x1) / 2, (y0 + y1) / 2, (x1 - x0) / 4, (y1 - y0) / 4
    crop = depth[int(max(cv - hh, 0)):int(cv + hh) + 1, int(max(cu - hw, 0)):int(cu + hw) + 1].astype(float)
    z = crop[crop > 0]
    if len(z) < 10:
        return None
    d = float(np.median(z)) * 0.001
    p = np.array([(cu - intr[4]) * d / intr[2], (cv - intr[5]) * d / intr[3], d, 1.0])
    return (cam_to_level @ p)[:3]


def make_objects(labels: dict) -> dict:
    """The object list: every labelled box placed in 3D (dataset poses), merged per class by distance."""
    frames = dict(labelled_frames(labels))
    src = RGBDReplaySource(SEQ, poses="dataset", scenes="kitchen")
    placed: list[tuple[str, np.ndarray, str]] = []
    for f in src:
        name = src.seq.frames[src.trajectory[-1][0]].depth.name[: -len(".depth.png")]
        if name not in frames:
            continue
        img = f.capture()
        cam = f.pose.matrix4() @ img.extrinsics
        for cls, box in frames[name]:
            c = box_centre_3d(img.depth, box, img.intrinsics, cam)
            if c is not None:
                placed.append((cls, c, name))
    objects: list[dict] = []
    for cls, c, name in placed:
        best = None
        for o in objects:
            if o["cls"] == cls and np.linalg.norm(np.mean(o["_pts"], 0) - c) <= MERGE_RADIUS[cls]:
                best = o
                break
        if best is None:
            objects.append({"cls": cls, "_pts": [c], "frames": [name]})
        else:
            best["_pts"].append(c)
            best["frames"].append(name)
    out = []
    counts: dict[str, int] = {}
    for o in objects:
        if len(o["_pts"]) < 2:
            continue  # seen once: too uncertain to be ground truth
        counts[o["cls"]] = counts.get(o["cls"], 0) + 1
        out.append({"id": f"{o['cls']}_{counts[o['cls']]}", "cls": o["cls"],
                    "center": [round(float(v), 3) for v in np.median(o["_pts"], 0)],
                    "spread_m": round(float(np.median(np.linalg.norm(np.array(o["_pts"]) - np.median(o["_pts"], 0), axis=1))), 3),
                    "frames": sorted(set(o["frames"]))})
    return {"sequence": labels["sequence"],
            "frame": "levelled world frame of RGBDReplaySource(poses='dataset'): z up, z = 0 on the floor",
            "how": "each hand-labelled box's centre pixel at the median depth of the box's middle, through the "
                   "dataset's pose; merged per class within " + json.dumps(MERGE_RADIUS) + " m; objects labelled "
                   "in one frame only are left out",
            "objects": out}


def world_model(backend: str, path: Path, objects: dict, poses: str = "dataset", min_score: float = 0.35) -> dict:
    """The sequence through the agent and the perception pipeline; P/R against the object list."""
    from perception_worker.config import PipelineConfig
    from perception_worker.frame import Frame
    from perception_worker.fusion import fuse
    from perception_worker.pipeline import Pipeline
    from perception_worker.plan import parse_classifiers
    from robot_agent.agent import Agent, AgentConfig
    from robot_agent.store import ObservationStore
    from shared.messages import encode

    classes = sorted({o["cls"] for o in objects["objects"]})
    with tempfile.TemporaryDirectory() as tmp:
        store = ObservationStore(Path(tmp) / "real.mcap", "husky1")
        src = RGBDReplaySource(SEQ, poses=poses, scenes="kitchen")
        agent = Agent(AgentConfig(keyframes={"distance": 0.0, "angle_deg": 0.0}), store, None)
        t = time.perf_counter()
        agent.run(src, rate=0)
        drive_s = time.perf_counter() - t
        det = load_detector(backend, path)
        pipe = Pipeline(det, PipelineConfig())
        plan = parse_classifiers([f"detector({c})" for c in classes] + ["pose"])
        obs, t = [], time.perf_counter()
        rgbd = [e for e in store.entries if e.sensor == "rgbd"]
        for e in rgbd:
            res = pipe.process(Frame.from_payload(encode(store.message(e))), plan)
            obs += [o for o in res.objects if o.score >= min_score]
        per_frame_ms = 1000 * (time.perf_counter() - t) / max(len(rgbd), 1)
        store.close()
    model = fuse(obs)
    truth = objects["objects"]
    used, errors, tp = set(), [], 0
    for m in sorted(model, key=lambda o: -o.score):
        cands = [(np.linalg.norm(np.asarray(m.center[:2]) - np.asarray(g["center"][:2])), i) for i, g in enumerate(truth)
                 if g["cls"] == m.cls and i not in used]
        cands = [c for c in cands if c[0] <= MATCH_RADIUS[m.cls]]
        if cands:
            d, i = min(cands)
            used.add(i)
            errors.append(float(np.linalg.norm(np.asarray(m.center) - np.asarray(truth[i]["center"]))))
            tp += 1
    return {"backend": backend, "poses": poses, "frames": len(rgbd), "objects": len(model),
            "per_class": {c: sum(1 for m in model if m.cls == c) for c in classes},
            "truth": {c: sum(1 for g in truth if g["cls"] == c) for c in classes},
            "precision": round(tp / max(len(model), 1), 3), "recall": round(tp / max(len(truth), 1), 3),
            "centre_error_m_median": round(float(np.median(errors)), 3) if errors else None,
            "perception_ms_per_frame": round(per_frame_ms, 1), "drive_s": round(drive_s, 1),
            "model": [{"cls": m.cls, "center": [round(float(v), 2) for v in m.center], "score": round(m.score, 2)}
                      for m in model]}


def depth_odometry(voxel: float) -> dict:
    src = RGBDReplaySource(SEQ, poses="icp", voxel_size=voxel)
    for _ in src:
        pass
    odo = src.odometry
    return {"frames": len(src.trajectory), "voxel_m": voxel, "ate_m": round(src.ate(), 4),
            "icp_ms_per_frame": round(1000 * odo.seconds / max(odo.frames, 1), 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", type=Path, help="write the results here")
    ap.add_argument("--skip-icp", action="store_true", help="leave out the depth odometry (about a minute)")
    ap.add_argument("--skip-world", action="store_true", help="leave out the world-model run")
    ap.add_argument("--voxel", type=float, default=0.05)
    ap.add_argument("--make-objects", action="store_true", help="rebuild the object list from the labels and stop")
    args = ap.parse_args()
    if not SEQ.is_dir():
        sys.exit(f"bench_real: {SEQ} is absent (the 7-Scenes frames live outside the repository)")
    labels = json.loads(LABELS.read_text())
    if args.make_objects:
        objs = make_objects(labels)
        OBJECTS.write_text(json.dumps(objs, indent=1) + "\n")
        print(f"{len(objs['objects'])} objects → {OBJECTS}")
        return
    objects = json.loads(OBJECTS.read_text())
    out: dict = {"detectors": [], "world": []}
    for backend, path in MODELS.items():
        if not path.exists():
            print(f"{backend}: {path} absent, skipped")
            continue
        r = detection_map(backend, path, labels)
        out["detectors"].append(r)
        aps = ", ".join(f"{c} {v['ap']:.2f}" for c, v in r["per_class"].items())
        print(f"{backend}: mAP@0.5 {r['map50']:.3f} on {r['frames']} labelled frames "
              f"({aps}); {r['ms_per_frame']} ms/frame")
    if not args.skip_icp:
        r = depth_odometry(args.voxel)
        out["odometry"] = r
        print(f"depth odometry (kiss-icp, voxel {r['voxel_m']}): ATE {r['ate_m']} m over {r['frames']} frames, "
              f"{r['icp_ms_per_frame']} ms/frame")
    if not args.skip_world:
        for backend, path in MODELS.items():
            if path.exists():
                r = world_model(backend, path, objects)
                out["world"].append(r)
                print(f"world model ({backend}, dataset poses): {r['objects']} objects {r['per_class']} vs truth "
                      f"{r['truth']}: precision {r['precision']}, recall {r['recall']}, centre error median "
                      f"{r['centre_error_m_median']} m; {r['perception_ms_per_frame']} ms/frame perception")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
