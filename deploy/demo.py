"""The end-to-end demo (the README's main command, ``bash scripts/demo.sh`` → ``python -m deploy.demo``).

One run, all on this machine, every part a real process talking over a real Zenoh router:

1. a router (``cnlu-router``) on a free loopback port;
2. the robot: the agent (``robot-agent sim``) drives site 1's route in the simulator, localises
   with kiss-icp, labels every observation with the scene classifier and stores it under
   ``robots/husky1/obs/<scene>/<sensor>/<seq>``; the demo waits until the drive is done. If
   the agent's CLI is not installed, a stand-in serves the same route's frames, rendered by
   the simulator with true labels and poses (it says so in its output: ``--robot recorded``);
3. a perception worker (``perception-worker serve``, the trained detector) and the NLU service
   (``nlu-server serve``);
4. the paper's six instructions for the site (``corpus/paper_instructions.json``), each sent
   through the service as B (the exhaustive world model) and OF+AP (the compact one), grounded
   from the robot's start pose as in the paper's tables; printed: what each was understood as,
   what it was grounded to (and whether that is the true object), perception runtime and
   objects under B and OF+AP;
5. one instruction for real: the command goes to ``robots/husky1/cmd`` and the demo follows the
   robot's status until it arrives (when the agent runs a command executor);
6. the figures (PNG) in ``--out``: the Fig. 4-style panels over the floor plan, the runtime bars,
   and the drive's contact sheet when the simulator provides one.

Everything is stopped at the end, on errors, on Ctrl-C and on SIGTERM (``experiments.launch.Launcher``).
"""
from __future__ import annotations

import hashlib
import importlib.util
import json
import os
import queue
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Optional

import numpy as np
import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, SpinnerColumn, TextColumn, TimeElapsedColumn
from rich.table import Table

from experiments.figures import table_bar_chart, world_figure
from experiments.launch import PY, ROOT, Launcher, agent_cmd, free_port, nlu_cmd, router_cmd, worker_cmd
from experiments.route import record, write_store
from nlu_server.client import InstructError, StatusWatch, send_instruction
from nlu_server.nlu import NLU
from perception_worker.config import FusionConfig, PipelineConfig
from robot_agent.rgbd_replay import RGBDReplaySource, SequenceError
from robot_agent.ros.bag import BagSequence, is_bag
from shared.camera_cli import (
    CAMERA_FILE,
    CAMERA_HEIGHT,
    DEPTH_CHECK,
    DEPTH_RANGE,
    DEPTH_SCALE,
    DEPTH_SHIFT,
    INTRINSICS,
    INTRINSICS_CHECK,
    POSE_CHECK,
    POSE_CONVENTION,
)
from shared.camera_model import CameraModelError, camera_options
from shared.geometry import Pose2D
from shared.keyspace import nlu_world_key, obs_key, obs_selector, robot_key
from shared.messages import RGBD, DecodeError, PoseMsg, WorldModelMsg, decode
from shared.modes import Mode
from shared.site import load_site, site_path
from shared.world import WorldModel, true_world
from shared.zenoh_config import open_session
from simulator.driver import route_trajectory
from simulator.oracle import OracleDetector

app = typer.Typer(add_completion=False, help=__doc__.split("\n\n")[0], rich_markup_mode=None)
con = Console(width=None if sys.stdout.isatty() else 120)
PAPER = ROOT / "corpus" / "paper_instructions.json"
ROBOT = "husky1"


def plain(msg: str) -> None:
    """A progress line where no live progress bar can be drawn (output to a file or a pipe)."""
    if not con.is_terminal:
        con.print(f"[{time.strftime('%H:%M:%S')}] {msg}")


def agent_cli_available() -> bool:
    return importlib.util.find_spec("robot_agent.cli") is not None


_ROUTE_M: dict[str, float] = {}


def route_length(site) -> float:
    if site.name not in _ROUTE_M:

        xy = np.array([[p.x, p.y] for p in route_trajectory(site)])
        _ROUTE_M[site.name] = float(np.sum(np.hypot(*np.diff(xy, axis=0).T)))
    return _ROUTE_M[site.name]


class Robot:
    """How the robot side was brought up: its frame and where to ground from."""

    def __init__(self, kind: str, map_to_site, start_pose_map: list[float], note: str):
        self.kind, self.map_to_site, self.start_pose_map, self.note = kind, map_to_site, start_pose_map, note
        self.child = None
        self.drive: dict = {}
        self.duration: float | None = None


def start_agent(L: Launcher, ep: str, site, site_name: str, store: Path, rate: float,
                duration: float | None = None) -> Robot:
    """The real agent, ``robot-agent sim``: ready once it serves; it then drives the route."""

    rob = Robot("agent", Pose2D(0.0, 0.0, 0.0), list(site.start.as_tuple()),
                "robot: robot-agent sim (kiss-icp localisation, scene classifier, MCAP observation store)")
    args = ["--rate", str(rate), "--record", str(store)]
    if duration is not None and not store.exists():
        args += ["--duration", str(duration)]
    if store.exists():  # a previous drive's log: re-indexed and served, no new drive
        args += ["--duration", "0"]
        rob.note += f" (observations of the previous drive, {store}; --fresh drives again)"
    rob.duration = 0.0 if store.exists() else duration
    rob.child = L.start("agent", agent_cmd(ep, site_name, *args), ready_timeout=120)
    return rob


def start_replay(L: Launcher, ep: str, log_path: Path, robot: str, site) -> Robot:
    """A recorded log played back as if live (``robot-agent replay``): the stand-in for a real robot.
    The log's map frame is taken to be the site's frame (as ``robot-agent sim --record`` writes it)."""

    rob = Robot("replay", Pose2D(0.0, 0.0, 0.0), list(site.start.as_tuple()), f"robot: robot-agent replay {log_path}")
    rob.child = L.start("agent", [PY, "-m", "robot_agent.cli", "replay", str(log_path), "--connect", ep, "--rate", "0",
                                  "--robot", robot], ready_timeout=120)
    return rob


