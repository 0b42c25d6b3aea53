"""Benchmark of the real-data path on 7-Scenes redkitchen (``../shared/data/rgbd/7scenes-redkitchen``).

    .venv/bin/python benchmarks/bench_real.py                       # everything below
    .venv/bin/python benchmarks/bench_real.py --skip-icp --json out/bench_real.json
    .venv/bin/python benchmarks/bench_real.py --make-objects        # rewrite tests/data/redkitchen_objects.json

Figures (``--figures DIR``, default ``out/real``): a Fig. 4-style top-down map of the kitchen (depth
points, camera path, the object list and each backend's world model) and a contact sheet of
NanoDet's detections on labelled frames (hand labels dashed white).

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

from detectors import load_detector
from robot_agent.rgbd_replay import RGBDReplaySource
from training.metrics import ap_per_class, mean_ap

DATA = ROOT.parent / "shared" / "data"
SEQ = DATA / "rgbd" / "7scenes-redkitchen"
MODELS = {"nanodet": DATA / "models" / "nanodet-m-416-coco.onnx", "yolo": DATA / "models" / "yolov8n-int8-coco.onnx"}
LABELS = ROOT / "tests" / "data" / "redkitchen_labels.json"
OBJECTS = ROOT / "tests" / "data" / "redkitchen_objects.json"
MERGE_RADIUS = {"cup": 0.25, "chair": 0.6, "monitor": 0.8, "keyboard": 0.4, "sink": 0.6}
MATCH_RADIUS = {"cup": 0.3, "chair": 0.6, "monitor": 0.6, "keyboard": 0.5, "sink": 0.6}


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
    dets, ms, cpu = [], [], []
    for name, _ in frames:
        img = load_rgb(name)
        t, c = time.perf_counter(), time.process_time()
        got = det.detect(img, classes=classes)
        ms.append(1000 * (time.perf_counter() - t))
        cpu.append(1000 * (time.process_time() - c))
        dets.append(got)
    per = ap_per_class(dets, [g for _, g in frames], 0.5, classes)
    return {"backend": backend, "map50": round(mean_ap(per), 3),
            "per_class": {c: {k: round(v, 3) if isinstance(v, float) else v for k, v in d.items()} for c, d in per.items()},
            "ms_per_frame": round(float(np.median(ms)), 1), "cpu_ms_per_frame": round(float(np.median(cpu)), 1),
            "frames": len(frames)}


def box_centre_3d(depth: np.ndarray, box, intr, cam_to_level: np.ndarray, whole_box: bool = False) -> np.ndarray | None:
    """The box's centre pixel at the median depth of the box's middle, in the level (map) frame."""
    x0, y0, x1, y1 = box
    cu, cv, hw, hh = (x0 + x1) / 2, (y0 + y1) / 2, (x1 - x0) / 4, (y1 - y0) / 4
    crop = depth[int(max(cv - hh, 0)):int(cv + hh) + 1, int(max(cu - hw, 0)):int(cu + hw) + 1].astype(float)
    z = crop[crop > 0]
    if len(z) < 10 and whole_box:  # a screen or a steel basin reads poorly: the readings of the whole box (its frame)
        whole = depth[int(y0):int(y1) + 1, int(x0):int(x1) + 1].astype(float)
        z = whole[whole > 0]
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
            c = box_centre_3d(img.depth, box, img.intrinsics, cam, whole_box=cls in ("monitor", "sink"))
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


def world_model(backend: str, path: Path, objects: dict, poses: str = "dataset", min_score: float = 0.35,
                sensor: bool = True, stages: str = "all") -> dict:
    """The sequence through the agent and the perception pipeline; P/R against the object list.
    ``sensor``: the frames name their depth camera (Kinect v1: range, flying pixels; see
    ``perception_worker.stages.denoise``); False: their depth is taken as exact, as a simulator's.
    ``stages``: ``all`` (B's: denoise, bbox, color and pose on every detection) or ``pose`` (the
    detectors and pose only: a centre from the box's raw depth readings)."""
    from perception_worker.config import PipelineConfig
    from perception_worker.frame import Frame
    from perception_worker.fusion import fuse
    from perception_worker.pipeline import Pipeline
    from perception_worker.plan import parse_classifiers
    from robot_agent.agent import Agent, AgentConfig
    from robot_agent.recording.store import ObservationStore
    from robot_agent.rgbd_replay import KINECT_V1
    from shared.messages import encode

    classes = sorted({o["cls"] for o in objects["objects"]})
    with tempfile.TemporaryDirectory() as tmp:
        store = ObservationStore(Path(tmp) / "real.mcap", "husky1")
        src = RGBDReplaySource(SEQ, poses=poses, scenes="kitchen", depth_sensor=KINECT_V1 if sensor else None)
        agent = Agent(AgentConfig(keyframes={"distance": 0.0, "angle_deg": 0.0}), store, None)
        t = time.perf_counter()
        agent.run(src, rate=0)
        drive_s = time.perf_counter() - t
        det = load_detector(backend, path)
        pipe = Pipeline(det, PipelineConfig())
        extra = ["denoise", "bbox", "color", "pose"] if stages == "all" else ["pose"]
        plan = parse_classifiers([f"detector({c})" for c in classes] + extra)
        obs, t = [], time.perf_counter()
        rgbd = [e for e in store.entries if e.sensor == "rgbd"]
        for e in rgbd:
            res = pipe.process(Frame.from_payload(encode(store.message(e))), plan)
            obs += [o for o in res.objects if o.score >= pipe._class_min.get(o.cls, min_score)]
        per_frame_ms = 1000 * (time.perf_counter() - t) / max(len(rgbd), 1)
        store.close()
    full = fuse(obs)
    out = {"backend": backend, "poses": poses, "stages": stages, "depth_sensor": KINECT_V1.name if sensor else None, "frames": len(rgbd), "perception_ms_per_frame": round(per_frame_ms, 1),
           "drive_s": round(drive_s, 1), "_objects": full}
    for views, tag in ((1, ""), (2, "_2views")):
        model = [m for m in full if len(m.observations) >= views]
        out.update({k + tag: v for k, v in score_model(model, objects["objects"], classes).items()})
    return out


def score_model(model, truth: list[dict], classes: list[str]) -> dict:
    """Precision / recall of a world model against the object list (same class, horizontal distance
    within MATCH_RADIUS, one-to-one, most confident first), the matches' 3D centre error, and the
    duplicates: unmatched objects within MATCH_RADIUS (3D) of a listed object another one matched
    (views of one object that fusion did not merge)."""
    used, errors, tp, dups = set(), [], 0, 0
    for m in sorted(model, key=lambda o: -o.score):
        cands = [(np.linalg.norm(np.asarray(m.center[:2]) - np.asarray(g["center"][:2])), i) for i, g in enumerate(truth)
                 if g["cls"] == m.cls and i not in used]
        near_used = any(np.linalg.norm(np.asarray(m.center) - np.asarray(truth[i]["center"])) <= MATCH_RADIUS[m.cls]
                        for i in used if truth[i]["cls"] == m.cls)
        cands = [c for c in cands if c[0] <= MATCH_RADIUS[m.cls]]
        if not cands and near_used:
            dups += 1
        if cands:
            _, i = min(cands)
            used.add(i)
            errors.append(float(np.linalg.norm(np.asarray(m.center) - np.asarray(truth[i]["center"]))))
            tp += 1
    return {"objects": len(model), "per_class": {c: sum(1 for m in model if m.cls == c) for c in classes},
            "truth": {c: sum(1 for g in truth if g["cls"] == c) for c in classes},
            "precision": round(tp / max(len(model), 1), 3), "recall": round(tp / max(len(truth), 1), 3),
            "centre_error_m_median": round(float(np.median(errors)), 3) if errors else None, "duplicates": dups,
            "missed": [g.get("id", g["cls"]) for i, g in enumerate(truth) if i not in used],
            "model": [{"cls": m.cls, "center": [round(float(v), 2) for v in m.center], "score": round(m.score, 2),
                       "views": len(m.observations)} for m in model]}


COLORS = {"cup": "tab:red", "chair": "tab:brown", "monitor": "tab:blue", "keyboard": "tab:purple", "sink": "tab:cyan"}


def figures(out_dir: Path, objects: dict, worlds: list[dict], labels: dict, backend: str = "nanodet") -> list[Path]:
    """A Fig. 4-style top-down map (the kitchen's depth points, the object list, each backend's world model)
    and a contact sheet of detections on labelled frames (hand labels dashed)."""
    import cv2
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    src = RGBDReplaySource(SEQ, poses="dataset", scenes="kitchen")
    pts = []
    for k, f in enumerate(src):
        if k % 5:
            continue
        img = f.capture()
        cam = f.pose.matrix4() @ img.extrinsics
        d = img.depth[::8, ::8].astype(float) * 0.001
        v, u = np.mgrid[0:img.depth.shape[0]:8, 0:img.depth.shape[1]:8]
        ok = (d > 0) & (d <= 4.0)
        fx, fy, cx, cy = img.intrinsics[2:]
        pc = np.stack([(u[ok] - cx) * d[ok] / fx, (v[ok] - cy) * d[ok] / fy, d[ok]], 1)
        pts.append(pc @ cam[:3, :3].T + cam[:3, 3])
    pts = np.concatenate(pts)
    traj = np.array([t[1][:3, 3] for t in src.trajectory])
    panels = [("object list (hand labels)", objects["objects"])] + [
        (f"world model: {w['backend']} (P {w['precision']}, R {w['recall']})", w["model"]) for w in worlds]
    fig, axes = plt.subplots(1, len(panels), figsize=(5.2 * len(panels), 5.0), squeeze=False)
    for ax, (title, objs) in zip(axes[0], panels):
        sel = pts[:, 2] > 0.05
        ax.scatter(pts[sel, 0], pts[sel, 1], s=0.3, c=np.clip(pts[sel, 2], 0, 2), cmap="Greys", alpha=0.35)
        ax.plot(traj[:, 0], traj[:, 1], "-", color="tab:green", lw=1.2, label="camera path")
        for o in objs:
            c = o["center"]
            ax.scatter([c[0]], [c[1]], s=70, color=COLORS.get(o["cls"], "k"), edgecolor="k", zorder=3)
            ax.annotate(o.get("id", o["cls"]), (c[0], c[1]), fontsize=7, xytext=(3, 3), textcoords="offset points")
        ax.set_title(title, fontsize=9)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m, levelled)")
    axes[0][0].set_ylabel("y (m)")
    axes[0][0].legend(loc="lower left", fontsize=7)
    fig.suptitle("7-Scenes redkitchen: top-down, z up (points above the floor)")
    fig.tight_layout()
    top = out_dir / "real_kitchen_topdown.png"
    fig.savefig(top, dpi=110)
    plt.close(fig)
    det = load_detector(backend, MODELS[backend])
    names = list(labels["frames"])[::3][:10]
    tiles = []
    for name in names:
        rgb = load_rgb(name)
        bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
        for b in labels["frames"][name]:
            x0, y0, x1, y1 = map(int, b["box"])
            for x in range(x0, x1, 8):
                cv2.line(bgr, (x, y0), (min(x + 4, x1), y0), (255, 255, 255), 1)
                cv2.line(bgr, (x, y1), (min(x + 4, x1), y1), (255, 255, 255), 1)
            for y in range(y0, y1, 8):
                cv2.line(bgr, (x0, y), (x0, min(y + 4, y1)), (255, 255, 255), 1)
                cv2.line(bgr, (x1, y), (x1, min(y + 4, y1)), (255, 255, 255), 1)
        for dd in det.detect(rgb):
            if dd.score < 0.35:
                continue
            x0, y0, x1, y1 = map(int, dd.box)
            cv2.rectangle(bgr, (x0, y0), (x1, y1), (0, 255, 0), 2)
            cv2.putText(bgr, f"{dd.cls} {dd.score:.2f}", (x0 + 2, max(y0 - 4, 10)), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                        (0, 255, 0), 1)
        cv2.putText(bgr, name, (8, 470), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 255), 2)
        tiles.append(cv2.resize(bgr, (320, 240)))
    while len(tiles) % 5:
        tiles.append(np.zeros_like(tiles[0]))
    sheet = np.vstack([np.hstack(tiles[i:i + 5]) for i in range(0, len(tiles), 5)])
    contact = out_dir / f"real_kitchen_contact_{backend}.png"
    cv2.imwrite(str(contact), sheet)
    return [top, contact]


