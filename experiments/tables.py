"""The paper's Tables 1-2, measured through the running system.

For each site: the route's RGB-D frames are rendered once by the simulator (cached under
``data/bench/``, tagged with the true scene label and the map-frame pose; the same
recording ``benchmarks/bench_perception.py`` uses), then one deployment is started — a
router, an observation store serving those frames, one perception worker with the trained
detector (no result cache, so every run recomputes) and the NLU service — and each of the
six instructions is sent through the service under B, OF, AP and OF+AP, one after the
other on the same stored observations (``dry_run``: no command to a robot; grounded
relative to the start pose, as in the paper). Per row: perception runtime (the service's
world-model request, median over ``repeats``), objects in the world model, grounding DCG
runtime, the grounded command, whether it is the same object as B's, and whether it is the
object the grounding model picks in the site's *true* world (ground truth).

With ``--poses N`` the same instructions are also judged from ``N`` robot poses spread evenly
along the route (:func:`route_poses`): B and OF+AP through the service with ``robot_pose`` set to
each pose, against the object the grounding model picks in the true world with the robot there
and against the one it picks among the objects the frames show (:func:`run_site_poses`). The
perception does not depend on the pose, so that part's worker keeps a result cache (its runtimes
are not the tables'). ``--poses-only`` skips the start-pose tables.

    nlu-server bench tables [--site site1 --site site2] [--json] [--out out/tables.json] [--figures out/figures]
                            [--poses 10 [--poses-only]]
"""
from __future__ import annotations

import json
import os
import platform
import queue
import statistics
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from experiments.figures import table_bar_chart, world_figure
from experiments.launch import PY, Launcher, free_port, nlu_cmd, router_cmd, worker_cmd
from experiments.pose_causes import cause_counts, meaning_of, meaning_pick, miss_cause, true_id
from experiments.route import observable, record, true_objects_map, write_route_log
from nlu_server.client import InstructError, send_instruction
from nlu_server.instruction import InstructionFailed, InstructionPipeline, perception_request
from nlu_server.nlu import NLU
from perception_worker.config import PipelineConfig
from perception_worker.coordinator import request_world_model
from shared.geometry import Pose2D
from shared.keyspace import NLU as NLU_ROOT
from shared.keyspace import nlu_world_key
from shared.messages import RGBD, InstructRequest, WorldModelMsg, decode
from shared.modes import TABLE_NAMES, Mode
from shared.site import load_site, site_path
from shared.world import WorldModel, true_world
from shared.zenoh_config import alive_names, open_session
from simulator.driver import route_trajectory
from simulator.oracle import OracleDetector

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "corpus" / "paper_instructions.json"
RELATIONS = ROOT / "corpus" / "relation_instructions.json"  # issue 15: rows with object-relative relations


def table_instructions(site: str) -> list[dict]:
    """The paper's six instructions of ``site``, then the rows with a relation to a landmark
    (``"relation": true``)."""
    rows = list(json.loads(PAPER.read_text())[site])
    if RELATIONS.exists():
        rows += [dict(ins, relation=True) for ins in json.loads(RELATIONS.read_text()).get(site, [])]
    return rows
SAME_OBJECT_M = 0.3  # two targets are the same physical object when their centres are this close
B, OF_AP = Mode.B.table_name, Mode.OF_AP.table_name  # the report's columns of the two modes compared
con = Console(stderr=True)


def machine() -> dict:
    cpu = ""
    try:
        cpu = next((ln.split(":", 1)[1].strip() for ln in Path("/proc/cpuinfo").read_text().splitlines()
                    if ln.startswith("model name")), "")
    except OSError:
        pass
    return {"platform": platform.platform(), "python": platform.python_version(), "cpu": cpu,
            "cores": os.cpu_count(), "load_avg_1m": round(os.getloadavg()[0], 2),
            "date": datetime.now(timezone.utc).isoformat(timespec="seconds")}


def record_site(site: str, camera_every: int) -> tuple[list[bytes], dict, set[str]]:
    """The route's frames of ``site`` (payloads), oracle labels and the ids of the *observable*
    true objects (seen, ≥ 30 pixels, in a frame taken within the depth stage's 3.5 m of them, or
    in two within the weak evidence's 6 m: what any perception of these frames could find),
    rendered once and cached."""

    payloads, labels, positions, visible = record(site, camera_every)
    reach = PipelineConfig()
    seen = {t[0] for t in observable(true_objects_map(site), positions, visible, far=reach.far_range,
                                     far_frames=reach.fusion.weak_min_observations)}
    return payloads, labels, seen