def wait_for_drive(ep: str, rob: Robot, site, site_name: str, progress: Progress, timeout: float) -> None:
    """Follow the drive on ``robots/<robot>/pose`` until the agent prints ``DRIVE-DONE {summary}``."""

    total = route_length(site) if rob.kind == "agent" else 1.0
    if rob.kind == "agent" and rob.duration is not None:
        total = max(min(total, rob.duration * site.route.speed), 0.01)
    task = progress.add_task(f"robot: simulated drive of {site_name} ({total:.0f} m)", total=total)
    poses: queue.Queue = queue.Queue()
    child = rob.child
    with open_session(ep) as s:
        sub = s.declare_subscriber(robot_key(ROBOT, "pose"), lambda smp: poses.put(smp.payload.to_bytes()))
        try:
            travelled, last = 0.0, None
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline:
                done = [ln for ln in list(child.output)[-20:] if ln.startswith("DRIVE-DONE")]
                if done:
                    try:
                        rob.drive = json.loads(done[-1].split(" ", 1)[1])
                    except (IndexError, ValueError):
                        rob.drive = {}
                    break
                if not child.alive():
                    raise RuntimeError("the agent exited during the drive:\n" + "\n".join(list(child.output)[-20:]))
                try:
                    m = decode(poses.get(timeout=0.5), PoseMsg)
                except queue.Empty:
                    continue
                except DecodeError:
                    continue
                p = np.asarray(m.pose[:2])
                if last is not None:
                    travelled += float(np.hypot(*(p - last)))
                last = p
                progress.update(task, completed=min(travelled, total))
            else:
                raise RuntimeError(f"the drive did not finish within {timeout:.0f} s")
        finally:
            sub.undeclare()
    progress.update(task, completed=total)


def start_recorded(L: Launcher, ep: str, site_name: str, tmp: Path, camera_every: int, progress: Progress) -> Robot:
    """Stand-in robot: the route's frames rendered by the simulator (true labels and poses), served as stored observations."""

    task = progress.add_task(f"robot (stand-in): rendering {site_name}'s route", total=None)
    rec = record(site_name, camera_every, ROBOT)
    OracleDetector({k: [(c, tuple(b)) for c, b in v] for k, v in rec[1].items()}).save(tmp / "oracle.json")
    items = []
    for p in rec[0]:
        m = decode(p, RGBD)
        items.append((obs_key(ROBOT, m.scene, "rgbd", m.seq), p))
    write_store(tmp / "store", items)
    L.start("store", [PY, "-m", "experiments.route", "store", str(tmp / "store"), ROBOT, ep])
    progress.update(task, total=1, completed=1)
    site = load_site(site_path(site_name))
    return Robot("recorded", site.start, [0.0, 0.0, 0.0],
                 f"robot: STAND-IN (robot_agent.cli not available): {len(items)} simulator frames with true "
                 f"scene labels and poses served as stored observations")


def route_labels(session, robot: str) -> list[tuple[float, float, str]]:
    """(x, y, scene) of every stored RGB-D observation (map frame), as the store serves them."""
    import zenoh

    out = []
    for r in session.get(obs_selector(robot, None, "rgbd"), timeout=60, consolidation=zenoh.ConsolidationMode.NONE):
        if r.ok is None:
            continue
        try:
            m = decode(r.ok.payload.to_bytes(), RGBD)
        except DecodeError:
            continue
        out.append((m.seq, m.pose[0], m.pose[1], m.scene))
    return [(x, y, s) for _, x, y, s in sorted(out)]


def true_object(site, target, map_to_site) -> tuple[str | None, float]:
    """The site object a grounded target is (same class, nearest centre) and the distance (m)."""
    if target is None:
        return None, float("nan")
    xy = map_to_site.transform_points(np.asarray(target.center[:2], float)[None, :])[0]
    best, dist = None, float("inf")
    for o in site.objects:
        if o.cls == target.cls:
            d = float(np.hypot(*(np.asarray(o.center[:2]) - xy)))
            if d < dist:
                best, dist = o.id, d
    return best, dist


def expected_targets(site, site_name: str) -> dict[str, str | None]:
    """What the grounding model picks for each paper instruction in the site's *true* world."""

    nlu, world = NLU.load(), true_world(site, site.start)
    out = {}
    for ins in json.loads(PAPER.read_text())[site_name]:
        g = nlu.understand(ins["text"], world)
        out[ins["text"]] = g["command"]["target"]["id"] if g["command"] else None
    return out


def short_classifiers(classifiers: list[str]) -> str:
    det = [c[len("detector("):-1] for c in classifiers if c.startswith("detector(")]
    return ",".join(det) + ("+color" if "color" in classifiers else "")


