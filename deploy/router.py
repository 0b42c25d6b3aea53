"""``cnlu-router``: a Zenoh router as a Python process (no Rust ``zenohd`` is packaged).

It opens a session in ``mode: "router"`` with the given config file (``deploy/*.json5``),
listens where told, links to other routers with ``--connect``, and runs until SIGINT/SIGTERM.
Multicast scouting is always off.

Plain (unauthenticated, unencrypted) listeners are for loopback only: a ``tcp/`` (``udp/``,
``ws/``) listener on any other address is refused unless ``--allow-plain`` is given, and then
logged as a warning. TLS: ``--tls-dir DIR --tls-name NAME`` or the same ``--tls-cert/--tls-key/
--tls-ca`` options as every service (:mod:`shared.tls_cli`); mutual TLS is on unless ``--no-mtls``.
"""
from __future__ import annotations

import json
import logging
import signal
import threading
from pathlib import Path
from typing import Annotated

import typer

from deploy.tls.settings import apply_tls
from shared.tls_cli import tls_options
from shared.zenoh_config import DEFAULT_ENDPOINT, ROUTER_PING, TLS_KEY, plain_remote, tls_from_env

app = typer.Typer(add_completion=False, help=__doc__, no_args_is_help=False)
log = logging.getLogger("cnlu.router")


class PlainListenerError(ValueError):
    """A plain listener on a non-loopback address without ``--allow-plain``."""


def listen_endpoints(conf) -> list[str]:
    """The listen endpoints of a router config (a list, or Zenoh's per-mode form)."""
    try:
        eps = json.loads(conf.get_json("listen/endpoints"))
    except Exception:  # noqa: BLE001 - no listen section
        return []
    if isinstance(eps, dict):
        eps = eps.get("router", [])
    return [str(e) for e in eps or []]


def check_plain(conf, allow_plain: bool) -> list[str]:
    """Refuse (or, with ``allow_plain``, warn about) plain listeners off loopback; returns them."""
    bad = plain_remote(listen_endpoints(conf))
    if bad and not allow_plain:
        raise PlainListenerError(
            f"refusing to listen on {', '.join(bad)}: plain TCP off loopback lets any host on the network "
            "command the robots. Listen on tls/ endpoints with --tls-dir/--tls-name (or --tls-cert/--tls-key/"
            "--tls-ca) and --acl, or pass --allow-plain to accept unauthenticated sessions anyway")
    for e in bad:
        log.warning("plain listener %s off loopback (--allow-plain): any host that reaches it can use every key", e)
    return bad


def router_config(config: Path | None, listen: list[str], connect: list[str], no_shm: bool,
                  tls_dir: Path | None = None, tls_name: str | None = None, mtls: bool = True,
                  acl: Path | None = None, allow_plain: bool = False):
    import zenoh

    conf = zenoh.Config.from_file(str(config)) if config else zenoh.Config()

    def ins(key, value):
        conf.insert_json5(key, json.dumps(value))

    ins("mode", "router")
    ins("scouting/multicast/enabled", False)
    if listen:
        ins("listen/endpoints", listen)
    if connect:
        ins("connect/endpoints", connect)
    if no_shm:
        ins("transport/shared_memory/enabled", False)
    if tls_dir:

        if not tls_name:
            raise ValueError("--tls-dir needs --tls-name (the router's certificate name)")
        apply_tls(conf, tls_dir, tls_name, mtls)
    elif (tls := tls_from_env()) is not None:
        for k, v in tls.settings(listen=True).items():
            ins(k, v)
        ins(f"{TLS_KEY}/enable_mtls", bool(mtls and tls.mutual))
    if acl:
        # the file is a Zenoh JSON5 config holding an ``access_control`` section (deploy/acl/*.json5)
        conf.insert_json5("access_control", zenoh.Config.from_file(str(acl)).get_json("access_control"))
    check_plain(conf, allow_plain)
    return conf


@app.command()
@tls_options
def main(
    config: Annotated[Path | None, typer.Option("--config", "-c", help="Zenoh JSON5 config (deploy/router-*.json5)", exists=True, dir_okay=False)] = None,
    listen: Annotated[list[str], typer.Option("--listen", "-l", help=f"endpoint to listen on, e.g. {DEFAULT_ENDPOINT} (repeatable)")] = [],
    connect: Annotated[list[str], typer.Option("--connect", "-e", help="router to link to (repeatable)")] = [],
    no_shm: Annotated[bool, typer.Option("--no-shm", help="disable shared memory (emulate separate hosts)")] = False,
    tls_dir: Annotated[Path | None, typer.Option("--tls-dir", help="directory with ca.pem and <tls-name>.pem/.key (python -m deploy.tls.certs); use tls/ endpoints", file_okay=False)] = None,
    tls_name: Annotated[str | None, typer.Option("--tls-name", help="this router's certificate name, e.g. base-router")] = None,
    mtls: Annotated[bool, typer.Option("--mtls/--no-mtls", help="demand client certificates (mutual TLS; needed for ACL by certificate name)")] = True,
    acl: Annotated[Path | None, typer.Option("--acl", help="JSON5 file with an access_control section (deploy/acl/access-control.json5)", exists=True, dir_okay=False)] = None,
    allow_plain: Annotated[bool, typer.Option("--allow-plain", help="allow plain tcp/ listeners off loopback (unauthenticated; logs a warning)")] = False,
    duration: Annotated[float | None, typer.Option(help="stop after this many seconds (default: run until signalled)")] = None,
) -> None:
    """Run a Zenoh router until Ctrl-C / SIGTERM."""
    import zenoh

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if not config and not listen:
        listen = [DEFAULT_ENDPOINT]
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        session = zenoh.open(router_config(config, listen, connect, no_shm, tls_dir, tls_name, mtls, acl, allow_plain))
    except Exception as e:  # noqa: BLE001 - any failure to start is reported the same way
        typer.echo(f"cnlu-router: cannot start: {e}", err=True)
        raise typer.Exit(2)
    with session:
        ping = ROUTER_PING.format(zid=session.zid())
        session.declare_queryable(ping, lambda q: q.reply(ping, b"ok"))  # clients check their access with it
        log.info("router %s listening on %s", session.zid(), ", ".join(map(str, session.info.locators())) if hasattr(session.info, "locators") else listen)
        print("READY", flush=True)
        stop.wait(duration)
        log.info("router stopping")


if __name__ == "__main__":
    app()
