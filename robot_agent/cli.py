"""``robot-agent``: the robot side of compact-nlu.

Sources: ``sim`` (a site's route in the simulator), ``replay`` (a recorded MCAP log),
``replay-rgbd`` (a real RGB-D sequence: TUM, TUM associations, 7-Scenes or paired rgb/ + depth/ folders), ``realsense`` (an Intel D435). With ``--connect ENDPOINT`` the agent joins a Zenoh router:
it serves its observation store on ``robots/<robot>/obs/**``, streams ``live/<scene>/<sensor>``
to whoever subscribes, publishes pose and scene, holds the liveliness token and executes
``cmd``; it prints a line starting with ``READY`` once all of that is declared. Without
``--connect`` it runs on its own (no router needed) and prints a summary.

Offline tools: ``localize`` (CARMEN log → TUM poses), ``map`` (CARMEN log → map image),
``info`` (what an MCAP log holds), ``serve-store`` (serve a log read-only), ``get`` (fetch
observations by key expression).
"""
from __future__ import annotations

import json
import logging
import math
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Annotated, Optional

import typer

from detectors.cnlu import DEFAULT_MODEL as DETECTOR_MODEL
from robot_agent.agent import ClassifierLabeller, TruthLabeller
from robot_agent.localization.carmen import CarmenError, LaserFov, read_scans
from robot_agent.localization.offline import localize_scans, odometry_result, render_map, tum_lines
from robot_agent.recording.store import ObservationStore, StoreError
from robot_agent.runtime import RobotRuntime, RuntimeSettings
from robot_agent.scene_classifier import DEFAULT_MODEL
from robot_agent.service import FetchError, RobotService, fetch
from robot_agent.sources import RealSenseSource, ReplaySource, SourceError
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
from shared.camera_model import CameraModelError, camera_options, load_camera_file
from shared.keyspace import KeyError_, check_chunk, parse_obs_key
from shared.regions import RegionError, RegionMap
from shared.site import site_path
from shared.tls_cli import session_exit, tls_options
from shared.zenoh_config import DEFAULT_ENDPOINT, ZenohConfigError, open_session

app = typer.Typer(add_completion=False, no_args_is_help=True, help=__doc__, rich_markup_mode=None)

CONNECT = typer.Option("--connect", "-e", help=f"Zenoh router endpoint, e.g. {DEFAULT_ENDPOINT} (default: standalone, no Zenoh)")
ROBOT = typer.Option("--robot", "-r", help="robot name: the <robot> chunk of its keys")
RATE = typer.Option("--rate", help="speed-up over real time (2 = twice as fast; 0 = as fast as possible)")
VERBOSE = typer.Option("--verbose", "-v", help="debug logging")
LASER_FOV = typer.Option("--laser-fov", help="the front laser's field of view in degrees, centred on its heading "
                         "(FLASER lines do not carry it; default: the log's PARAM laser_front_laser_fov, else 180° for "
                         "CARMEN's 180/181/360/361-beam scans, else refused)")
LIVE_VIEW = typer.Option("--live-view", help="also serve a live Foxglove view (WebSocket, loopback) on this port "
                         "(0: a free one); needs --connect. Off by default", min=0, max=65535)
CACHE = typer.Option("--cache-mb", help="memory for encoded payloads of recently served observations (0 = off)", min=0)

def _scene_model() -> Path:
    return Path(DEFAULT_MODEL)


def _fail(msg: str, code: int = 2) -> None:
    typer.echo(f"robot-agent: error: {msg}", err=True)
    raise typer.Exit(code)


def _logging(verbose: bool) -> None:
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s", stream=sys.stderr)


def _stop_event() -> threading.Event:
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    return stop


def _open_store(path: Path, robot: str | None, read_only: bool = False):
    """The log, its killed segments given a summary first (also when opened read-only: info, serve-store)."""
    try:
        store = ObservationStore(path, robot, read_only=read_only, repair=True)
    except StoreError as e:
        _fail(str(e))
    for p in store.problems:
        typer.echo(f"robot-agent: warning: {p}", err=True)
    if robot is not None:
        others = sorted({e.robot for e in store.entries} - {robot})
        if others:
            store.close()
            _fail(f"log {path} holds observations of robot(s) {', '.join(others)}, not of {robot!r}: "
                  f"record {robot!r} to another file or pass --robot {others[0]}")
    if len(store):
        typer.echo(f"robot-agent: {path}: re-indexed {len(store)} stored observations "
                   f"in {len(store.segments)} segment(s)", err=True)
    return store


def _labeller(truth: bool, labels: list[str], source_has_truth: bool):
    if truth:
        if not source_has_truth:
            _fail("--truth-labels needs the simulator (ground truth); this source has none")
        return TruthLabeller(), "truth"
    missing = [str(p) for p in (DETECTOR_MODEL, _scene_model()) if not Path(p).exists()]
    if missing:
        if source_has_truth:
            typer.echo(f"robot-agent: warning: scene classifier unavailable (missing {', '.join(missing)}); "
                       f"labelling with the simulator's ground truth", err=True)
            return TruthLabeller(), "truth"
        typer.echo(f"robot-agent: warning: scene classifier unavailable (missing {', '.join(missing)}); "
                   f"observations are stored as 'unknown'", err=True)
        return None, "none"
    try:
        return ClassifierLabeller(labels=labels or None), "classifier"
    except Exception as e:
        _fail(f"cannot load the scene classifier: {e}")


class _NoLabels:
    needs_images = False

    def label(self, frame, image):
        return None


def _start_live_view(port: int | None, connect: str | None, robot: str):
    """The live Foxglove view (``robot_agent.recording.live_view``) on its own session, or None when off."""
    if port is None:
        return None
    if connect is None:
        _fail("--live-view needs --connect: the view shows what the robot publishes on Zenoh")
    from robot_agent.recording.live_view import LiveView

    try:
        session = open_session(connect)
    except ZenohConfigError as e:
        _fail(str(e), session_exit(e))
    try:
        view = LiveView(session, robot, port=port)
    except RuntimeError as e:
        session.close()
        _fail(f"cannot serve the live view on port {port}: {e}")
    typer.echo(f"robot-agent: live Foxglove view on ws://127.0.0.1:{view.port}", err=True)
    return session, view