@app.command()
def main(
    site_name: Annotated[str, typer.Option("--site", help="site to drive (its paper instructions are sent)")] = "site1",
    out: Annotated[Path, typer.Option(help="figures, the results JSON and the processes' log go here")] = Path("out/demo"),
    robot: Annotated[str, typer.Option(help="auto | agent (robot-agent sim) | recorded (stand-in: simulator frames)")] = "auto",
    replay: Annotated[Optional[Path], typer.Option(help="instead of the simulated drive: play this MCAP log back "
                                                   "(robot-agent replay: a recording of --site, map frame = site "
                                                   "frame)")] = None,
    rate: Annotated[float, typer.Option(help="agent: speed-up of the simulated drive over real time (0 = as fast as it can)")] = 0.0,
    detector: Annotated[str, typer.Option(help="perception worker's detector: cnlu (the trained one) | cnlu:<onnx> | "
                                          "oracle (true boxes, stand-in robot only: checks the wiring, not the method)")] = "cnlu",
    camera_every: Annotated[int, typer.Option(help="stand-in robot: an RGB-D frame every n-th 10 Hz step")] = 20,
    processes: Annotated[int, typer.Option(help="frame processes of the perception worker")] = 2,
    execute: Annotated[bool, typer.Option(help="send the first grounded instruction for real and follow the robot to the target")] = True,
    drive_timeout: Annotated[float, typer.Option(help="seconds the simulated drive may take")] = 1800.0,
    duration: Annotated[Optional[float], typer.Option(help="agent: drive only this many simulated seconds of the route "
                                                      "(quick checks; default the whole route)")] = None,
    fresh: Annotated[bool, typer.Option(help="agent: drive again even if --out holds a previous drive's log")] = False,
    real: Annotated[Path | None, typer.Option("--real", help="instead of a site: a real RGB-D sequence (a folder "
                                                 "replay-rgbd reads: TUM lists or associations, 7-Scenes, paired "
                                                 "colour/depth folders, a ScanNet export) through robot-agent "
                                                 "replay-rgbd, or a ROS bag of an "
                                                 "RGB-D camera (rosbag2 folder or ROS 1 .bag) through robot-agent "
                                                 "replay-bag; needs --detector nanodet:PATH or yolo:PATH")] = None,
    poses: Annotated[str, typer.Option(help="--real: camera poses, auto (the dataset's when it has them, else "
                                       "kiss-icp on depth), icp or dataset")] = "auto",
    min_views: Annotated[int, typer.Option(help="--real: a world object must be seen in this many frames (a real "
                                           "detector's objects seen once are mostly false: benchmarks/bench_real.py); "
                                           "1: every detection counts", min=1)] = 2,
    instruction: Annotated[list[str] | None, typer.Option("--instruction", help="--real: an instruction to send "
                                                          "(repeatable; default: the real kitchen's)")] = None,
    scene: Annotated[str | None, typer.Option("--scene", help="--real: the sequence's scene label (default: kitchen "
                                              "for the redkitchen, else the scene classifier)")] = None,
    camera: Annotated[Path | None, CAMERA_FILE] = None,
    intrinsics: Annotated[str | None, INTRINSICS] = None,
    depth_scale: Annotated[float | None, DEPTH_SCALE] = None,
    depth_shift: Annotated[int | None, DEPTH_SHIFT] = None,
    depth_range: Annotated[str | None, DEPTH_RANGE] = None,
    depth_check: Annotated[bool, DEPTH_CHECK] = True,
    intrinsics_check: Annotated[bool, INTRINSICS_CHECK] = True,
    pose_check: Annotated[bool, POSE_CHECK] = True,
    pose_convention: Annotated[str | None, POSE_CONVENTION] = None,
    camera_height: Annotated[float | None, CAMERA_HEIGHT] = None,
    live_view: Annotated[int | None, typer.Option("--live-view", help="also serve a live Foxglove view on this "
                                                     "port (loopback; layout deploy/foxglove/cnlu.json)",
                                                     min=0, max=65535)] = None,
    regions: Annotated[Path | None, typer.Option("--regions", help="--real: the operator's region file (named "
                                                  "polygons in the map frame): each frame's place", dir_okay=False)] = None,
    tiles: Annotated[int, typer.Option("--tiles", help="--real: small objects: the worker also detects the asked "
                                       "classes on NxN tiles of every frame it perceives (0: off)", min=0, max=4)] = 0,
    real_room: Annotated[bool, typer.Option("--real-room/--no-real-room", help="--real: the worker takes its model's "
                                            "real-room preset (deploy/real/<model>.json) when there is one")] = True,
    thorough: Annotated[bool, typer.Option("--thorough", help="--real: the model's thorough real-room preset "
                                           "(deploy/real/<model>.thorough.json: the mirrored image and 2x2 tiles "
                                           "as more looks; more recall, about 3-5x B's perception cost)")] = False,
) -> None:
    """Router, robot, perception worker and NLU service; the paper's six instructions; figures; clean shutdown."""
    if real is not None:
        cam = RealCamera(camera, intrinsics, depth_scale, depth_shift, depth_range, depth_check, intrinsics_check,
                         camera_height, pose_check, pose_convention)
        return run_real(real, detector, out if out != Path("out/demo") else Path("out/demo_real"), poses, processes,
                        min_views, instructions=tuple(instruction or ()) or REAL_INSTRUCTIONS, scene=scene, camera=cam,
                        real_room=real_room, regions=regions, tiles=tiles, thorough=thorough)

    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    t_start = time.monotonic()
    site = load_site(site_path(site_name))
    route_length(site)  # imports the simulator (open3d) before any process is started
    instructions = json.loads(PAPER.read_text())[site_name]
    out.mkdir(parents=True, exist_ok=True)
    if robot == "auto":
        robot = "agent" if agent_cli_available() else "recorded"
    if replay is not None:
        if not replay.exists():
            raise typer.BadParameter(f"no such log: {replay}", param_hint="--replay")
        robot = "replay"
    tmp = Path(tempfile.mkdtemp(prefix="cnlu-demo-"))
    ep = f"tcp/127.0.0.1:{free_port()}"
    log = open(out / "demo.log", "w")
    rows: list[dict] = []
    con.rule(f"compact-nlu demo: {site_name}, {len(instructions)} instructions, router {ep}")
    with Launcher(log=log).handle_signals() as L:
        try:
            progress = Progress(SpinnerColumn(), TextColumn("{task.description}"), BarColumn(), TimeElapsedColumn(),
                                console=con, transient=False)
            with progress:
                t = progress.add_task("router", total=1)
                L.start("router", router_cmd(ep))
                progress.update(t, completed=1)
                plain(f"router listening on {ep}")
                if live_view is not None:  # before the robot, so that the whole drive can be watched
                    viewer = L.start("viewer", [PY, "-m", "robot_agent.recording.live_view", "--connect", ep,
                                                "--robot", ROBOT, "--port", str(live_view)], ready_timeout=60)
                    plain(next((line.split(" on ", 1)[1] for line in viewer.output if line.startswith("READY")),
                               f"live view on port {live_view}") + ": open it in Foxglove with deploy/foxglove/cnlu.json")
                log_path = (out / f"drive_{site_name}.mcap").resolve()
                digest = hashlib.blake2b(site_path(site_name).read_bytes(), digest_size=8).hexdigest()
                done_marker = log_path.with_suffix(".done")
                try:
                    kept = json.loads(done_marker.read_text())
                    reuse = not fresh and kept.get("duration") == duration and kept.get("site_digest") == digest
                except (OSError, ValueError):
                    reuse = False
                if not reuse:  # only a finished drive of the same length is reused
                    for p in [log_path, done_marker, *log_path.parent.glob(f"{log_path.stem}-*{log_path.suffix}")]:
                        p.unlink(missing_ok=True)
                if robot == "agent":
                    rob = start_agent(L, ep, site, site_name, log_path, rate, duration)
                elif robot == "replay":
                    rob = start_replay(L, ep, replay.resolve(), ROBOT, site)
                else:
                    rob = start_recorded(L, ep, site_name, tmp, camera_every, progress)
                if detector == "oracle":  # ground-truth boxes: pipeline checks only, never reported figures
                    if robot != "recorded":
                        raise typer.BadParameter("--detector oracle needs --robot recorded")
                    detector = f"oracle:{tmp / 'oracle.json'}"
                t = progress.add_task(f"perception worker ({detector.split(':')[0]} detector) and NLU service", total=2)
                L.start("worker", worker_cmd(ep, "w1", detector, processes), ready_timeout=180)
                progress.advance(t)
                L.start("nlu", nlu_cmd(ep, "nlu1"), ready_timeout=180)
                progress.advance(t)
                plain(f"perception worker w1 ({detector.split(':')[0]}) and NLU service nlu1 serving; "
                      f"robot {rob.kind} started")
                if robot in ("agent", "replay"):
                    wait_for_drive(ep, rob, site, site_name, progress, drive_timeout)
                    if robot == "agent" and reuse:
                        rob.drive = {**json.loads(done_marker.read_text()), "reused": True}
                    elif robot == "agent" and not rob.drive.get("error"):
                        done_marker.write_text(json.dumps({"duration": duration, "site_digest": digest, **rob.drive}))
            con.print(rob.note)
            if rob.drive:
                d = rob.drive
                con.print(f"drive{' (kept from an earlier run)' if d.get('reused') else ''}: {d.get('steps')} steps, stored {d.get('stored')}, {d.get('total_stored')} observations "
                          f"in the store, {d.get('seconds', 0):.0f} s ({d.get('x_real_time', '?')}× real time), "
                          f"localisation ATE {d.get('ate_m', float('nan')):.3f} m")
            plain("sending the instructions")
            expected = expected_targets(site, site_name)
            worlds: queue.Queue = queue.Queue()
            with open_session(ep) as s:
                sub = s.declare_subscriber(nlu_world_key("nlu1", ROBOT),
                                           lambda smp: worlds.put((smp.attachment.to_bytes().decode() if smp.attachment else "",
                                                                   smp.payload.to_bytes())))
                first_worlds: dict[str, WorldModel] = {}
                with Progress(SpinnerColumn(), TextColumn("{task.description}"), BarColumn(), TimeElapsedColumn(),
                              console=con) as prog:
                    t = prog.add_task("instructions through the NLU service (B, then OF+AP)", total=2 * len(instructions))
                    for ins in instructions:
                        row = {"instruction": ins["text"]}
                        for mode in (Mode.B, Mode.OF_AP):
                            t0 = time.perf_counter()
                            r = send_instruction(s, ins["text"], ROBOT, mode, timeout=300, dry_run=True,
                                                 robot_pose=rob.start_pose_map)
                            wall = time.perf_counter() - t0
                            tid, dist = true_object(site, r.command.target if r.command else None, rob.map_to_site)
                            row[mode] = {"ok": r.ok, "scenes": r.scenes, "classifiers": r.classifiers,
                                         "target": r.command.target.model_dump() if r.command else None,
                                         "no_match": r.no_match, "true_object": tid, "true_distance_m": round(dist, 3),
                                         "perception_s": r.timings["perception"], "total_s": r.timings["total"],
                                         "end_to_end_s": wall, "objects": r.world_model_size, "frames": r.frames,
                                         "bytes_fetched": r.bytes_fetched}
                            try:
                                while True:
                                    att, payload = worlds.get(timeout=3.0)
                                    if att.split("|", 2)[-1] == ins["text"] and att.startswith(mode + "|"):
                                        break
                                if ins is instructions[0]:
                                    first_worlds[mode] = WorldModel.from_msg(decode(payload, WorldModelMsg))
                            except queue.Empty:
                                pass
                            prog.advance(t)
                        row["expected"] = expected[ins["text"]]
                        row["same_command_as_b"] = (row[Mode.B]["true_object"] == row[Mode.OF_AP]["true_object"])
                        rows.append(row)
                sub.undeclare()
                print_results(rows, site_name)

                first_ok = next((r["instruction"] for r in rows if r[Mode.OF_AP]["ok"]), None)
                if execute and first_ok:
                    execute_one(s, first_ok, rob, site, StatusWatch, send_instruction, InstructError)

                with con.status("figures"):
                    figs = write_figures(s, site_name, rows, first_worlds, rob, out)
            figs += contact_sheet(site_name, out, L)
        except KeyboardInterrupt:
            con.print("[yellow]interrupted: stopping every process[/yellow]")
            raise typer.Exit(130)
        finally:
            with con.status("stopping every process"):
                L.stop_all()
            log.close()
    (out / "results.json").write_text(json.dumps({"site": site_name, "robot": robot, "rows": rows}, indent=1))
    for f in figs:
        con.print(f"figure: {f}")
    con.print(f"results: {out / 'results.json'}; processes' log: {out / 'demo.log'}")
    con.print(f"demo done in {time.monotonic() - t_start:.0f} s; every process stopped")


