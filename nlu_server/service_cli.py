"""``nlu-server serve``: the instruction service. Registered in :mod:`nlu_server.cli`."""
from __future__ import annotations

import logging
import signal
import threading
from pathlib import Path
from typing import Annotated

import typer

from nlu_server.nlu import MODELS_DIR, ModelsMissing
from nlu_server.service import ServiceSettings
from nlu_server.service import serve as serve_instructions
from shared.tls_cli import session_exit, tls_options
from shared.zenoh_config import DEFAULT_ENDPOINT, ZenohConfigError


@tls_options
def serve(
    name: Annotated[str, typer.Option("--name", "-n", help="service name: serves nlu/<name>/instruct")] = "nlu1",
    connect: Annotated[str, typer.Option("--connect", "-e", help="Zenoh router endpoint")] = DEFAULT_ENDPOINT,
    models_dir: Annotated[Path, typer.Option(help="model files")] = MODELS_DIR,
    threads: Annotated[int, typer.Option(help="instructions served at once")] = 8,
    worker: Annotated[list[str], typer.Option("--worker", "-w", help="perception worker to use (repeatable; default: all alive)")] = [],
    robot_timeout: Annotated[float, typer.Option(help="seconds to wait for a robot's liveliness token")] = 1.0,
    verbose: Annotated[bool, typer.Option("--verbose", "-v")] = False,
) -> None:
    """Serve instructions on nlu/<name>/instruct until Ctrl-C / SIGTERM; prints READY when serving."""

    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    settings = ServiceSettings(name=name, models_dir=models_dir, threads=threads, robot_timeout_s=robot_timeout,
                               workers=worker or None)
    try:
        serve_instructions(settings, connect, stop, ready=lambda: print("READY", flush=True))
    except (ModelsMissing, ZenohConfigError) as e:
        typer.echo(f"nlu-server serve: {e}", err=True)
        raise typer.Exit(session_exit(e) if isinstance(e, ZenohConfigError) else 2) from None