def true_targets(site_name: str, only: set[str] | None = None, pose: Pose2D | None = None,
                 nlu: NLU | None = None, relations: bool = False) -> tuple[dict, list]:
    """Per paper instruction: the object the grounding model picks in the true world (map frame
    = the start pose's frame) with the robot at ``pose`` (map frame; default: the start pose, the
    origin), and the true objects in that frame. ``only``: a world of just these objects (the
    observable ones). ``nlu``: the loaded models (default: loaded here)."""

    site = load_site(site_path(site_name))
    world = true_world(site, pose if pose is not None else Pose2D(0.0, 0.0, 0.0))
    if only is not None:
        world.objects = [o for o in world.objects if o.id in only]
    inv = site.start.inverse()
    for o in world.objects:
        o.center = np.array([*inv.transform_points(np.asarray(o.center[:2])[None, :])[0], o.center[2]])
    nlu = nlu or NLU.load()
    out = {}
    for ins in (table_instructions(site_name) if relations else json.loads(PAPER.read_text())[site_name]):
        g = nlu.understand(ins["text"], world)
        out[ins["text"]] = g["command"]["target"]["id"] if g["command"] else None
    return out, world.objects


def route_poses(site_name: str, n: int) -> list[Pose2D]:
    """``n`` robot poses spread evenly along the site's route by distance driven, from the start
    pose to the route's end, in the map frame (the start pose's frame, as :func:`true_targets`'
    objects): the true poses of :func:`~simulator.driver.route_trajectory`, the first one where
    the robot has driven each ``k / (n - 1)`` of the route."""
    if n <= 0:
        return []
    site = load_site(site_path(site_name))
    traj = route_trajectory(site)
    xy = np.array([p.as_tuple()[:2] for p in traj])
    along = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    at = np.linspace(0.0, along[-1], n) if n > 1 else np.zeros(1)
    inv = site.start.inverse()
    return [inv.compose(traj[min(int(np.searchsorted(along, d)), len(traj) - 1)]) for d in at]


def identify(target: dict | None, truth: list) -> str | None:
    """The true object a perceived target is (same class, nearest centre within 0.5 m:
    :func:`experiments.pose_causes.true_id`)."""
    return true_id(target["cls"], target["center"], truth) if target else None


def _same(a: dict | None, b: dict | None, true_a: str | None = None, true_b: str | None = None) -> bool:
    if a is None or b is None:
        return a is None and b is None
    if true_a is not None and true_b is not None:
        return true_a == true_b
    return a["cls"] == b["cls"] and float(np.hypot(*(np.subtract(a["center"][:2], b["center"][:2])))) < SAME_OBJECT_M


class Deployment:
    """Router + observation store of recorded frames + perception worker(s) + the NLU service.
    ``cache``: the workers keep their per-frame results (one SQLite file of the deployment), so that
    asking again for the same world model costs no detection (not for the runtime tables).
    ``workers``: how many perception workers (``w1``, ``w2``, …; the NLU service shards over them)."""

    def __init__(self, site: str, camera_every: int, detector: str, processes: int, robot: str = "husky1",
                 oracle_labels: dict | None = None, cache: bool = False, workers: int = 1,
                 worker_config: PipelineConfig | None = None):
        self.site, self.camera_every, self.detector, self.processes, self.robot = (
            site, camera_every, detector, processes, robot)
        self.oracle_labels, self.cache, self.workers = oracle_labels, cache, workers
        self.worker_config = worker_config  # the workers' PipelineConfig (None: their default)

    def __enter__(self) -> "Deployment":
        self._tmp = tempfile.TemporaryDirectory(prefix="cnlu-tables-")
        tmp = Path(self._tmp.name)
        # the robot's own store (an MCAP log of the route's frames and scans) served by the robot agent
        write_route_log(tmp / "store.mcap", self.site, self.camera_every, self.robot)
        spec = self.detector
        if self.detector == "oracle":
            OracleDetector({k: [(c, tuple(b)) for c, b in v] for k, v in (self.oracle_labels or {}).items()}).save(tmp / "o.json")
            spec = f"oracle:{tmp / 'o.json'}"
        self.ep = f"tcp/127.0.0.1:{free_port()}"
        self.launcher = Launcher(log=open(tmp / "deployment.log", "w")).__enter__()
        try:
            self.launcher.start("router", router_cmd(self.ep))
            # the route's labels are the true ones, exact where the robot crosses into the next place
            self.launcher.start("store", [PY, "-m", "robot_agent.cli", "serve-store", str(tmp / "store.mcap"),
                                          "--robot", self.robot, "--connect", self.ep, "--place-cuts"], ready_timeout=60)
            extra: list[str] = []
            if self.worker_config is not None:
                (tmp / "worker.json").write_text(self.worker_config.model_dump_json())
                extra = ["--config", str(tmp / "worker.json")]
            for i in range(1, self.workers + 1):
                self.launcher.start("worker" if i == 1 else f"worker{i}",
                                    worker_cmd(self.ep, f"w{i}", spec, self.processes,
                                               tmp / "results.sqlite" if self.cache else None, *extra), ready_timeout=120)
            self.launcher.start("nlu", nlu_cmd(self.ep, "nlu1"), ready_timeout=120)
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.launcher.__exit__(*exc)
        if self.launcher.log:
            self.launcher.log.close()
        self._tmp.cleanup()