def print_results(rows: list[dict], site_name: str) -> None:
    t = Table(title=f"{site_name}: the paper's instructions, B vs OF+AP (grounded from the start pose)")
    for c, kw in (("instruction", {"ratio": 3}), ("z* / P*", {}), ("grounded to (OF+AP)", {"ratio": 2}),
                  ("B s (obj)", {"justify": "right"}), ("OF+AP s (obj)", {"justify": "right"}),
                  ("OF+AP/B", {"justify": "right"}), ("=B", {})):
        t.add_column(c, overflow="fold", **kw)
    for r in rows:
        b, c = r[Mode.B], r[Mode.OF_AP]
        tg = c["target"]
        if tg:
            ok = "✓" if c["true_object"] == r["expected"] else f"✗ true: {r['expected']}"
            what = f"{(tg['color'] or '') + ' ' if tg['color'] else ''}{tg['cls']}, {tg['scene']} = {c['true_object']} {ok}"
        else:
            what = f"no match{' ✓' if r['expected'] is None else ' ✗ true: ' + str(r['expected'])}"
        t.add_row(r["instruction"], f"{','.join(c['scenes']) or '-'} / {short_classifiers(c['classifiers'])}", what,
                  f"{b['perception_s']:.2f} ({b['objects']})", f"{c['perception_s']:.2f} ({c['objects']})",
                  f"{c['perception_s'] / b['perception_s']:.3f}" if b["perception_s"] else "-",
                  "yes" if r["same_command_as_b"] else "NO")
    con.print(t)
    ratios = [r[Mode.OF_AP]["perception_s"] / r[Mode.B]["perception_s"] for r in rows if r[Mode.B]["perception_s"]]
    if ratios:
        right = sum(r[Mode.OF_AP]["true_object"] == r["expected"] for r in rows)
        con.print(f"OF+AP/B perception runtime: median {statistics.median(ratios):.3f} "
                  f"(range {min(ratios):.3f}–{max(ratios):.3f}); same object as B on "
                  f"{sum(r['same_command_as_b'] for r in rows)}/{len(rows)}; the true object on {right}/{len(rows)}; "
                  f"end-to-end instruction→command (OF+AP) median "
                  f"{statistics.median(r[Mode.OF_AP]['end_to_end_s'] for r in rows):.2f} s")
    fetched = [(r[Mode.B]["bytes_fetched"], r[Mode.OF_AP]["bytes_fetched"]) for r in rows if r[Mode.B]["bytes_fetched"]]
    if fetched:
        con.print(f"fetched from the robot per instruction: B {statistics.median(b for b, _ in fetched) / 1e6:.1f} MB, "
                  f"OF+AP median {statistics.median(o for _, o in fetched) / 1e6:.1f} MB "
                  f"({statistics.median(o / b for b, o in fetched):.1%} of B's; z* only, depth images only where "
                  f"an asked-for object was detected)")


