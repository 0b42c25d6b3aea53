"""``nlu-server serve`` (the instruction service) and ``nlu-server bench …`` (the paper's results).

Registered in :mod:`nlu_server.cli` as the ``serve`` command and the ``bench`` sub-app.
"""
from __future__ import annotations

import json
import logging
import signal
import threading
from pathlib import Path
from typing import Annotated, Optional

import typer

from nlu_server.nlu import MODELS_DIR

bench_app = typer.Typer(add_completion=False, no_args_is_help=True,
                        help="The paper's results: Tables 1-2, Fig. 4-style figures, held-apart generalisation.")


def serve(
    name: Annotated[str, typer.Option("--name", "-n", help="service name: serves nlu/<name>/instruct")] = "nlu1",
    connect: Annotated[str, typer.Option("--connect", "-e", help="Zenoh router endpoint")] = "tcp/127.0.0.1:7447",
    models_dir: Annotated[Path, typer.Option(help="model files")] = MODELS_DIR,
    threads: Annotated[int, typer.Option(help="instructions served at once")] = 8,
    worker: Annotated[list[str], typer.Option("--worker", "-w", help="perception worker to use (repeatable; default: all alive)")] = [],
    robot_timeout: Annotated[float, typer.Option(help="seconds to wait for a robot's liveliness token")] = 1.0,
    verbose: Annotated[bool, typer.Option("--verbose", "-v")] = False,
) -> None:
    """Serve instructions on nlu/<name>/instruct until Ctrl-C / SIGTERM; prints READY when serving."""
    from nlu_server.nlu import ModelsMissing
    from nlu_server.service import ServiceSettings, serve as run
    from shared.zenoh_config import ZenohConfigError

    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    settings = ServiceSettings(name=name, models_dir=models_dir, threads=threads, robot_timeout_s=robot_timeout,
                               workers=worker or None)
    try:
        run(settings, connect, stop, ready=lambda: print("READY", flush=True))
    except (ModelsMissing, ZenohConfigError) as e:
        typer.echo(f"nlu-server serve: {e}", err=True)
        raise typer.Exit(2)


@bench_app.command("tables")
def tables(
    site: Annotated[list[str], typer.Option("--site", "-s", help="site (repeatable)")] = ["site1", "site2"],
    detector: Annotated[str, typer.Option(help="cnlu | cnlu:<onnx> (reported figures) | oracle (tests only)")] = "cnlu",
    camera_every: Annotated[int, typer.Option(help="an RGB-D frame every n-th 10 Hz step of the route")] = 20,
    repeats: Annotated[int, typer.Option(help="runs per mode and instruction (median)")] = 3,
    processes: Annotated[int, typer.Option(help="frame processes of the perception worker")] = 1,
    as_json: Annotated[bool, typer.Option("--json", help="print the rows as JSON")] = False,
    out: Annotated[Optional[Path], typer.Option(help="also write the JSON here")] = None,
    figures: Annotated[Optional[Path], typer.Option(help="write the Fig. 4-style PNGs and the Table 1 bar chart here")] = None,
) -> None:
    """Tables 1-2: perception runtime and objects under B, OF, AP, OF+AP, measured side by side in one
    deployment (router, observation store, perception worker, NLU service) on the same stored frames."""
    from nlu_server.tables import print_tables, run_tables

    report = run_tables(site, detector=detector, camera_every=camera_every, repeats=repeats, processes=processes,
                        quiet=as_json, figures_dir=figures)
    if out:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(report, indent=1))
    if as_json:
        print(json.dumps(report))
    else:
        print_tables(report)


@bench_app.command("generalisation")
def generalisation(
    connect: Annotated[str, typer.Option("--connect", "-e", help="Zenoh router endpoint (default: start a local deployment)")] = "",
    corpus: Annotated[Path, typer.Option(help="held-apart instructions (JSONL with text and meaning)")] = Path("corpus/heldapart.jsonl"),
    as_json: Annotated[bool, typer.Option("--json")] = False,
) -> None:
    """Held-apart check: instructions phrased in ways the corpus generator does not produce, through the
    service; how many reach the right object."""
    from nlu_server.tables import run_generalisation

    report = run_generalisation(corpus, connect or None, quiet=as_json)
    print(json.dumps(report, indent=1) if as_json else
          f"{report['correct']}/{report['n']} held-apart instructions reached the right object "
          f"({report['no_match_correct']}/{report['no_match_cases']} correctly refused)")
