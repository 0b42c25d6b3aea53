"""``perception-worker``: serve world-model builds, ask for one, or benchmark a live deployment."""
from __future__ import annotations

import json
import logging
import signal
import threading
from pathlib import Path
from typing import Annotated, Optional

import typer

from perception_worker.config import PipelineConfig
from perception_worker.coordinator import PerceptionError, request_world_model
from perception_worker.modes import paper_instructions, request_for
from perception_worker.service import WorkerSettings
from perception_worker.service import serve as serve_builds
from shared.camera_cli import CAMERA_FILE, DEPTH_RANGE
from shared.camera_model import CameraModelError, load_camera_file, worker_sensor
from shared.identity import ForgedName, worker_name
from shared.modes import TABLE_NAMES, Mode
from shared.tls_cli import session_exit, tls_options
from shared.vocabulary import KNOWN_CLASSES
from shared.zenoh_config import DEFAULT_ENDPOINT, ZenohConfigError, open_session, tls_from_env

app = typer.Typer(add_completion=False, no_args_is_help=True, help=__doc__, rich_markup_mode=None)

CONNECT = typer.Option("--connect", "-e", help="Zenoh router endpoint")


@app.command()
@tls_options
def serve(
    name: Annotated[Optional[str], typer.Option("--name", "-n", help="worker name: serves perception/<name>/build "
                                                "(default: the name of its certificate perception-worker-<name>, "
                                                "else w1)")] = None,
    connect: Annotated[str, CONNECT] = DEFAULT_ENDPOINT,
    detector: Annotated[str, typer.Option(help="cnlu | cnlu:<onnx> | yolo:<onnx> | oracle:<labels.json> (tests only)")] = "cnlu",
    processes: Annotated[int, typer.Option(help="frame-processing processes (0: in the serving process)")] = 2,
    cache: Annotated[Optional[Path], typer.Option(help="SQLite file of the incremental world model (default: none)")] = None,
    config: Annotated[Optional[Path], typer.Option(help="pipeline config JSON (perception_worker.config.PipelineConfig)")] = None,
    robot_timeout: Annotated[float, typer.Option(help="seconds to wait for a robot's liveliness token")] = 2.0,
    depth_on_demand: Annotated[bool, typer.Option(help="when P* asks for some classes only, fetch observations "
                                                  "without depth first and a frame's depth image only when a "
                                                  "detection needs it")] = True,
    camera: Annotated[Path | None, CAMERA_FILE] = None,
    depth_range: Annotated[str | None, DEPTH_RANGE] = None,
    classes: Annotated[str | None, typer.Option("--classes", help="report only these of the detector's classes "
                                                "(comma-separated; a COCO backend has the 80 of "
                                                "shared.vocabulary.COCO_CLASSES); default: all it reports")] = None,
    verbose: Annotated[bool, typer.Option("--verbose", "-v")] = False,
) -> None:
    """Serve world-model builds until Ctrl-C / SIGTERM; prints READY when serving.

    --camera / --depth-range: the depth sensor of frames that name none (a robot's frames
    normally carry their camera's; those keep it)."""

    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    cfg = PipelineConfig.model_validate_json(config.read_text()) if config else PipelineConfig()
    try:  # identity from the key: a worker with its own certificate serves under that certificate's name
        tls = tls_from_env()
        name = worker_name(name, tls.cert if tls is not None else None)
    except (ForgedName, ZenohConfigError) as e:
        typer.echo(f"perception-worker serve: {e}", err=True)
        raise typer.Exit(2) from None
    try:
        sensor = worker_sensor(load_camera_file(camera) if camera else None, depth_range)
    except CameraModelError as e:
        typer.echo(f"perception-worker serve: {e}", err=True)
        raise typer.Exit(2) from None
    if sensor is not None:
        cfg = cfg.model_copy(update={"depth_sensor": sensor})
    if classes:
        unknown = [c for c in classes.split(",") if c not in KNOWN_CLASSES]
        if unknown:
            typer.echo(f"perception-worker serve: --classes: unknown class {', '.join(unknown)} "
                       f"(known: shared.vocabulary.KNOWN_CLASSES)", err=True)
            raise typer.Exit(2)
        cfg = cfg.model_copy(update={"classes": classes.split(",")})
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    settings = WorkerSettings(name=name, detector=detector, cache_path=str(cache) if cache else None,
                              processes=processes, robot_timeout_s=robot_timeout, pipeline=cfg,
                              depth_on_demand=depth_on_demand)
    try:
        serve_builds(settings, connect, stop, ready=lambda: print("READY", flush=True))
    except ZenohConfigError as e:
        typer.echo(f"perception-worker serve: {e}", err=True)
        raise typer.Exit(session_exit(e)) from None