def _stop_live_view(live) -> None:
    if live is not None:
        live[1].close()
        live[0].close()


def _run_robot(source, store, labeller, **settings) -> dict:
    """Run the robot over ``source`` with :class:`robot_agent.runtime.RobotRuntime` (``settings``:
    the fields of its RuntimeSettings); a router that cannot be reached is a usage error."""

    cfg = RuntimeSettings(scenes=getattr(source, "labels", None) or None, **settings)
    try:
        runtime = RobotRuntime(cfg, source, store, labeller).stop_on_signals()
        with _DriveProgress(runtime, _steps(source)):
            return runtime.run()
    except ZenohConfigError as e:
        _fail(str(e), session_exit(e))


def _steps(source) -> int | None:
    try:
        return len(source) or None
    except TypeError:
        return None


class _DriveProgress:
    """The drive's progress on stderr, from the agent's step count: rich on a terminal, a line per
    10 % otherwise (sim and replay alike)."""

    def __init__(self, runtime, total: int | None):
        self.runtime, self.total = runtime, total
        self.live = sys.stderr.isatty()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._follow, name="drive-progress", daemon=True)

    def _steps(self) -> int:
        agent = self.runtime.agent
        return agent.stats.steps if agent is not None else 0

    def _follow(self) -> None:
        if self.live:
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

            with Progress(TextColumn("robot-agent: drive"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                          console=Console(stderr=True), transient=True) as bar:
                task = bar.add_task("drive", total=self.total)
                while not self._stop.wait(0.25):
                    bar.update(task, completed=self._steps())
            return
        step = 0.1
        while not self._stop.wait(0.25):
            n = self._steps()
            if self.total and n >= step * self.total:
                typer.echo(f"robot-agent: drive {round(100 * n / self.total)} % ({n}/{self.total} steps, "
                           f"{len(self.runtime.store)} observations stored)", err=True)
                step = (int(10 * n / self.total) + 1) / 10
            if self.total and n >= self.total:
                return

    def __enter__(self):
        if self.total:
            self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2)
        if self.total and not self.live and self.runtime.agent is not None:
            typer.echo(f"robot-agent: drive ended after {self._steps()}/{self.total} steps", err=True)


def _record_path(record: Optional[Path], robot: str):
    if record is not None:
        return record, None
    tmp = tempfile.TemporaryDirectory(prefix="cnlu-agent-")
    return Path(tmp.name) / f"{robot}.mcap", tmp


@app.command()
@tls_options
def sim(
    site: Annotated[str, typer.Option("--site", "-s", help="site file (corpus/sites/site1.json) or bundled site name (site1)")] = "site1",
    record: Annotated[Optional[Path], typer.Option("--record", help="MCAP log of the observation store; re-indexed if it exists, new observations go to a new segment (default: a temporary file, deleted on exit)", dir_okay=False)] = None,
    duration: Annotated[Optional[float], typer.Option("--duration", help="simulated seconds of the route to drive (default: the whole route; 0: no drive, only serve the re-indexed log and execute commands)", min=0)] = None,
    rate: Annotated[float, RATE] = 1.0,
    connect: Annotated[Optional[str], CONNECT] = None,
    robot: Annotated[str, ROBOT] = "husky1",
    truth_labels: Annotated[bool, typer.Option("--truth-labels", help="label observations with the simulator's ground-truth region instead of the scene classifier (the default falls back to this while no classifier model is installed)")] = False,
    keyframe_distance: Annotated[float, typer.Option(help="store an RGB-D keyframe every this many metres ...", min=0)] = 0.5,
    keyframe_angle: Annotated[float, typer.Option(help="... or degrees turned", min=0)] = 15.0,
    seed: Annotated[int, typer.Option(help="simulator noise seed")] = 0,
    exit_when_done: Annotated[bool, typer.Option("--exit-when-done", help="with --connect: exit after the drive instead of serving until Ctrl-C / SIGTERM")] = False,
    cache_mb: Annotated[float, CACHE] = 256.0,
    live_view: Annotated[Optional[int], LIVE_VIEW] = None,
    loops: Annotated[bool, typer.Option("--loops", help="loop closure + pose graph behind kiss-icp; every re-solve "
                                        "publishes the stored observations' optimised poses on robots/<robot>/map/poses/<sensor>")] = False,
    verbose: Annotated[bool, VERBOSE] = False,
) -> None:
    """Drive a site's route in the simulator: localise, label, store, publish.

    Prints READY (with --connect) when serving, DRIVE-DONE {json} after the drive, and
    serves until Ctrl-C / SIGTERM (a navigate command on robots/<robot>/cmd preempts the drive)."""
    _logging(verbose)
    from robot_agent.sim_source import SimSource  # the simulator: only this command imports it

    try:
        check_chunk(robot, "robot name")
    except KeyError_ as e:
        _fail(str(e))
    path = site_path(site)
    if not path.exists():
        _fail(f"site file not found: {site} (give a path such as corpus/sites/site1.json or a bundled name: site1, site2)")
    try:
        source = SimSource(path, seed=seed, duration=duration, epoch=time.time())
    except SourceError as e:
        _fail(str(e))
    rec, tmp = _record_path(record, robot)
    store = _open_store(rec, robot)
    labeller, mode = _labeller(truth_labels, source.labels, True)
    x0, y0, x1, y1 = source.site.bounds
    bounds = (x0 - 1.0, y0 - 1.0, x1 + 1.0, y1 + 1.0)
    live = _start_live_view(live_view, connect, robot)
    try:
        _run_robot(source, store, labeller, robot=robot, endpoint=connect, rate=rate, truth_bounds=bounds,
                   keyframes={"distance": keyframe_distance, "angle_deg": keyframe_angle},
                   exit_when_done=exit_when_done, speed=source.site.route.speed, yaw_rate=source.site.route.yaw_rate,
                   label_mode=mode, source_name=f"sim:{path.stem}", cache_mb=cache_mb, loops=loops)
    finally:
        _stop_live_view(live)
        if tmp is not None:
            tmp.cleanup()