def run_site(site: str, detector: str, camera_every: int, repeats: int, processes: int,
             figures_dir: Path | None = None, worker_config: PipelineConfig | None = None) -> tuple[list[dict], dict]:

    with con.status(f"{site}: recording the route's frames"):
        payloads, labels, seen = record_site(site, camera_every)
    expected, truth = true_targets(site, relations=True)
    reachable, _ = true_targets(site, only=seen, relations=True)
    rows, info = [], {"frames": len(payloads), "megabytes": round(sum(map(len, payloads)) / 1e6, 1)}
    con.print(f"{site}: {len(payloads)} frames ({info['megabytes']} MB); starting the deployment")
    with Deployment(site, camera_every, detector, processes, oracle_labels=labels,
                    worker_config=worker_config) as dep, open_session(dep.ep) as s:
        published: queue.Queue = queue.Queue()  # the world model of each instruction (per-stage timings)
        sub = s.declare_subscriber(nlu_world_key("nlu1", "husky1"), lambda smp: published.put(smp.payload.to_bytes()))
        _wait_for_nlu(s)
        send_instruction(s, "go to the nearest cup", "husky1", Mode.OF_AP, timeout=120, dry_run=True)  # warm-up
        for ins in table_instructions(site):
            row = {"site": site, "instruction": ins["text"], "relation": bool(ins.get("relation")), "runtime": {}, "objects": {}, "grounding_runtime": {},
                   "command": {}, "end_to_end": {}, "frames": {}, "bytes_fetched": {}, "true_target": {}}
            # the four modes in turn, ``repeats`` rounds: each mode's runs fall in the same stretches of time,
            # so a change in the machine's load (other jobs) moves B and OF+AP alike
            by_mode: dict = {mode: ([], []) for mode in Mode}
            for _ in range(repeats):
                for mode in Mode:
                    while not published.empty():
                        published.get_nowait()
                    t0 = time.perf_counter()
                    r = send_instruction(s, ins["text"], "husky1", mode, timeout=600, dry_run=True,
                                         robot_pose=[0.0, 0.0, 0.0])
                    by_mode[mode][0].append((r, time.perf_counter() - t0))
                    try:
                        by_mode[mode][1].append(decode(published.get(timeout=2.0), WorldModelMsg).timings)
                    except queue.Empty:
                        pass
            for mode in Mode:
                key = mode.table_name
                runs, stages = by_mode[mode]
                if stages:  # the worker's own per-stage seconds (summed over frames), median over repeats
                    keys = sorted(set.intersection(*(set(t) for t in stages)))
                    row.setdefault("stages", {})[key] = {k: round(statistics.median(t[k] for t in stages), 4)
                                                         for k in keys}
                r = runs[0][0]
                row["runtime"][key] = round(statistics.median(x.timings["perception"] for x, _ in runs), 4)
                row["objects"][key] = r.world_model_size
                row["grounding_runtime"][key] = round(statistics.median(x.timings["grounding_dcg"] for x, _ in runs), 6)
                row["end_to_end"][key] = round(statistics.median(w for _, w in runs), 4)
                row["frames"][key], row["bytes_fetched"][key] = r.frames, r.bytes_fetched
                cmd = r.command.target.model_dump() if r.command else None
                row["command"][key] = cmd
                row["true_target"][key] = identify(cmd, truth)
                con.print(f"  {ins['text'][:44]:44s} {key:5s} {row['runtime'][key]:7.3f} s {r.world_model_size:3d} objects"
                          f" → {cmd['id'] + ' ' + (cmd['color'] or '') + ' ' + cmd['cls'] if cmd else 'no match: ' + str(r.no_match)}")
            row["ratio_to_b"] = {k: round(v / row["runtime"][B], 4) for k, v in row["runtime"].items()}
            # the same command = the robot is sent to the same object: the same true object when both
            # targets are identified, else the same class within SAME_OBJECT_M
            row["same_command_as_b"] = all(_same(row["command"][k], row["command"][B], row["true_target"][k],
                                                 row["true_target"][B]) for k in row["command"])
            row["target_offset_from_b_m"] = {
                k: (round(float(np.hypot(*np.subtract(v["center"][:2], row["command"][B]["center"][:2]))), 3)
                    if v and row["command"][B] else None) for k, v in row["command"].items()}
            row["expected_target"] = expected[ins["text"]]
            row["correct"] = {k: v == expected[ins["text"]] for k, v in row["true_target"].items()}
            # the same judged among the objects the stored frames show within 3.5 m: a target the
            # route never brings into range cannot be grounded from these observations
            row["expected_target_observable"] = reachable[ins["text"]]
            row["correct_observable"] = {k: v == reachable[ins["text"]] for k, v in row["true_target"].items()}
            rows.append(row)
        sub.undeclare()
        if figures_dir is not None:

            b = request_world_model(s, "husky1", None, None, 600)
            first = json.loads(PAPER.read_text())[site][0]
            z, p = _ofap_request(s, first["text"])
            compact = request_world_model(s, "husky1", z, p, 600)
            route = []
            for pl in payloads:
                m = decode(pl, RGBD)
                route.append((m.pose[0], m.pose[1], m.scene))
            tgt = rows[0]["command"][OF_AP]
            info["figure"] = str(world_figure(site, b, compact, first["text"], route, figures_dir,
                                              target=tgt["center"] if tgt else None))
    return rows, info