@app.command()
@tls_options
def build(
    robot: Annotated[str, typer.Option(help="robot name")] = "husky1",
    scene: Annotated[list[str], typer.Option("--scene", "-s", help="scene label (repeatable; none = all)")] = [],
    classifier: Annotated[list[str], typer.Option("--classifier", "-c", help="e.g. 'detector(cup)', color, pose (repeatable; none = all)")] = [],
    connect: Annotated[str, CONNECT] = DEFAULT_ENDPOINT,
    timeout: Annotated[float, typer.Option(help="seconds")] = 30.0,
    as_json: Annotated[bool, typer.Option("--json", help="print the world model as JSON")] = False,
) -> None:
    """Ask the live workers for one world model and print it."""
    from rich.console import Console
    from rich.table import Table

    with open_session(connect) as session:
        try:
            wm = request_world_model(session, robot, scene or None, classifier or None, timeout)
        except PerceptionError as e:
            typer.echo(f"perception-worker build: {e.code}: {e}", err=True)
            raise typer.Exit(1)
    if as_json:
        typer.echo(json.dumps(wm.to_msg(robot).model_dump(), indent=1))
        return
    t = Table(title=f"{len(wm)} objects from {wm.frames} frames, {wm.bytes_fetched / 1e6:.1f} MB")
    for c in ("id", "cls", "color", "x", "y", "z", "score", "scene", "frames"):
        t.add_column(c)
    for o in wm.objects:
        t.add_row(o.id, o.cls, o.color or "", *(f"{v:.2f}" for v in o.center), f"{o.score:.2f}", o.scene or "",
                  str(len(o.observations)))
    con = Console()
    con.print(t)
    con.print({k: round(v, 4) for k, v in wm.timings.items()})


@app.command()
@tls_options
def bench(
    site: Annotated[str, typer.Option(help="site whose paper instructions to run (site1 | site2)")] = "site1",
    robot: Annotated[str, typer.Option(help="robot name")] = "husky1",
    connect: Annotated[str, CONNECT] = DEFAULT_ENDPOINT,
    repeats: Annotated[int, typer.Option(help="runs per mode and instruction (median reported)")] = 3,
    timeout: Annotated[float, typer.Option(help="seconds per request")] = 120.0,
) -> None:
    """Runtime of B, OF, AP and OF+AP on the site's six paper instructions against the live workers."""
    import statistics

    from rich.console import Console
    from rich.table import Table

    rows = []
    with open_session(connect) as session:
        for ins in paper_instructions(site):
            row = [ins["text"]]
            for mode in Mode:
                scenes, classifiers = request_for(ins, mode)
                runs = [request_world_model(session, robot, scenes, classifiers, timeout) for _ in range(repeats)]
                row.append(f"{statistics.median(r.timings['request_wall'] for r in runs):.2f}s/{len(runs[0])}")
            rows.append(row)
    t = Table(title=f"{site}: wall time / objects (median of {repeats})")
    for c in ["instruction", *TABLE_NAMES]:
        t.add_column(c)
    for r in rows:
        t.add_row(*r)
    Console().print(t)


if __name__ == "__main__":
    app()