@app.command()
@tls_options
def replay(
    log: Annotated[Path, typer.Argument(help="recorded MCAP log (robot-agent sim --record)", dir_okay=False)],
    connect: Annotated[Optional[str], CONNECT] = None,
    rate: Annotated[float, RATE] = 1.0,
    robot: Annotated[Optional[str], typer.Option("--robot", "-r", help="robot of the log to replay (default: the one it holds)")] = None,
    exit_when_done: Annotated[bool, typer.Option("--exit-when-done", help="exit after the replay instead of serving until Ctrl-C")] = False,
    live_view: Annotated[Optional[int], LIVE_VIEW] = None,
    verbose: Annotated[bool, VERBOSE] = False,
) -> None:
    """Play a recorded log back as if live: same keys, labels, poses and payloads; the log is
    served read-only on robots/<robot>/obs/** (nothing is written to it). Damaged observations
    are skipped and counted; exit code 5 when nothing could be played."""
    _logging(verbose)

    try:
        source = ReplaySource(log)
    except SourceError as e:
        _fail(str(e))
    for p in source.store.problems:
        typer.echo(f"robot-agent: warning: {p}", err=True)
    robots = sorted({e.robot for e in source.store.entries})
    if robot is not None and robot not in robots:
        _fail(f"unknown robot {robot!r}: {log} holds observations of {', '.join(robots)}")
    robot = robot or source.robot
    live = _start_live_view(live_view, connect, robot)
    try:
        _run_robot(source, source.store, _NoLabels(), robot=robot, endpoint=connect, rate=rate,
                   exit_when_done=exit_when_done, label_mode="recorded", source_name=f"replay:{log.name}")
    finally:
        _stop_live_view(live)
    for s in source.skipped[:20]:
        typer.echo(f"robot-agent: warning: skipped damaged {s}", err=True)
    if source.skipped:
        typer.echo(f"robot-agent: replay skipped {len(source.skipped)} damaged observation(s), "
                   f"played {source.played}", err=True)
    if source.played == 0:
        _fail(f"nothing in {log} could be played ({len(source.skipped)} damaged observation(s))", code=5)


@app.command("replay-rgbd")
@tls_options
def replay_rgbd(
    seq_dir: Annotated[Path, typer.Argument(help="RGB-D sequence: TUM layout (rgb.txt, depth.txt, groundtruth.txt), a TUM associations.txt, 7-Scenes layout (frame-NNNNNN.color.jpg/.depth.png/.pose.txt, camera-intrinsics.txt) or paired rgb|color|image/ + depth/ folders (ScanNet exports included)", file_okay=False)],
    poses: Annotated[str, typer.Option("--poses", help="camera poses: 'auto' (the dataset's when the folder has them, else kiss-icp), 'icp' (kiss-icp on the depth point clouds; ATE against the dataset's poses is reported) or 'dataset' (the sequence's own)")] = "auto",
    scene: Annotated[Optional[str], typer.Option("--scene", help="scene label of the sequence ('kitchen') or labels by time range ('kitchen@0-20,hallway@20-'); default: the scene classifier, which answers 'unknown' on weak evidence")] = None,
    record: Annotated[Optional[Path], typer.Option("--record", help="MCAP log of the observation store (default: temporary)", dir_okay=False)] = None,
    connect: Annotated[Optional[str], CONNECT] = None,
    robot: Annotated[str, ROBOT] = "husky1",
    rate: Annotated[float, RATE] = 1.0,
    fps: Annotated[Optional[float], typer.Option("--fps", help="the sequence's frame rate (default: 30 Hz / the frame-number step for 7-Scenes and numbered paired folders, from the stamps for TUM)", min=0.1)] = None,
    max_frames: Annotated[Optional[int], typer.Option("--max-frames", help="play only the first N frames", min=1)] = None,
    voxel_size: Annotated[float, typer.Option(help="kiss-icp voxel (m)", min=0.005)] = 0.05,
    keyframe_distance: Annotated[float, typer.Option(help="store an RGB-D keyframe every this many metres ... (0: every frame)", min=0)] = 0.0,
    keyframe_angle: Annotated[float, typer.Option(help="... or degrees turned", min=0)] = 0.0,
    exit_when_done: Annotated[bool, typer.Option("--exit-when-done", help="with --connect: exit after the sequence instead of serving until Ctrl-C / SIGTERM")] = False,
    detector: Annotated[Optional[str], typer.Option("--detector", help="real-image detector for the frames' class labels (what OF+AP filters by), e.g. nanodet:PATH (default: the detector trained on simulator renders, which finds little in real images)")] = None,
    cache_mb: Annotated[float, CACHE] = 256.0,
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
    regions: Annotated[Path | None, typer.Option("--regions", help="region file (YAML/JSON: named polygons in the "
                                                  "levelled map frame, names scene labels): each frame's place is the "
                                                  "region holding the robot, 'unknown' outside them", dir_okay=False)] = None,
    verbose: Annotated[bool, VERBOSE] = False,
) -> None:
    """Play a real RGB-D sequence through the robot: poses (kiss-icp or the dataset's), scene labels,
    the observation store, MCAP recording and live topics, as the simulated robot does.

    The camera model (printed at start): the options over the camera file over the layout's facts.
    The first frames' depth is checked first: implausible depth stops with one line naming the likely
    cause. A frame that cannot be read is skipped with a warning naming its file; the rest plays."""
    _logging(verbose)
    from detectors import load_detector, parse_detector_spec
    from robot_agent.class_labels import SHOWS_THRESHOLD
    from robot_agent.rgbd_replay import FLOOR_NOT_FOUND, RGBDReplaySource, floor_warning, real_runtime

    try:
        check_chunk(robot, "robot name")
        options = camera_options(intrinsics, depth_scale, depth_shift, depth_range)
        region_map = RegionMap.load(regions) if regions is not None else None
        source = RGBDReplaySource(seq_dir, poses=poses, scenes=scene, rate_hz=fps, voxel_size=voxel_size,
                                  max_frames=max_frames, epoch=time.time(), camera_file=camera, camera=options,
                                  check=depth_check, regions=region_map, camera_height=camera_height,
                                  intrinsics_check=intrinsics_check, pose_check=pose_check,
                                  pose_convention=pose_convention)
    except (SourceError, KeyError_, CameraModelError, RegionError) as e:
        _fail(str(e))
    typer.echo(f"robot-agent: {source.seq.camera.describe()}", err=True)
    for _, line in source.warnings:
        typer.echo(f"robot-agent: warning: {line}", err=True)
    for p in source.problems:
        typer.echo(f"robot-agent: warning: {p}", err=True)
    class_detector = None
    if detector is not None:
        kind, path = parse_detector_spec(detector)
        try:
            class_detector = load_detector(kind, path, score_threshold=SHOWS_THRESHOLD)
        except (ValueError, OSError) as e:
            _fail(f"--detector {detector}: {e}")
    else:
        typer.echo("robot-agent: warning: class labels from the detector trained on simulator renders; give "
                   "--detector nanodet:PATH for real images", err=True)
    rec, tmp = _record_path(record, robot)
    store = _open_store(rec, robot)
    labeller, mode = ((_NoLabels(), "regions" if source.regions else "given") if source.scenes or source.regions
                      else _labeller(False, [], False))
    if isinstance(labeller, ClassifierLabeller):  # a real place the model never saw: 'unknown', not a confident guess
        from robot_agent.scene_classifier import UnknownGate

        labeller.clf.gate = UnknownGate()
        mode = "classifier+unknown"
    cfg = RuntimeSettings(scenes=source.labels, robot=robot, endpoint=connect, rate=rate,
                          keyframes={"distance": keyframe_distance, "angle_deg": keyframe_angle},
                          exit_when_done=exit_when_done, label_mode=mode, source_name=f"rgbd:{seq_dir.name}",
                          cache_mb=cache_mb)
    try:
        summary = real_runtime(cfg, source, store, labeller or _NoLabels(), class_detector).stop_on_signals().run()
    except ZenohConfigError as e:
        _fail(str(e))
    finally:
        if tmp is not None:
            tmp.cleanup()
    ate = source.ate()
    odo = source.odometry
    if source.floor_from == "assumed":
        typer.echo(f"robot-agent: warning: {floor_warning()}", err=True)
    typer.echo("RGBD " + json.dumps({
        "frames": len(source.trajectory), "skipped": source.problems[len(source.seq.problems):], "poses": source.poses,
        "depth_ate_m": None if math.isnan(ate) else round(ate, 4),
        "icp_ms_per_frame": round(1000 * odo.seconds / max(odo.frames, 1), 1) if odo else None,
        "stored": (summary or {}).get("stored"), "floor": source.floor_from,
        "warnings": [code for code, _ in source.warnings] + ([FLOOR_NOT_FOUND] if source.floor_from == "assumed"
                                                             else [])}), err=True)