def _wait_for_nlu(session, timeout: float = 30.0) -> None:
    """Until the NLU service's liveliness token reaches this session (it is up when it says READY,
    but on a loaded machine the token can reach a new session through the router later)."""
    deadline = time.monotonic() + timeout
    while not alive_names(session, NLU_ROOT) and time.monotonic() < deadline:
        time.sleep(0.2)


def _ofap_request(session, text: str):
    r = send_instruction(session, text, "husky1", Mode.OF_AP, timeout=600, dry_run=True, robot_pose=[0.0, 0.0, 0.0])

    return perception_request(Mode.OF_AP, r.scenes, r.classifiers)


POSES_PERCEPTION = ("one perception worker with a result cache: the frames are the same for every pose, so "
                    "only the first world model of each request is computed; runtimes are not measured here")


def run_site_poses(site: str, detector: str, camera_every: int, n: int, processes: int,
                   worker_config: PipelineConfig | None = None) -> tuple[list[dict], dict]:
    """The table's instructions of ``site`` (the paper's six, then the relation rows:
    :func:`table_instructions`) judged from ``n`` poses along the route (:func:`route_poses`).

    Per pose and instruction: B and OF+AP through the service (``dry_run``, ``robot_pose`` = the
    pose, map frame) on the same stored frames, each target identified as a true object, against
    the true target from that pose (:func:`true_targets` with ``pose``) and the true target among
    the objects the frames show (``only`` = :func:`record_site`'s observable ids). A row B gets
    wrong there carries its cause (``miss``: :func:`experiments.pose_causes.miss_cause`)."""

    with con.status(f"{site}: recording the route's frames"):
        payloads, labels, seen = record_site(site, camera_every)
    poses = route_poses(site, n)
    site_file = load_site(site_path(site))
    site_start = site_file.start
    nlu = NLU.load()
    instructions = table_instructions(site)
    texts = [ins["text"] for ins in instructions]
    relation = {ins["text"]: bool(ins.get("relation")) for ins in instructions}
    meanings = {ins["text"]: meaning_of(ins) for ins in instructions}
    rows: list[dict] = []
    con.print(f"{site}: {len(payloads)} frames; judging {len(texts)} instructions from {len(poses)} poses "
              f"along the route ({POSES_PERCEPTION})")
    with Deployment(site, camera_every, detector, processes, oracle_labels=labels, cache=True,
                    worker_config=worker_config) as dep, open_session(dep.ep) as s:
        send_instruction(s, "go to the nearest cup", "husky1", Mode.OF_AP, timeout=120, dry_run=True)  # warm-up
        published: queue.Queue = queue.Queue()  # (attachment, world model) the service grounded in: B's, for a miss's cause
        sub = s.declare_subscriber(nlu_world_key("nlu1", "husky1"), lambda smp: published.put(
            (smp.attachment.to_bytes().decode() if smp.attachment else "", smp.payload.to_bytes())))
        for i, pose in enumerate(poses):
            expected, truth = true_targets(site, pose=pose, nlu=nlu, relations=True)
            reachable, _ = true_targets(site, only=seen, pose=pose, nlu=nlu, relations=True)
            at = [round(v, 3) for v in pose.as_tuple()]
            for text in texts:
                cmd, tgt, objects = {}, {}, {}
                for mode in (Mode.B, Mode.OF_AP):
                    while not published.empty():
                        published.get_nowait()
                    r = send_instruction(s, text, "husky1", mode, timeout=600, dry_run=True, robot_pose=list(pose.as_tuple()))
                    if r.robot_pose_source != "request" or not np.allclose(r.robot_pose, pose.as_tuple(), atol=1e-6):
                        raise RuntimeError(f"the service grounded {text!r} from {r.robot_pose} ({r.robot_pose_source}), "
                                           f"not from the requested pose {at}")
                    key = mode.table_name
                    cmd[key] = r.command.target.model_dump() if r.command else None
                    tgt[key] = identify(cmd[key], truth)
                    objects[key] = r.world_model_size
                    while mode is Mode.B:  # "mode|command id|text" (nlu_server.service)
                        att, payload = published.get(timeout=10.0)
                        if att.startswith(f"{Mode.B}|") and att.endswith(f"|{text}"):
                            b_world = WorldModel.from_msg(decode(payload, WorldModelMsg))
                            break
                want, want_obs = expected[text], reachable[text]
                row = {"site": site, "pose_index": i, "pose": at,
                       "pose_site": [round(v, 3) for v in site_start.compose(pose).as_tuple()],
                       "instruction": text, "relation": relation[text], "command": cmd, "objects": objects, "target": tgt,
                       "true_target": want, "true_target_observable": want_obs,
                       "correct": {k: v == want for k, v in tgt.items()},
                       "correct_observable": {k: v == want_obs for k, v in tgt.items()},
                       "same_as_b": _same(cmd[OF_AP], cmd[B], tgt[OF_AP], tgt[B]),
                       "robot_in_region": site_file.label_at(site_start.compose(pose).as_tuple()[:2]) == meanings[text]["region"]}
                # the judge checked: the true targets are what the instruction's meaning picks (site file alone)
                xy, mean = (pose.x, pose.y), meanings[text]
                row["truth_as_meaning"] = (meaning_pick(truth, mean, xy)[0] == want and
                                           meaning_pick([t for t in truth if t.id in seen], mean, xy)[0] == want_obs)
                if not row["correct_observable"][B]:  # why B missed (experiments.pose_causes)
                    row["miss"] = miss_cause(nlu, text, meanings[text], b_world, cmd[B]["id"] if cmd[B] else None,
                                             truth, seen, want_obs, pose)
                rows.append(row)
                con.print(f"  pose {i:2d} ({at[0]:6.2f},{at[1]:6.2f}) {text[:44]:44s} B {tgt[B] or '-':>10s} "
                          f"OF+AP {tgt[OF_AP] or '-':>10s} true {want or '-':>10s} observable {want_obs or '-':>10s}"
                          f"{'' if row['same_as_b'] else '  (OF+AP ≠ B)'}"
                          f"{'  miss: ' + row['miss']['cause'] + ' ' + row['miss']['detail'] if row.get('miss') else ''}",
                          soft_wrap=True)
        sub.undeclare()
    return rows, {"poses": len(poses), "frames": len(payloads), "perception": POSES_PERCEPTION}