def depth_odometry(voxel: float) -> dict:
    src = RGBDReplaySource(SEQ, poses="icp", voxel_size=voxel)
    c = time.process_time()
    for _ in src:
        pass
    cpu = time.process_time() - c
    odo = src.odometry
    return {"frames": len(src.trajectory), "voxel_m": voxel, "ate_m": round(src.ate(), 4),
            "icp_ms_per_frame": round(1000 * odo.seconds / max(odo.frames, 1), 1),
            "replay_cpu_ms_per_frame": round(1000 * cpu / max(odo.frames, 1), 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", type=Path, help="write the results here")
    ap.add_argument("--skip-icp", action="store_true", help="leave out the depth odometry (about a minute)")
    ap.add_argument("--skip-world", action="store_true", help="leave out the world-model run")
    ap.add_argument("--voxel", type=float, default=0.05)
    ap.add_argument("--depth-sensor", choices=("kinect", "none", "both"), default="kinect",
                    help="world model: frames name their Kinect (range, flying pixels), or not (depth taken as exact, "
                         "as before issue 17's depth handling), or both, side by side")
    ap.add_argument("--stages", choices=("all", "pose"), default="all",
                    help="world model: B's stages (denoise, bbox, color, pose) or the detectors and pose only")
    ap.add_argument("--make-objects", action="store_true", help="rebuild the object list from the labels and stop")
    ap.add_argument("--figures", type=Path, default=ROOT / "out" / "real", help="top-down map and contact sheet here")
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
              f"({aps}); {r['ms_per_frame']} ms/frame wall, {r['cpu_ms_per_frame']} ms CPU")
    if not args.skip_icp:
        r = depth_odometry(args.voxel)
        out["odometry"] = r
        print(f"depth odometry (kiss-icp, voxel {r['voxel_m']}): ATE {r['ate_m']} m over {r['frames']} frames, "
              f"kiss-icp {r['icp_ms_per_frame']} ms/frame wall; the whole replay {r['replay_cpu_ms_per_frame']} ms CPU/frame")
    if not args.skip_world:
        sensors = {"kinect": [True], "none": [False], "both": [False, True]}[args.depth_sensor]
        for backend, path in ((b, p) for b, p in MODELS.items() for _ in sensors):
            if path.exists():
                sensor = sensors[sum(1 for w in out["world"] if w["backend"] == backend)]
                r = world_model(backend, path, objects, sensor=sensor, stages=args.stages)
                out["world"].append(r)
                print(f"world model ({backend}, dataset poses, stages {args.stages}, depth sensor "
                      f"{r['depth_sensor'] or 'none (exact depth)'}): {r['objects']} objects {r['per_class']} vs truth "
                      f"{r['truth']}: precision {r['precision']}, recall {r['recall']}, centre error median "
                      f"{r['centre_error_m_median']} m, {r['duplicates']} duplicates; seen in >= 2 frames: "
                      f"{r['objects_2views']} objects, precision "
                      f"{r['precision_2views']}, recall {r['recall_2views']}; {r['perception_ms_per_frame']} ms/frame")
    shown = [w for w in out["world"] if w["depth_sensor"]] or out["world"]  # the map: the Kinect-aware runs
    for p in figures(args.figures, objects, shown, labels):
        print(f"figure: {p}")
    for w in out["world"]:
        w.pop("_objects", None)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