@app.command()
@tls_options
def realsense(
    record: Annotated[Optional[Path], typer.Option("--record", help="MCAP log of the observation store (default: temporary)", dir_okay=False)] = None,
    connect: Annotated[Optional[str], CONNECT] = None,
    robot: Annotated[str, ROBOT] = "husky1",
    width: Annotated[int, typer.Option(help="colour/depth width")] = 640,
    height: Annotated[int, typer.Option(help="colour/depth height")] = 480,
    fps: Annotated[int, typer.Option(help="frames per second")] = 15,
    keyframe_distance: Annotated[float, typer.Option(help="store an RGB-D keyframe every this many metres", min=0)] = 0.5,
    camera: Annotated[Path | None, CAMERA_FILE] = None,
    intrinsics: Annotated[str | None, INTRINSICS] = None,
    depth_scale: Annotated[float | None, DEPTH_SCALE] = None,
    depth_range: Annotated[str | None, DEPTH_RANGE] = None,
    depth_check: Annotated[bool, DEPTH_CHECK] = True,
    verbose: Annotated[bool, VERBOSE] = False,
) -> None:
    """Run on an Intel RealSense D435 (optional extra: pip install 'compact-nlu[realsense]'). The camera
    model: the device's own intrinsics and depth scale and the D435's range, under a camera file and
    the options; the first frames' depth is checked as in replay-rgbd."""
    _logging(verbose)

    try:
        spec = load_camera_file(camera) if camera is not None else None
        options = camera_options(intrinsics, depth_scale, None, depth_range)
        source = RealSenseSource(width, height, fps, camera=spec, options=options, check=depth_check)
    except (SourceError, CameraModelError) as e:
        _fail(str(e))
    except Exception as e:  # the camera backend's own errors (busy device, USB)
        _fail(f"cannot start the RealSense camera: {e}")
    rec, tmp = _record_path(record, robot)
    store = _open_store(rec, robot)
    labeller, mode = _labeller(False, [], False)
    try:
        _run_robot(source, store, labeller or _NoLabels(), robot=robot, endpoint=connect, rate=1.0,
                   keyframes={"distance": keyframe_distance}, label_mode=mode, source_name="realsense")
    finally:
        if tmp is not None:
            tmp.cleanup()


def _real_class_detector(detector: str | None):
    """The real-image detector behind the frames' class labels (None: the simulator-trained one, with a warning)."""
    from detectors import load_detector, parse_detector_spec
    from robot_agent.class_labels import SHOWS_THRESHOLD

    if detector is None:
        typer.echo("robot-agent: warning: class labels from the detector trained on simulator renders; give "
                   "--detector nanodet:PATH for real images", err=True)
        return None
    kind, path = parse_detector_spec(detector)
    try:
        return load_detector(kind, path, score_threshold=SHOWS_THRESHOLD)
    except (ValueError, OSError) as e:
        _fail(f"--detector {detector}: {e}")