def _pose_totals(rows: list[dict]) -> dict:
    n = len(rows)
    counts = {"b_right_observable": sum(r["correct_observable"][B] for r in rows),
              "ofap_right_observable": sum(r["correct_observable"][OF_AP] for r in rows),
              "b_right": sum(r["correct"][B] for r in rows), "ofap_right": sum(r["correct"][OF_AP] for r in rows),
              "ofap_same_as_b": sum(r["same_as_b"] for r in rows)}
    return {"n": n, **counts, **{f"{k}_pct": round(100.0 * v / n, 1) if n else None for k, v in counts.items()},
            "true_targets": sorted({r["true_target"] or "-" for r in rows}),
            "true_targets_observable": sorted({r["true_target_observable"] or "-" for r in rows}),
            "b_miss_causes": cause_counts(rows),  # B's misses among the observable objects, by cause
            "truth_as_meaning": sum(r.get("truth_as_meaning", False) for r in rows),
            "true_target_not_observable": sum(r["true_target"] != r["true_target_observable"] for r in rows)}


def pose_summary(rows: list[dict]) -> dict:
    """Totals of the pose rows, over all, per site and per site and instruction: B right among the
    observable objects, OF+AP right (there and in the true world), OF+AP the same object as B (%
    and counts), and the distinct true targets the poses give."""
    out = {"all": _pose_totals(rows), "paper": _pose_totals([r for r in rows if not r.get("relation")]), "sites": {}}
    for site in dict.fromkeys(r["site"] for r in rows):
        srows = [r for r in rows if r["site"] == site]
        out["sites"][site] = {"all": _pose_totals(srows), "poses": len({r["pose_index"] for r in srows}),
                              "paper": _pose_totals([r for r in srows if not r.get("relation")]),
                              "instructions": {t: _pose_totals([r for r in srows if r["instruction"] == t])
                                               for t in dict.fromkeys(r["instruction"] for r in srows)}}
    return out