def execute_one(s, text: str, rob: Robot, site, StatusWatch, send_instruction, InstructError) -> None:
    """The first instruction for real: the command goes to the robot; follow its status (bounded)."""
    con.print(f"sending “{text}” for real (OF+AP) to {ROBOT}")
    with StatusWatch(s, ROBOT) as watch:
        r = send_instruction(s, text, ROBOT, Mode.OF_AP, timeout=60, robot_pose=rob.start_pose_map)
        tg = r.command.target
        con.print(f"  command {r.command.id}: navigate to {tg.id} ({tg.color + ' ' if tg.color else ''}{tg.cls}, {tg.scene}) at "
                  f"({tg.center[0]:.2f}, {tg.center[1]:.2f}) in {r.timings['total'] * 1e3:.0f} ms")
        if rob.kind == "recorded":
            con.print("  (the stand-in robot has no command executor: not followed)")
            return
        last = None
        try:
            for st in watch.follow(r.command.id, timeout=120):
                if st.state != last:
                    con.print(f"  robot: {st.state} {st.message}".rstrip())
                    last = st.state
                if st.state in ("arrived", "failed", "cancelled"):
                    con.print(f"  robot at ({st.pose[0]:.2f}, {st.pose[1]:.2f}), progress {st.progress:.0%}")
        except InstructError as e:
            con.print(f"  [yellow]{e}[/yellow]")


def write_figures(s, site_name: str, rows: list[dict], worlds: dict, rob: Robot, out: Path) -> list[Path]:
    figs = []
    if Mode.B in worlds and Mode.OF_AP in worlds:
        route = route_labels(s, ROBOT)
        tg = rows[0][Mode.OF_AP]["target"]
        figs.append(world_figure(site_name, worlds[Mode.B], worlds[Mode.OF_AP], rows[0]["instruction"], route, out,
                                 map_to_site=rob.map_to_site, target=tg["center"] if tg else None))
    report = {"rows": [{"site": site_name, "instruction": r["instruction"],
                        "runtime": {Mode.B.table_name: r[Mode.B]["perception_s"],
                                    Mode.OF_AP.table_name: r[Mode.OF_AP]["perception_s"]}} for r in rows]}
    figs.append(table_bar_chart(report, out, modes=(Mode.B.table_name, Mode.OF_AP.table_name),
                                name=f"runtime_{site_name}.png"))
    return figs