@app.command("replay-bag")
@tls_options
def replay_bag(
    bag: Annotated[Path, typer.Argument(help="ROS bag: a rosbag2 folder (metadata.yaml + .mcap or .db3) or a ROS 1 .bag")],
    color: Annotated[str | None, typer.Option("--color", help="colour image topic (Image or CompressedImage; default: the one the bag has)")] = None,
    depth: Annotated[str | None, typer.Option("--depth", help="depth image topic (16UC1 mm or 32FC1 m)")] = None,
    camera_info: Annotated[str | None, typer.Option("--camera-info", help="CameraInfo topic of the colour image (default: the one in its namespace)")] = None,
    scan: Annotated[str | None, typer.Option("--scan", help="LaserScan topic: the bag is a laser robot's, one step per scan")] = None,
    odom: Annotated[str | None, typer.Option("--odom", help="Odometry topic (laser robot; default: the bag's, else TF odom -> base)")] = None,
    camera_only: Annotated[bool, typer.Option("--camera-only", help="play only the RGB-D camera even if the bag has a laser scan")] = False,
    poses: Annotated[str, typer.Option("--poses", help="'icp' (kiss-icp: on depth for a camera, on scans for a laser robot) or 'tf' (the bag's TF tree)")] = "icp",
    fixed_frame: Annotated[str | None, typer.Option("--fixed-frame", help="camera: TF frame the camera poses are in (default: the root of its TF tree); laser robot: the map frame")] = None,
    base_frame: Annotated[str, typer.Option("--base-frame", help="laser robot: the robot's base frame in TF")] = "base_link",
    scene: Annotated[str | None, typer.Option("--scene", help="scene label ('kitchen') or labels by time range ('kitchen@0-20,hallway@20-'); default: the scene classifier")] = None,
    record: Annotated[Path | None, typer.Option("--record", help="MCAP log of the observation store (default: temporary)", dir_okay=False)] = None,
    connect: Annotated[str | None, CONNECT] = None,
    robot: Annotated[str, ROBOT] = "husky1",
    rate: Annotated[float, RATE] = 1.0,
    max_frames: Annotated[int | None, typer.Option("--max-frames", help="play only the first N frames (scans)", min=1)] = None,
    voxel_size: Annotated[float, typer.Option(help="kiss-icp voxel (m), camera bags", min=0.005)] = 0.05,
    keyframe_distance: Annotated[float, typer.Option(help="store an RGB-D keyframe every this many metres ... (0: every frame)", min=0)] = 0.0,
    keyframe_angle: Annotated[float, typer.Option(help="... or degrees turned", min=0)] = 0.0,
    exit_when_done: Annotated[bool, typer.Option("--exit-when-done", help="with --connect: exit after the bag instead of serving until Ctrl-C / SIGTERM")] = False,
    detector: Annotated[str | None, typer.Option("--detector", help="real-image detector for the frames' class labels, e.g. nanodet:PATH")] = None,
    cache_mb: Annotated[float, CACHE] = 256.0,
    intrinsics: Annotated[str | None, INTRINSICS] = None,
    depth_scale: Annotated[float | None, typer.Option("--depth-scale", help="a 16UC1 depth topic's units per metre "
                                                      "where its driver breaks the ROS convention (millimetres)", min=1e-6)] = None,
    depth_range: Annotated[str | None, DEPTH_RANGE] = None,
    depth_check: Annotated[bool, DEPTH_CHECK] = True,
    camera_height: Annotated[float | None, CAMERA_HEIGHT] = None,
    regions: Annotated[Path | None, typer.Option("--regions", help="camera bags: region file (YAML/JSON: named "
                                                  "polygons in the levelled map frame, names scene labels): each "
                                                  "frame's place is the region holding the camera", dir_okay=False)] = None,
    verbose: Annotated[bool, VERBOSE] = False,
) -> None:
    """Play a ROS bag through the robot: an RGB-D camera (colour, depth, CameraInfo, TF) as a sequence
    folder plays, or a laser robot (LaserScan, Odometry, TF, optional camera) as the simulated robot
    drives; topics are found by type (name one with --color/--depth/... where the bag has several).
    Intrinsics come from CameraInfo, the depth scale from the ROS convention. Prints BAG {json} last."""
    _logging(verbose)
    from robot_agent.rgbd_replay import RGBDReplaySource, real_runtime
    from robot_agent.ros.bag import BagRobotSource, BagSequence, TopicChoice, bag_has_scans

    try:
        check_chunk(robot, "robot name")
        options = camera_options(intrinsics, depth_scale, None, depth_range)
        region_map = RegionMap.load(regions) if regions is not None else None
    except (KeyError_, CameraModelError, RegionError) as e:
        _fail(str(e))
    choice = TopicChoice(color=color, depth=depth, camera_info=camera_info, scan=scan, odom=odom)
    try:
        if not camera_only and bag_has_scans(bag, choice):
            source = BagRobotSource(bag, choice, poses=poses, base_frame=base_frame, map_frame=fixed_frame or "map",
                                    options=options, epoch=time.time(), max_frames=max_frames, scenes=scene)
            kind = "laser"
        else:
            if poses not in ("icp", "tf"):
                _fail(f"--poses must be 'icp' or 'tf', not {poses!r}")
            seq = BagSequence(bag, choice, fixed_frame=fixed_frame, options=options)
            source = RGBDReplaySource(seq, poses="dataset" if poses == "tf" else "icp", scenes=scene,
                                      voxel_size=voxel_size, max_frames=max_frames, epoch=time.time(), check=depth_check,
                                      regions=region_map, camera_height=camera_height)
            kind = "camera"
            typer.echo(f"robot-agent: {seq.describe()}", err=True)
    except SourceError as e:
        _fail(str(e))
    if (camera_height is not None or region_map is not None) and kind == "laser":
        typer.echo("robot-agent: warning: --camera-height and --regions apply to camera bags; this is a laser "
                   "robot's bag", err=True)
    for _, line in getattr(source, "warnings", ()):
        typer.echo(f"robot-agent: warning: {line}", err=True)
    for p in source.problems:
        typer.echo(f"robot-agent: warning: {p}", err=True)
    class_detector = _real_class_detector(detector)
    rec, tmp = _record_path(record, robot)
    store = _open_store(rec, robot)
    labeller, mode = (_NoLabels(), "given") if source.scenes else _labeller(False, [], False)
    if isinstance(labeller, ClassifierLabeller):  # a real place the model never saw: 'unknown', not a confident guess
        from robot_agent.scene_classifier import UnknownGate

        labeller.clf.gate = UnknownGate()
        mode = "classifier+unknown"
    cfg = RuntimeSettings(scenes=getattr(source, "labels", None) or None, robot=robot, endpoint=connect, rate=rate,
                          keyframes={"distance": keyframe_distance, "angle_deg": keyframe_angle},
                          exit_when_done=exit_when_done, label_mode=mode, source_name=f"bag:{bag.name}",
                          cache_mb=cache_mb)
    try:
        summary = real_runtime(cfg, source, store, labeller or _NoLabels(), class_detector).stop_on_signals().run()
    except ZenohConfigError as e:
        _fail(str(e), session_exit(e))
    finally:
        if tmp is not None:
            tmp.cleanup()
        if kind == "camera":
            seq.close()
    out = {"kind": kind, "poses": poses, "problems": source.problems[:20], "stored": (summary or {}).get("stored")}
    if kind == "camera":
        out["frames"] = len(source.trajectory)
    else:
        out["scans"] = source.scans
    typer.echo("BAG " + json.dumps(out), err=True)