def run_tables(sites: list[str], detector: str = "cnlu", camera_every: int = 20, repeats: int = 3,
               processes: int = 1, quiet: bool = False, figures_dir: Path | None = None,
               poses: int = 0, poses_only: bool = False, tiles: int = 0, tile_classes: list[str] | None = None,
               mirror: str | None = None) -> dict:
    """The start-pose tables (unless ``poses_only``) and, with ``poses`` > 0, the instructions
    judged from that many poses along each route (``report["poses"]``, ``report["poses_summary"]``).
    ``tiles`` ≥ 2: the worker also detects ``tile_classes`` (of those asked) on that many tiles a
    side (``PipelineConfig.tiles``); ``mirror``: it also detects on the mirrored image
    (``PipelineConfig.mirror``)."""
    worker = PipelineConfig(tiles=tiles, tile_classes=tile_classes, mirror=mirror) if tiles >= 2 or mirror else None
    rows, info, pose_rows = [], {}, []
    for site in sites:
        if not poses_only:
            r, i = run_site(site, detector, camera_every, repeats, processes, figures_dir, worker)
            rows += r
            info[site] = i
        if poses > 0:
            r, i = run_site_poses(site, detector, camera_every, poses, processes, worker)
            pose_rows += r
            info.setdefault(site, {})["poses"] = i
    m = machine() | {"detector": detector, "repeats": repeats, "camera_every": camera_every,
                     "worker_processes": processes, "sites": info,
                     "tiles": {"n": tiles, "classes": tile_classes} if tiles >= 2 else None, "mirror": mirror}
    report = {"rows": rows, "machine": m}
    if poses > 0:
        m["poses"] = poses
        report["poses"] = pose_rows
        report["poses_summary"] = pose_summary(pose_rows)
    if figures_dir is not None and rows:
        m["bar_chart"] = str(table_bar_chart(report, figures_dir))
    return report


def summary(report: dict) -> dict:
    rows = report["rows"]
    ratios = [r["runtime"][OF_AP] / r["runtime"][B] for r in rows]
    paper = [r["runtime"][OF_AP] / r["runtime"][B] for r in rows if not r.get("relation")] or ratios
    return {"rows": len(rows), "ofap_over_b_median": round(statistics.median(ratios), 4),
            "ofap_over_b_median_paper_rows": round(statistics.median(paper), 4),
            "bytes_ofap_over_b_median": round(statistics.median(r["bytes_fetched"][OF_AP] / max(r["bytes_fetched"][B], 1)
                                                                for r in rows), 4),
            "ofap_over_b_min": round(min(ratios), 4), "ofap_over_b_max": round(max(ratios), 4),
            "same_command_as_b": sum(r["same_command_as_b"] for r in rows),
            "correct": {k: sum(r["correct"][k] for r in rows) for k in TABLE_NAMES},
            "correct_observable": {k: sum(r.get("correct_observable", r["correct"])[k] for r in rows)
                                   for k in TABLE_NAMES},
            "end_to_end_ofap_median_s": round(statistics.median(r["end_to_end"][OF_AP] for r in rows), 4),
            "end_to_end_ofap_max_s": round(max(r["end_to_end"][OF_AP] for r in rows), 4)}


def print_tables(report: dict) -> None:
    out = Console(width=None if sys.stdout.isatty() else 150)
    if report["rows"]:
        _print_start_tables(out, report)
    if report.get("poses"):
        print_pose_tables(out, report)
    out.print(f"machine: {report['machine']['cpu']} ×{report['machine']['cores']}, load {report['machine']['load_avg_1m']}, "
              f"detector {report['machine']['detector']}")


