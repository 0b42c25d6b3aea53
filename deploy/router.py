"""``cnlu-router``: a Zenoh router as a Python process (no Rust ``zenohd`` is packaged).

It opens a session in ``mode: "router"`` with the given config file (``deploy/*.json5``),
listens where told, links to other routers with ``--connect``, and runs until SIGINT/SIGTERM.
Multicast scouting is always off.

Plain (unauthenticated, unencrypted) listeners are for loopback only: a ``tcp/`` (``udp/``,
``ws/``) listener on any other address is refused unless ``--allow-plain`` is given, and then
logged as a warning. TLS: ``--tls-dir DIR --tls-name NAME`` or the same ``--tls-cert/--tls-key/
--tls-ca`` options as every service (:mod:`shared.tls_cli`); mutual TLS is on unless ``--no-mtls``.

Closed by default: a router with a TLS listener must have access control (``--acl``, or the
``access_control`` section the shipped ``deploy/router-*.json5`` carry) and mutual TLS; without
either it refuses to start unless ``--insecure-i-know`` is given, and then warns at every start.
A config's access control (by certificate name) cannot apply to plain listeners: a router whose
listeners are all plain (a ``--listen tcp/...`` override) runs without it and says so. A router
that dials others (``--connect``) reports within :data:`UPLINK_WARN_S` when no link is up, and
every loss and return of its links.

Bounded: a message larger than :data:`shared.zenoh_config.LINK_MESSAGE_BYTES` is dropped by the
router's transport on receipt (``transport/link/rx/max_message_size``; the shipped configs set it,
and a config that does not gets it here), and a request (query or command) larger than
:data:`shared.zenoh_config.REQUEST_FILTER_BYTES` is dropped as it comes in (``low_pass_filter``,
:func:`shared.zenoh_config.request_filters`): an oversized request reaches no service.
"""
from __future__ import annotations

import json
import logging
import signal
import threading
import time
from pathlib import Path
from typing import Annotated

import typer

from deploy.tls.settings import apply_tls
from shared.tls_cli import tls_options
from shared.zenoh_config import (
    DEFAULT_ENDPOINT,
    FILTER_KEY,
    LINK_MESSAGE_BYTES,
    ROUTER_PING,
    RX_LIMIT_KEY,
    TLS_KEY,
    plain_remote,
    request_filters,
    tls_from_env,
    zenoh_message,
)

app = typer.Typer(add_completion=False, help=__doc__, no_args_is_help=False, rich_markup_mode=None)
log = logging.getLogger("cnlu.router")


ZENOH_RX_DEFAULT = 1 << 30  # zenoh 1.x's own transport/link/rx/max_message_size: a router without a bound
UPLINK_WARN_S = 3.0  # a router that dials others and has no link after this says so (and every 30 s after)


class PlainListenerError(ValueError):
    """A plain listener on a non-loopback address without ``--allow-plain``."""


class InsecureRouterError(ValueError):
    """A TLS router without access control or without mutual TLS, and no ``--insecure-i-know``."""


def _conf_value(conf, key: str):
    try:
        return json.loads(conf.get_json(key))
    except Exception:
        return None


def check_closed(conf, insecure: bool) -> list[str]:
    """What leaves a TLS router open (no access control, no mutual TLS); raises
    :class:`InsecureRouterError` unless ``insecure``, which logs each as a warning instead."""
    if not any(e.startswith(("tls/", "quic/")) for e in listen_endpoints(conf)):
        return []
    open_ = []
    if _conf_value(conf, "access_control/enabled") is not True:
        open_.append("it has no access control (--acl FILE, or an access_control section in --config): "
                     "any certificate the CA signed may use every key")
    if _conf_value(conf, f"{TLS_KEY}/enable_mtls") is not True:
        open_.append("mutual TLS is off (--no-mtls): sessions without a certificate are accepted and the "
                     "access control cannot name them")
    if open_ and not insecure:
        raise InsecureRouterError("refusing to start a TLS router that " + "; and ".join(open_) +
                                  ". Give it --acl deploy/acl/access-control.json5 and mutual TLS, or pass "
                                  "--insecure-i-know to run it open anyway")
    for why in open_:
        log.warning("INSECURE (--insecure-i-know): this TLS router runs although %s", why)
    return open_