@app.command("ros")
@tls_options
def ros(
    connect: Annotated[str, typer.Option("--connect", "-e", help="the Zenoh router the robot's rmw_zenoh nodes use (rmw_zenohd), e.g. tcp/127.0.0.1:7447")] = DEFAULT_ENDPOINT,
    domain: Annotated[int, typer.Option("--domain", help="ROS_DOMAIN_ID of the robot", min=0, max=232)] = 0,
    scan: Annotated[str | None, typer.Option("--scan", help="LaserScan topic (default: the robot's one)")] = None,
    odom: Annotated[str | None, typer.Option("--odom", help="Odometry topic (default: the robot's one, else TF odom -> base)")] = None,
    color: Annotated[str | None, typer.Option("--color", help="colour image topic")] = None,
    depth: Annotated[str | None, typer.Option("--depth", help="depth image topic (16UC1 mm or 32FC1 m)")] = None,
    camera_info: Annotated[str | None, typer.Option("--camera-info", help="CameraInfo topic of the colour image")] = None,
    poses: Annotated[str, typer.Option("--poses", help="'icp' (kiss-icp on the robot's scans) or 'tf' (the robot's own TF map -> base)")] = "icp",
    base_frame: Annotated[str, typer.Option("--base-frame", help="the robot's base frame in TF")] = "base_link",
    map_frame: Annotated[str, typer.Option("--map-frame", help="the robot's map frame in TF (--poses tf; goals are sent in it)")] = "map",
    odom_frame: Annotated[str, typer.Option("--odom-frame", help="the robot's odometry frame (--poses icp: goals are sent in it)")] = "odom",
    nav: Annotated[str, typer.Option("--nav", help="goals to nav2: 'auto' (the NavigateToPose action when its server is there, else /goal_pose), 'action' or 'topic'")] = "auto",
    discover: Annotated[float, typer.Option("--discover", help="seconds to wait for the robot's topics", min=0.5)] = 10.0,
    scene: Annotated[str | None, typer.Option("--scene", help="scene label ('kitchen') or labels by time range; default: the scene classifier")] = None,
    record: Annotated[Path | None, typer.Option("--record", help="MCAP log of the observation store (default: temporary)", dir_okay=False)] = None,
    robot: Annotated[str, ROBOT] = "husky1",
    keyframe_distance: Annotated[float, typer.Option(help="store an RGB-D keyframe every this many metres ...", min=0)] = 0.5,
    keyframe_angle: Annotated[float, typer.Option(help="... or degrees turned", min=0)] = 15.0,
    detector: Annotated[str | None, typer.Option("--detector", help="real-image detector for the frames' class labels, e.g. nanodet:PATH")] = None,
    cache_mb: Annotated[float, CACHE] = 256.0,
    intrinsics: Annotated[str | None, INTRINSICS] = None,
    depth_range: Annotated[str | None, DEPTH_RANGE] = None,
    verbose: Annotated[bool, VERBOSE] = False,
) -> None:
    """A live ROS 2 robot on rmw_zenoh, no bridge: its topics read straight from Zenoh (found from
    rmw_zenoh's liveliness tokens), localised by kiss-icp or its own TF, stored and served as any
    robot's observations; a grounded command goes to nav2 (NavigateToPose or /goal_pose), its
    progress followed on the robot's pose, a stop cancels it. Prints READY once serving."""
    _logging(verbose)
    from robot_agent.class_labels import SHOWS_THRESHOLD, ClassLabeller
    from robot_agent.ros.bag import TopicChoice
    from robot_agent.ros.live import RosTopicsError
    from robot_agent.ros.runtime import RosRobotRuntime

    try:
        check_chunk(robot, "robot name")
        options = camera_options(intrinsics, None, None, depth_range)
    except (KeyError_, CameraModelError) as e:
        _fail(str(e))
    if poses not in ("icp", "tf") or nav not in ("auto", "action", "topic"):
        _fail(f"--poses must be icp or tf (got {poses!r}) and --nav auto, action or topic (got {nav!r})")
    class_detector = _real_class_detector(detector)
    rec, tmp = _record_path(record, robot)
    store = _open_store(rec, robot)
    labeller, mode = (_NoLabels(), "given") if scene else _labeller(False, [], False)
    if isinstance(labeller, ClassifierLabeller):  # a real place the model never saw: 'unknown', not a confident guess
        from robot_agent.scene_classifier import UnknownGate

        labeller.clf.gate = UnknownGate()
        mode = "classifier+unknown"
    choice = TopicChoice(color=color, depth=depth, camera_info=camera_info, scan=scan, odom=odom)
    ros_args = {"domain": domain, "choice": choice, "poses": poses, "base_frame": base_frame, "map_frame": map_frame,
                "odom_frame": odom_frame, "options": options, "scenes": scene, "discover_s": discover}
    cfg = RuntimeSettings(robot=robot, endpoint=connect, rate=0.0, label_mode=mode, source_name=f"ros2:domain{domain}",
                          keyframes={"distance": keyframe_distance, "angle_deg": keyframe_angle}, cache_mb=cache_mb,
                          scenes=[scene] if scene and "@" not in scene and "," not in scene else None)
    runtime = RosRobotRuntime(cfg, store, labeller or _NoLabels(), ros_args, nav=nav)
    if class_detector is not None:
        runtime.classes = ClassLabeller(class_detector, SHOWS_THRESHOLD)
    try:
        summary = runtime.stop_on_signals().run()
    except ZenohConfigError as e:
        _fail(str(e), session_exit(e))
    except RosTopicsError as e:
        _fail(str(e), 3)
    finally:
        if tmp is not None:
            tmp.cleanup()
    src = runtime.source
    lat = sorted(src.latency) if src is not None else []
    typer.echo("ROS " + json.dumps({"scans": src.scans if src else 0, "dropped": src.dropped if src else 0,
                                    "bad": src.bad if src else {}, "stored": (summary or {}).get("stored"),
                                    "latency_ms_median": round(1000 * lat[len(lat) // 2], 1) if lat else None,
                                    "goals": len(runtime.nav.sent) if runtime.nav else 0}), err=True)


@app.command("serve-store")
@tls_options
def serve_store(
    log: Annotated[Path, typer.Argument(help="MCAP log to serve read-only", dir_okay=False)],
    connect: Annotated[str, typer.Option("--connect", "-e", help="Zenoh router endpoint")] = DEFAULT_ENDPOINT,
    robot: Annotated[Optional[str], typer.Option("--robot", "-r", help="robot whose observations to serve (default: the one the log holds)")] = None,
    cache_mb: Annotated[float, CACHE] = 256.0,
    place_cuts: Annotated[bool, typer.Option(help="cut the map of places exactly where the stored labels change "
                                             "(for exact labels, e.g. recorded routes; default: rooms where free "
                                             "space narrows, named by their poses' labels; shared/places.py)")] = False,
    verbose: Annotated[bool, VERBOSE] = False,
) -> None:
    """Serve a recorded log's observations on robots/<robot>/obs/** (with the liveliness token) until Ctrl-C."""
    _logging(verbose)

    if not log.exists():
        _fail(f"log {log} does not exist")
    store = _open_store(log, None, read_only=True)
    robots = sorted({e.robot for e in store.entries})
    if not robots:
        _fail(f"log {log} holds no observations")
    if robot is not None and robot not in robots:
        _fail(f"unknown robot {robot!r}: {log} holds observations of {', '.join(robots)}")
    robot = robot or robots[0]
    stop = _stop_event()
    try:
        session = open_session(connect)
    except ZenohConfigError as e:
        _fail(str(e), session_exit(e))
    with session, RobotService(session, robot, store, live=False, cache_bytes=int(cache_mb * 2**20),
                               place_cuts=place_cuts) as svc:
        print(f"READY robot={robot} source=store:{log.name} stored={len(store)}", flush=True)
        stop.wait()
        served = svc.queryable.served
    store.close()
    print(f"STOPPED served={served}", flush=True)


@app.command()
@tls_options
def get(
    selector: Annotated[str, typer.Argument(help="key expression [+ ?_time=[t0..t1]] [+ _parts=color|depth for RGB-D], e.g. 'robots/husky1/obs/kitchen/rgbd/**'")],
    connect: Annotated[str, typer.Option("--connect", "-e", help="Zenoh router endpoint")] = DEFAULT_ENDPOINT,
    timeout: Annotated[float, typer.Option(help="seconds")] = 30.0,
    out: Annotated[Optional[Path], typer.Option("--out", help="write each payload to DIR/<key with / as __>.msgpack", file_okay=False)] = None,
    as_json: Annotated[bool, typer.Option("--json", help="print the summary as JSON")] = False,
) -> None:
    """Fetch stored observations by key expression; prints counts per scene/sensor, bytes and timing."""

    try:
        session = open_session(connect)
    except ZenohConfigError as e:
        _fail(str(e), session_exit(e))
    with session:
        try:
            res = fetch(session, selector, timeout)
        except FetchError as e:
            _fail(f"{e.code}: {e}", 1)
    counts: dict[str, int] = {}
    for key, payload in res["samples"]:
        k = parse_obs_key(key)
        counts[f"{k.scene}/{k.sensor}"] = counts.get(f"{k.scene}/{k.sensor}", 0) + 1
        if out is not None:
            out.mkdir(parents=True, exist_ok=True)
            (out / (key.replace("/", "__") + ".msgpack")).write_bytes(payload)
    summary = {"observations": len(res["samples"]), "bytes": res["bytes"], "counts": counts,
               "first_reply_ms": round(1000 * res["first_reply_s"], 2) if not math.isnan(res["first_reply_s"]) else None,
               "seconds": round(res["seconds"], 4), "errors": [f"{e.code}: {e.message}" for e in res["errors"]]}
    typer.echo(json.dumps(summary, indent=None if as_json else 1))
    if res["errors"]:
        raise typer.Exit(1)


@app.command()
def info(
    log: Annotated[Path, typer.Argument(help="MCAP log (all its segments are read)", dir_okay=False)],
) -> None:
    """What a log holds: observations per scene and sensor, segments, problems found while re-indexing."""
    if not log.exists():
        _fail(f"log {log} does not exist")
    store = _open_store(log, None, read_only=True)
    counts = {f"{s}/{n}": c for (s, n), c in sorted(store.counts().items())}
    stamps = [e.stamp for e in store.entries]
    typer.echo(json.dumps({"observations": len(store), "robots": sorted({e.robot for e in store.entries}),
                           "segments": [p.name for p in store.segments], "counts": counts,
                           "time": [min(stamps), max(stamps)] if stamps else None, "problems": store.problems,
                           "repaired": store.repaired}, indent=1))
    store.close()


@app.command()
def convert(
    log: Annotated[Path, typer.Argument(help="MCAP log to read (any layout: old JSON, killed, damaged)", dir_okay=False)],
    out: Annotated[Path, typer.Argument(help="new log to write (must not exist)", dir_okay=False)],
) -> None:
    """Copy every readable observation into a new chunked, indexed, zstd-compressed log (old JSON
    logs to protobuf; a killed or damaged log to one with a summary, for indexed readers)."""
    from robot_agent.recording.store import convert as convert_log

    if not log.exists():
        _fail(f"log {log} does not exist")
    try:
        n, skipped = convert_log(log, out)
    except StoreError as e:
        _fail(str(e))
    for s in skipped:
        typer.echo(f"robot-agent: warning: {s}", err=True)
    typer.echo(json.dumps({"written": n, "skipped": len(skipped), "out": str(out)}))
    if n == 0:
        _fail(f"nothing in {log} could be read", code=5)


@app.command()
def localize(
    log: Annotated[Path, typer.Argument(help="CARMEN log (.clf or .clf.bz2) with ODOM and FLASER/RLASER lines", dir_okay=False)],
    out: Annotated[Path, typer.Option("--out", "-o", help="TUM trajectory: one 'timestamp x y z qx qy qz qw' line per scan", dir_okay=False)] = Path("poses.txt"),
    map_png: Annotated[Path | None, typer.Option("--map", help="also draw the scans at the estimated poses to this PNG (with the accepted loop closures)", dir_okay=False)] = None,
    map_before: Annotated[Path | None, typer.Option("--map-before", help="... and at kiss-icp's poses before loop closure to this PNG", dir_okay=False)] = None,
    candidates: Annotated[Path | None, typer.Option("--candidates", help="draw every loop candidate (accepted, or rejected and why) on the keyframe map with a sample of scan pairs overlaid at the estimated relative pose, to this PNG", dir_okay=False)] = None,
    loops: Annotated[bool, typer.Option("--loops/--no-loops", help="loop closure + pose graph behind kiss-icp (--no-loops: kiss-icp odometry only)")] = True,
    relations: Annotated[Path | None, typer.Option("--relations", help="score the trajectory with the Kümmerle et al. relation metric: a file of 't1 t2 x y z roll pitch yaw' lines", dir_okay=False)] = None,
    tolerance: Annotated[float, typer.Option("--stamp-tolerance", help="a relation's stamp matches a scan within this (s)", min=0)] = 0.01,
    laser_fov: Annotated[Optional[float], LASER_FOV] = None,
    verbose: Annotated[bool, VERBOSE] = False,
) -> None:
    """Localise a recorded laser log (kiss-icp with the odometry prior, loop closure and a pose graph);
    timestamps are the scan lines' ipc_timestamp as written. Prints a JSON summary last."""
    from robot_agent.localization.offline import (
        CARMEN_CONFIG,
        CARMEN_LOOPS_CONFIG,
        before_loops,
        closure_segments,
        log_summary,
    )
    from robot_agent.localization.relations import RelationsError, read_relations, score_relations

    _logging(verbose)
    if not log.exists():
        _fail(f"log {log} does not exist")
    try:
        rel = read_relations(relations) if relations is not None else None
        scans = read_scans(log, LaserFov(laser_fov) if laser_fov is not None else None)
        res = localize_scans(scans, CARMEN_LOOPS_CONFIG if loops else CARMEN_CONFIG)
        score = score_relations([s.ipc_timestamp for s in scans], res.poses, rel, tolerance) if rel else None
    except (CarmenError, RelationsError) as e:
        _fail(str(e))
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(tum_lines(res)) + "\n")
    typer.echo(f"{len(res.scans)} scans → {out}; {res.large} corrections > 0.5 m / 10° vs odometry, "
               f"{res.large_vs_prior} vs the motion prior; {res.ms_per_scan:.2f} ms/scan")
    summary = log_summary(res)
    if score is not None:
        summary["relations"] = score.as_dict()
    if map_png is not None:
        typer.echo(f"map → {render_map(res, map_png, title=f'{log.name} (loops)' if loops else log.name, closures=closure_segments(res))}")
    if map_before is not None:
        typer.echo(f"map before loop closure → {render_map(before_loops(res), map_before, title=f'{log.name} (kiss-icp only)')}")
    if candidates is not None and res.loops is not None:
        from robot_agent.localization.loop_diagnostics import render_candidates

        typer.echo(f"loop candidates → {render_candidates(res.loops, candidates, title=f'{log.name}: loop candidates')}")
    typer.echo(json.dumps(summary))


@app.command("map")
def map_(
    log: Annotated[Path, typer.Argument(help="CARMEN log (.clf or .clf.bz2)", dir_okay=False)],
    out: Annotated[Path, typer.Option("--out", "-o", help="PNG to write", dir_okay=False)] = Path("map.png"),
    odometry: Annotated[bool, typer.Option("--odometry", help="draw at the raw odometry poses instead (for comparison)")] = False,
    resolution: Annotated[float, typer.Option(help="metres per pixel")] = 0.05,
    laser_fov: Annotated[Optional[float], LASER_FOV] = None,
) -> None:
    """Draw every scan of a laser log at its estimated pose (a sharp map is the visible check)."""

    if not log.exists():
        _fail(f"log {log} does not exist")
    try:
        scans = read_scans(log, LaserFov(laser_fov) if laser_fov is not None else None)
        res = odometry_result(scans) if odometry else localize_scans(scans)
    except CarmenError as e:
        _fail(str(e))
    p = render_map(res, out, resolution, title=f"{log.name} ({'odometry' if odometry else 'localised'})")
    typer.echo(f"{len(res.scans)} scans, {res.large} large corrections → {p}")


if __name__ == "__main__":
    app()