def _print_start_tables(out: Console, report: dict) -> None:
    for site in dict.fromkeys(r["site"] for r in report["rows"]):
        t = Table(title=f"{site}: perception runtime s (objects) and ratio to B")
        for c in ("instruction", *TABLE_NAMES, "OF+AP/B", "grounding ms B→OF+AP", "same as B", "right object"):
            t.add_column(c)
        for r in (r for r in report["rows"] if r["site"] == site):
            t.add_row(r["instruction"], *(f"{r['runtime'][k]:.2f} ({r['objects'][k]})" for k in TABLE_NAMES),
                      f"{r['ratio_to_b'][OF_AP]:.3f}",
                      f"{r['grounding_runtime'][B] * 1e3:.2f}→{r['grounding_runtime'][OF_AP] * 1e3:.2f}",
                      "yes" if r["same_command_as_b"] else "NO",
                      "/".join("y" if r["correct"][k] else "n" for k in TABLE_NAMES))
        out.print(t)
    s = summary(report)
    out.print(f"OF+AP/B median {s['ofap_over_b_median']:.3f} (range {s['ofap_over_b_min']:.3f}–{s['ofap_over_b_max']:.3f}) "
              f"over {s['rows']} rows ({s['ofap_over_b_median_paper_rows']:.3f} over the paper's); bytes OF+AP/B median "
              f"{s['bytes_ofap_over_b_median']:.3f}; same command as B on {s['same_command_as_b']}/{s['rows']}; right object "
              f"{s['correct']} (among the objects the frames show within 3.5 m: {s['correct_observable']}); end-to-end instruction→command OF+AP median {s['end_to_end_ofap_median_s']:.2f} s, "
              f"max {s['end_to_end_ofap_max_s']:.2f} s")


def print_pose_tables(out: Console, report: dict) -> None:
    """Per site: the totals of the pose rows per instruction and over all of them."""
    s = report["poses_summary"]

    def cells(t: dict) -> list[str]:
        return [str(t["n"]), f"{len(t['true_targets'])}/{len(t['true_targets_observable'])}",
                *(f"{t[k + '_pct']:.0f}% ({t[k]})" for k in
                  ("b_right_observable", "ofap_right_observable", "ofap_right", "ofap_same_as_b"))]

    for site, st in s["sites"].items():
        t = Table(title=f"{site}: judged from {st['poses']} poses along the route (B and OF+AP through the service)")
        for c in ("instruction", "rows", "distinct true targets (all/observable)", "B right (observable)",
                  "OF+AP right (observable)", "OF+AP right (true world)", "OF+AP same as B"):
            t.add_column(c)
        rel = {r["instruction"] for r in report["poses"] if r["site"] == site and r.get("relation")}
        for text, it in st["instructions"].items():
            t.add_row(text + (" (relation)" if text in rel else ""), *cells(it))
        if rel:
            t.add_row("the paper's rows", *cells(st["paper"]), style="bold")
        t.add_row("all", *cells(st["all"]), style="bold")
        out.print(t)
        out.print(f"{site}: B's misses among the observable objects by cause: {_causes_line(st['all'])}")
    a = s["all"]
    out.print(f"from every pose ({a['n']} pose × instruction rows): B right among the observable objects "
              f"{a['b_right_observable_pct']:.1f}%, OF+AP {a['ofap_right_observable_pct']:.1f}% "
              f"(true world: B {a['b_right_pct']:.1f}%, OF+AP {a['ofap_right_pct']:.1f}%); OF+AP the same object as B "
              f"{a['ofap_same_as_b_pct']:.1f}%. Perception: {POSES_PERCEPTION}.")
    p = s.get("paper", a)
    out.print(f"the paper's rows ({p['n']}): B right among the observable objects {p['b_right_observable_pct']:.1f}%, "
              f"OF+AP {p['ofap_right_observable_pct']:.1f}% (true world: B {p['b_right_pct']:.1f}%); OF+AP the same "
              f"object as B {p['ofap_same_as_b_pct']:.1f}%")
    out.print(f"B's misses by cause (experiments.pose_causes): {_causes_line(a)}; the true targets are what the "
              f"instruction's meaning picks on {a.get('truth_as_meaning', 0)}/{a['n']} rows")


def _causes_line(totals: dict) -> str:
    c = totals.get("b_miss_causes") or {}
    return "; ".join(f"{k} {v['n']} (" + ", ".join(f"{o} {n}" for o, n in v["objects"].items()) + ")"
                     for k, v in c.items()) or "none"