def listen_endpoints(conf) -> list[str]:
    """The listen endpoints of a router config (a list, or Zenoh's per-mode form)."""
    try:
        eps = json.loads(conf.get_json("listen/endpoints"))
    except Exception:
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
                  acl: Path | None = None, allow_plain: bool = False, insecure: bool = False):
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
    if (_conf_value(conf, RX_LIMIT_KEY) or ZENOH_RX_DEFAULT) >= ZENOH_RX_DEFAULT:  # the file does not bound messages
        ins(RX_LIMIT_KEY, LINK_MESSAGE_BYTES)
    if not _conf_value(conf, FILTER_KEY):  # the file has no size filter of its own: the requests' bound
        ins(FILTER_KEY, request_filters())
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
    eps = listen_endpoints(conf)
    if eps and all(not e.startswith(("tls/", "quic/")) for e in eps) and _conf_value(conf, "access_control/enabled"):
        # rules by certificate name would deny every plain session (there is no certificate to name)
        ins("access_control/enabled", False)
        log.warning("plain listener(s) %s: the access control by certificate name cannot apply and is off; "
                    "every session that reaches them may use every key", ", ".join(eps))
    tls_eps = [e for e in eps if e.startswith(("tls/", "quic/"))]
    if tls_eps and not _conf_value(conf, f"{TLS_KEY}/listen_certificate"):
        raise ValueError(f"the TLS listener(s) {', '.join(tls_eps)} need this router's certificate: --tls-dir DIR "
                         "--tls-name NAME (or --tls-cert/--tls-key/--tls-ca); python -m deploy.tls.certs makes test keys")
    check_plain(conf, allow_plain)
    check_closed(conf, insecure)
    return conf


def connect_endpoints(conf) -> list[str]:
    eps = _conf_value(conf, "connect/endpoints") or []
    if isinstance(eps, dict):
        eps = eps.get("router", [])
    return [str(e) for e in eps]


def watch_links(session, endpoints: list[str], stop: threading.Event, warn_after: float = UPLINK_WARN_S,
                every: float = 30.0, poll: float = 0.5) -> None:
    """Say when this router's links to ``endpoints`` are down: after ``warn_after`` s without one,
    then every ``every`` s while it lasts; and when one comes up or goes (runs until ``stop``)."""
    t0, last_warn, up = time.monotonic(), None, False
    while not stop.wait(poll):
        try:
            routers = list(session.info.routers_zid())
        except Exception:
            return
        now = time.monotonic()
        if routers and not up:
            log.info("uplink up: linked to %d router(s) (dialling %s)", len(routers), ", ".join(endpoints))
        elif not routers and up:
            log.warning("uplink lost: no link to %s; retrying", ", ".join(endpoints))
            t0, last_warn = now, None
        up = bool(routers)
        if not up and now - t0 >= warn_after and (last_warn is None or now - last_warn >= every):
            log.warning("uplink down: no link to %s after %.0f s (still retrying): is the address right, the "
                        "router there up, and does it accept this router's certificate?", ", ".join(endpoints),
                        now - t0)
            last_warn = now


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
    insecure: Annotated[bool, typer.Option("--insecure-i-know", help="start a TLS router without access control or mutual TLS (warns at every start)")] = False,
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
        conf = router_config(config, listen, connect, no_shm, tls_dir, tls_name, mtls, acl, allow_plain, insecure)
        session = zenoh.open(conf)
    except Exception as e:
        typer.echo(f"cnlu-router: cannot start: {zenoh_message(e)}", err=True)
        raise typer.Exit(2) from None
    with session:
        ping = ROUTER_PING.format(zid=session.zid())
        session.declare_queryable(ping, lambda q: q.reply(ping, b"ok"))  # clients check their access with it
        log.info("router %s listening on %s", session.zid(), ", ".join(map(str, session.info.locators())) if hasattr(session.info, "locators") else listen)
        print("READY", flush=True)
        if uplinks := connect_endpoints(conf):
            threading.Thread(target=watch_links, args=(session, uplinks, stop), daemon=True, name="links").start()
        stop.wait(duration)
        stop.set()
        log.info("router stopping")


if __name__ == "__main__":
    app()