def contact_sheet(site_name: str, out: Path, L: Launcher) -> list[Path]:
    """The simulator's contact sheet of the drive (another part provides it), when it is installed."""
    if importlib.util.find_spec("experiments.contact_sheet") is None:
        con.print("contact sheet: experiments.contact_sheet is not installed; skipped")
        return []
    path = out / f"contact_sheet_{site_name}.png"
    try:
        p = subprocess.run([PY, "-m", "experiments.contact_sheet", "--site", site_name, "--out", str(path)],
                           cwd=ROOT, capture_output=True, text=True, timeout=180)
    except subprocess.TimeoutExpired:
        con.print("[yellow]contact sheet: timed out after 180 s; skipped[/yellow]")
        return []
    if p.returncode != 0 or not path.exists():
        con.print(f"[yellow]contact sheet failed ({p.returncode}): {(p.stderr or p.stdout).strip()[-300:]}[/yellow]")
        return []
    return [path]


# -- real frames (--real DIR) ----------------------------------------------------------------

REAL_INSTRUCTIONS = ("go to the nearest cup in the kitchen", "go to the chair closest to the sink",
                     "go to the farthest chair in the kitchen", "go to the nearest monitor in the kitchen",
                     "go to the nearest cone in the kitchen",  # cone: a class COCO lacks
                     "go to the farthest cup in the kitchen", "go to the chair", "go to the monitor",
                     "go to the sink", "go to the keyboard", "go to the cup closest to the keyboard",
                     "go to the laptop")  # laptop: none in this kitchen
REAL_ROOM = Path(__file__).resolve().parent / "real"  # per COCO model file: bench_real_world.py --write-presets
REAL_OBJECTS = ROOT / "tests" / "data" / "redkitchen_objects.json"  # hand-made list of 7-Scenes redkitchen


@dataclass(frozen=True)
class RealCamera:
    """The camera options of ``--real``, passed on to ``robot-agent replay-rgbd`` as given."""

    file: Path | None = None
    intrinsics: str | None = None
    depth_scale: float | None = None
    depth_shift: int | None = None
    depth_range: str | None = None
    depth_check: bool = True
    intrinsics_check: bool = True
    camera_height: float | None = None
    pose_check: bool = True
    pose_convention: str | None = None

    def args(self) -> list[str]:
        pairs = [("--camera", self.file and str(self.file.resolve())), ("--intrinsics", self.intrinsics),
                 ("--depth-scale", self.depth_scale), ("--depth-shift", self.depth_shift),
                 ("--depth-range", self.depth_range), ("--camera-height", self.camera_height),
                 ("--pose-convention", self.pose_convention)]
        return [x for k, v in pairs if v is not None for x in (k, str(v))] + self.checks()

    def checks(self) -> list[str]:
        """The checks turned off, as the replay's flags."""
        return ([] if self.depth_check else ["--no-depth-check"]) + \
            ([] if self.intrinsics_check else ["--no-intrinsics-check"]) + \
            ([] if self.pose_check else ["--no-pose-check"])


def real_robot(real: Path, poses: str, camera: RealCamera) -> tuple[str, list[str], str, dict]:
    """The robot-agent command for ``--real`` (``replay-rgbd`` for a sequence folder, ``replay-bag`` for a
    ROS bag), its first arguments, the poses it uses and the camera model, after checking the input and its camera
    (camera model, depth plausibility) here: a wrong input stops before any process starts."""
    options = camera_options(camera.intrinsics, camera.depth_scale, camera.depth_shift, camera.depth_range)
    if is_bag(real):
        if camera.pose_convention is not None:
            raise typer.BadParameter("a ROS bag's poses are its TF: --pose-convention applies to a sequence folder's "
                                     "pose files", param_hint="--real")
        if camera.file is not None or camera.depth_shift is not None:
            raise typer.BadParameter("a ROS bag's camera is its CameraInfo: --camera and --depth-shift do not apply "
                                     "(--intrinsics, --depth-scale, --depth-range do)", param_hint="--real")
        seq = BagSequence(real, options=options)
        try:
            has_tf = any(r.pose is not None for r in seq.frames)
            bag_poses = {"auto": "tf" if has_tf else "icp", "dataset": "tf"}.get(poses, poses)
            RGBDReplaySource(seq, poses="dataset" if bag_poses == "tf" else "icp", max_frames=1,
                             check=camera.depth_check)
            plain(seq.describe())
        finally:
            seq.close()
        # (--camera and --depth-shift are refused above; replay-bag has no intrinsics or pose check to turn off)
        args = [a for a in camera.args() if a not in ("--no-intrinsics-check", "--no-pose-check")]
        return ("replay-bag", [str(real.resolve()), "--camera-only", "--poses", bag_poses, *args], bag_poses,
                seq.camera.model_dump())
    if not real.is_dir():
        raise typer.BadParameter(f"no such directory or ROS bag: {real}", param_hint="--real")
    src = RGBDReplaySource(real, poses=poses, camera_file=camera.file, max_frames=1, camera=options,
                           check=camera.depth_check, intrinsics_check=camera.intrinsics_check,
                           pose_check=camera.pose_check, pose_convention=camera.pose_convention)
    plain(src.seq.camera.describe())
    for _, line in src.warnings:  # the intrinsics or the poses unverified: said here too, before anything starts
        plain(f"warning: {line}")
    return "replay-rgbd", [str(real.resolve()), "--poses", poses, *camera.args()], poses, src.seq.camera.model_dump()


def outcome(r) -> dict:
    """An instruction's result as a command (class, centre) or a refusal (code and sentence)."""
    if r.command is not None and r.command.target is not None:
        t = r.command.target
        return {"command": {"class": t.cls, "centre": [round(float(v), 3) for v in t.center]}}
    code = getattr(r, "reason", None) or getattr(r, "code", None) or "no_match"
    return {"refusal": {"code": str(code), "sentence": r.no_match or "no command"}}