# --- held-apart generalisation ----------------------------------------------------------------
def expected_object(site, meaning: dict, pose: Pose2D) -> str | None:
    """The true object a meaning picks in ``site`` (class, colour, region; nearest/farthest from
    ``pose``, site frame), computed from the site file alone, not with the NLU models."""
    cands = [o for o in site.objects if o.cls == meaning["cls"]
             and (meaning.get("color") is None or o.color == meaning["color"])
             and (meaning.get("region") is None or site.object_scene(o) == meaning["region"])]
    if not cands:
        return None
    d = [float(np.hypot(o.center[0] - pose.x, o.center[1] - pose.y)) for o in cands]
    rel = meaning.get("relation")
    if rel == "farthest":
        return cands[int(np.argmax(d))].id
    if rel == "nearest" or len(cands) == 1:
        return cands[int(np.argmin(d))].id
    return "ambiguous"


def _true_perceive(site, world):
    """Perception stand-in for the language check: the site's true objects under (z*, P*)."""

    def perceive(z, p, _left):
        classes = None if p is None else {c[len("detector("):-1] for c in p if c.startswith("detector(")}
        objs = [o for o in world.objects if (z is None or o.scene in z) and (classes is None or o.cls in classes)]
        return WorldModel(objects=objs, robot_pose=world.robot_pose, scenes=z, classifiers=p)
    return perceive


def run_generalisation(corpus: Path, connect: str | None = None, quiet: bool = False, robot: str = "husky1",
                       sites: list[str] | None = None, mode: str | Mode = Mode.OF_AP) -> dict:
    """Held-apart instructions (phrasings the corpus generator does not produce) checked against
    each site's true objects.

    Each line: ``{"site", "text", "meaning": {"cls", "color", "region", "relation"}}`` or
    ``"expect": "no_match"``. The expected object comes from the meaning and the site file
    (:func:`expected_object`, from the site's start pose). Without ``connect`` each instruction
    runs through the service's own pipeline (:class:`InstructionPipeline`: parse, three DCGs,
    OF+AP request) with the site's true objects as perception, so the check is about language.
    With ``connect`` it goes to a running NLU service for ``robot`` (whose observations are of the
    lines' site, in the site frame), grounded from the start pose: language and perception.
    """

    lines = [json.loads(ln) for ln in Path(corpus).read_text().splitlines() if ln.strip()]
    if sites:
        lines = [d for d in lines if d["site"] in sites]
    site_cache: dict = {}
    pipe = None if connect else InstructionPipeline(NLU.load())
    rows = []
    session_cm = None
    if connect:
        session_cm = open_session(connect)
        session = session_cm.__enter__()
    try:
        for d in lines:
            if d["site"] not in site_cache:
                st = load_site(site_path(d["site"]))
                site_cache[d["site"]] = (st, true_world(st, st.start))
            site, world = site_cache[d["site"]]
            want = None if d.get("expect") == "no_match" else expected_object(site, d["meaning"], site.start)
            got, err = None, None
            try:
                if connect:
                    try:
                        r = send_instruction(session, d["text"], robot, mode, timeout=60, dry_run=True,
                                             robot_pose=list(site.start.as_tuple()))
                    except InstructError as e:
                        raise InstructionFailed(e.code, str(e)) from None
                    t = r.command.target if r.command else None
                    got = identify(t.model_dump() if t else None, world.objects)
                else:
                    r, _ = pipe.run(InstructRequest(text=d["text"], robot=robot, mode=mode, dry_run=True),
                                    _true_perceive(site, world), robot_pose=site.start)
                    got = r.command.target.id if r.command else None
            except InstructionFailed as e:
                err = f"{e.code}: {e}"
            rows.append({"site": d["site"], "text": d["text"], "expected": want, "got": got, "error": err,
                         "correct": got == want and err is None})
            if not quiet:
                con.print(f"  {'ok ' if rows[-1]['correct'] else 'BAD'} {d['site']} {d['text'][:60]:60s} → "
                          f"{got or (err or 'no match')[:40]} (expected {want or 'no match'})", no_wrap=True, overflow="ellipsis")
    finally:
        if session_cm is not None:
            session_cm.__exit__(None, None, None)
    match_rows = [r for r in rows if r["expected"] is not None]
    refuse_rows = [r for r in rows if r["expected"] is None]
    return {"n": len(match_rows), "correct": sum(r["correct"] for r in match_rows),
            "no_match_cases": len(refuse_rows), "no_match_correct": sum(r["correct"] for r in refuse_rows),
            "perception": "service" if connect else "true objects", "mode": mode, "rows": rows}