def listed_object(objects: list[dict], target: dict | None) -> tuple[str | None, float]:
    """The listed object of the target's class nearest to it (horizontal distance), if any."""
    if not target or not objects:
        return None, float("nan")
    same = [(float(np.hypot(o["center"][0] - target["center"][0], o["center"][1] - target["center"][1])), o["id"])
            for o in objects if o["cls"] == target["cls"]]
    if not same:
        return None, float("nan")
    d, oid = min(same)
    return oid, d


def real_figure(worlds: dict, objects: list[dict], instruction: str, out: Path) -> Path:
    """Top-down panels (B and OF+AP world models over the object list) of the first real instruction."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colors = {"cup": "tab:red", "chair": "tab:brown", "monitor": "tab:blue", "keyboard": "tab:purple", "sink": "tab:cyan"}
    fig, axes = plt.subplots(1, 2, figsize=(11, 5), dpi=110)
    for ax, mode in zip(axes, (Mode.B, Mode.OF_AP)):
        for o in objects:
            ax.scatter([o["center"][0]], [o["center"][1]], s=140, facecolor="none", edgecolor="grey", lw=1.5)
        wm = worlds.get(mode)
        for o in (wm.objects if wm is not None else []):
            ax.scatter([o.center[0]], [o.center[1]], s=45, color=colors.get(o.cls, "k"), edgecolor="k", zorder=3)
            ax.annotate(o.cls, (o.center[0], o.center[1]), fontsize=7, xytext=(3, 3), textcoords="offset points")
        n = len(wm.objects) if wm is not None else 0
        ax.set_title(f"{mode.table_name if hasattr(mode, 'table_name') else mode}: {n} objects "
                     f"(grey rings: the hand-made object list)", fontsize=8)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m, levelled)")
    fig.suptitle(f"real kitchen: “{instruction}”", fontsize=9)
    fig.tight_layout()
    path = out / "real_topdown.png"
    fig.savefig(path)
    plt.close(fig)
    return path


def worker_config(model: Path, min_views: int, real_room: bool, thorough: bool = False) -> PipelineConfig:
    """The worker's config on real frames: the model's real-room preset (``deploy/real/<model>.json``:
    size, height and thickness priors, one place one object, thresholds and views per class calibrated
    on the redkitchen's labelled frames 0-450) when there is one and ``real_room``, else objects seen in
    ``min_views`` frames. ``thorough``: the model's thorough preset (``<model>.thorough.json``: the
    detector also looks at the mirrored image and at 2x2 tiles, calibrated so; more recall for about
    3-5x B's perception cost)."""
    preset = REAL_ROOM / f"{model.stem}{'.thorough' if thorough else ''}.json"
    if thorough and real_room and not preset.exists():
        raise typer.BadParameter(f"no thorough real-room preset for {model.name} (deploy/real/ has "
                                 f"{', '.join(sorted(p.name for p in REAL_ROOM.glob('*.json')))})", param_hint="--thorough")
    if real_room and preset.exists():
        return PipelineConfig.model_validate_json(preset.read_text())
    return PipelineConfig(fusion=FusionConfig(min_observations=min_views))


def run_real(real: Path, detector: str, out: Path, poses: str, processes: int, min_views: int = 2,
             instructions: tuple[str, ...] = REAL_INSTRUCTIONS, scene: str | None = None,
             camera: RealCamera = RealCamera(), real_room: bool = True, regions: Path | None = None,
             tiles: int = 0, thorough: bool = False) -> None:
    """Router, ``robot-agent replay-rgbd`` on the real sequence, a worker with the real detector (its
    world objects seen in ``min_views`` frames or more), the NLU service; the instructions under B and
    OF+AP; a top-down figure; clean shutdown. The sequence and its camera are checked here first
    (camera model, depth plausibility): a wrong input stops before any process starts."""
    t_start = time.monotonic()
    try:
        command, first_args, poses, camera_model = real_robot(real, poses, camera)
    except (SequenceError, CameraModelError) as e:
        con.print(f"[red]error:[/red] {e}")
        raise typer.Exit(2) from None
    if regions is not None and command == "replay-bag":
        raise typer.BadParameter("--regions applies to a sequence folder (replay-rgbd), not to a ROS bag",
                                 param_hint="--regions")
    scene = scene or ("kitchen" if "redkitchen" in real.name and regions is None else None)
    kind = detector.split(":")[0]
    if kind not in ("nanodet", "yolo") or ":" not in detector:
        raise typer.BadParameter("with --real the detector is a real-image one: nanodet:PATH or yolo:PATH "
                                 "(the cnlu detector is trained on simulator renders)", param_hint="--detector")
    if not Path(detector.split(":", 1)[1]).exists():
        raise typer.BadParameter(f"no such model file: {detector.split(':', 1)[1]}", param_hint="--detector")
    cfg = worker_config(Path(detector.split(":", 1)[1]), min_views, real_room, thorough)
    cfg = cfg.model_copy(update={"tiles": tiles}) if tiles else cfg
    out.mkdir(parents=True, exist_ok=True)
    objects = json.loads(REAL_OBJECTS.read_text())["objects"] if "redkitchen" in real.name else []
    ep = f"tcp/127.0.0.1:{free_port()}"
    rows: list[dict] = []
    figs: list[Path] = []
    con.rule(f"compact-nlu demo on real frames: {real.name}, detector {kind}, router {ep}")
    with open(out / "demo.log", "w") as log, Launcher(log=log).handle_signals() as L:
        try:
            L.start("router", router_cmd(ep))
            plain(f"router listening on {ep}")
            rec = (out / f"real_{real.name}.mcap").resolve()
            rec.unlink(missing_ok=True)
            agent = L.start("robot", [PY, "-m", "robot_agent.cli", command, *first_args,
                                      *(["--scene", scene] if scene else []),
                                      *(["--regions", str(regions.resolve())] if regions else []), "--rate", "0",
                                      "--record", str(rec), "--robot", ROBOT, "--detector", detector, "--connect", ep],
                            ready_timeout=120)
            wcfg = out / "worker_config.json"
            wcfg.write_text(cfg.model_dump_json(indent=1))
            L.start("worker", worker_cmd(ep, "w1", detector, processes, None, "--config", str(wcfg)), ready_timeout=180)
            L.start("nlu", nlu_cmd(ep, "nlu1"), ready_timeout=180)
            how = (f"the {'thorough ' if thorough else ''}real-room preset" if cfg.fusion.class_size
                   else f"objects seen in ≥ {min_views} frames")
            plain(f"robot ({command}, poses {poses}), perception worker w1 ({kind}, {how}) and NLU service nlu1 serving")
            with con.status("the sequence through the robot (poses, store, live topics)"):
                deadline = time.monotonic() + 900
                while time.monotonic() < deadline and agent.alive() and \
                        not any(x.startswith("DRIVE-DONE") for x in list(agent.output)):
                    time.sleep(0.2)
            done = next((x for x in list(agent.output) if x.startswith("DRIVE-DONE")), None)
            if done is None:
                raise RuntimeError("the RGB-D replay did not finish: " + " | ".join(list(agent.output)[-5:]))
            drive = json.loads(done.split(" ", 1)[1])
            con.print(f"replay: {drive.get('steps')} frames, stored {drive.get('stored')}, {drive.get('seconds', 0):.0f} s"
                      + (f", depth-odometry error vs the dataset {drive['ate_m']:.3f} m" if "ate_m" in drive else ""))
            worlds_q: queue.Queue = queue.Queue()
            worlds: dict = {}
            with open_session(ep) as s:
                sub = s.declare_subscriber(nlu_world_key("nlu1", ROBOT), lambda smp: worlds_q.put(
                    (smp.attachment.to_bytes().decode() if smp.attachment else "", smp.payload.to_bytes())))
                for text in instructions:
                    row: dict = {"instruction": text}
                    for mode in (Mode.B, Mode.OF_AP):
                        t0 = time.perf_counter()
                        try:
                            r = send_instruction(s, text, ROBOT, mode, timeout=300, dry_run=True)
                        except InstructError as e:
                            row[mode] = {"ok": False, "error": f"{e.code}: {e}",
                                         "refusal": {"code": str(e.code), "sentence": str(e)}}
                            continue
                        tg = r.command.target.model_dump() if r.command and r.command.target else None
                        oid, dist = listed_object(objects, tg)
                        row[mode] = {"ok": r.ok, "scenes": r.scenes, "classifiers": r.classifiers, "target": tg,
                                     "no_match": r.no_match, "listed_object": oid, "listed_distance_m": round(dist, 3),
                                     "perception_s": r.timings.get("perception"), "end_to_end_s": time.perf_counter() - t0,
                                     "objects": r.world_model_size, "frames": r.frames, "bytes_fetched": r.bytes_fetched,
                                     "missing_classes": r.missing_classes, "warnings": r.warnings, **outcome(r)}
                        try:
                            while True:
                                att, payload = worlds_q.get(timeout=3.0)
                                if att.split("|", 2)[-1] == text and att.startswith(mode + "|"):
                                    break
                            if text == instructions[0]:
                                worlds[mode] = WorldModel.from_msg(decode(payload, WorldModelMsg))
                        except queue.Empty:
                            pass
                    rows.append(row)
                sub.undeclare()
            table = Table(title=f"{real.name}: instructions, B vs OF+AP ({kind} detector)")
            for col in ("instruction", "P*", "grounded to (OF+AP)", "B s (obj)", "OF+AP s (obj)", "=B"):
                table.add_column(col)
            for row in rows:
                b, c = row.get(Mode.B, {}), row.get(Mode.OF_AP, {})

                def cell(m):
                    return f"{m['end_to_end_s']:.2f} ({m['objects']})" if m.get("ok") is not None and "end_to_end_s" in m else m.get("error", "-")
                tg, tb = c.get("target"), b.get("target")
                where = (f"{tg['cls']} at ({tg['center'][0]:.2f}, {tg['center'][1]:.2f})"
                         + (f" = {c['listed_object']} ({c['listed_distance_m']:.2f} m)" if c.get("listed_object") else "")
                         if tg else ("no match" if c.get("no_match") else c.get("error", "-")))
                if c.get("warnings"):  # the worker's reply: P* asks for a class its detector never reports
                    where += f" ({'; '.join(c['warnings'])})"
                    row["note"] = "; ".join(c["warnings"])
                # the same object: ids are per world model, so compare where the two targets are
                same = (tg is None and tb is None) or (tg is not None and tb is not None and tg["cls"] == tb["cls"]
                                                       and float(np.hypot(tg["center"][0] - tb["center"][0],
                                                                          tg["center"][1] - tb["center"][1])) < 0.3)
                row["same_command_as_b"] = same
                table.add_row(row["instruction"], short_classifiers(c.get("classifiers", [])), where, cell(b), cell(c),
                              "yes" if same else "no")
            con.print(table)
            if worlds:
                figs.append(real_figure(worlds, objects, instructions[0], out))
        except KeyboardInterrupt:
            con.print("[yellow]interrupted: stopping every process[/yellow]")
            raise typer.Exit(130)
        finally:
            with con.status("stopping every process"):
                L.stop_all()
    (out / "results.json").write_text(json.dumps({"real": str(real), "detector": detector, "poses": poses,
                                                  "real_room": real_room, "thorough": thorough, "tiles": tiles,
                                                  "camera": camera_model, "scene": scene,
                                                  "min_views": min_views, "rows": rows}, indent=1, default=str))
    for f in figs:
        con.print(f"figure: {f}")
    con.print(f"results: {out / 'results.json'}; processes' log: {out / 'demo.log'}")
    con.print(f"demo done in {time.monotonic() - t_start:.0f} s; every process stopped")


if __name__ == "__main__":
    app()
