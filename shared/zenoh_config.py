"""Zenoh session configuration with the project's hygiene rules: multicast scouting off,
client mode behind a router, a connect timeout so a client whose router is down fails with a
clear error, optional shared memory off. :data:`DEFAULT_ENDPOINT` is where every command line
looks for (or starts) the router unless told otherwise.

TLS: every session built here (every service and client of the project) takes the same three
files — its certificate, its private key and the CA that signs the routers' certificates —
from :class:`TlsFiles`, passed explicitly or, for a whole process and the processes it
starts, from the environment (:data:`TLS_ENV`: ``CNLU_TLS_CERT``, ``CNLU_TLS_KEY``,
``CNLU_TLS_CA``; the ``--tls-cert/--tls-key/--tls-ca`` options of every command line set
them, :mod:`shared.tls_cli`). With a certificate the session authenticates itself (mutual
TLS), which is how the routers' access control knows who it is (the certificate's common
name). A ``tls/`` endpoint without a CA is refused here with a message naming the options.
"""
from __future__ import annotations

import ipaddress
import json
import logging
import os
import re
import threading
import time
from pathlib import Path

from pydantic import BaseModel, model_validator

from shared.keyspace import (
    ALL_KEYS,
    ROBOTS,
    alive_selector,
    build_selector,
    info_selector,
    instruct_selector,
    parse_alive_key,
    robot_selector,
)
from shared.messages import MAX_MESSAGE_BYTES, MAX_REQUEST_BYTES

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
TLS_ENV = {"cert": "CNLU_TLS_CERT", "key": "CNLU_TLS_KEY", "ca": "CNLU_TLS_CA"}
TLS_KEY = "transport/link/tls"
PLAIN_PROTOCOLS = ("tcp", "udp", "ws", "unixsock-stream", "unixpipe", "vsock")
log = logging.getLogger("cnlu.zenoh")
# Zenoh's transport drops a message larger than this on receipt (transport/link/rx/max_message_size; its own
# default is 1 GiB): every session built here and every cnlu-router sets it, so a 50 MB request never reaches
# a service (the sender's get times out, the service spends nothing on it). The largest message the project
# sends (MAX_MESSAGE_BYTES) plus room for the key, encoding and attachment.
LINK_MESSAGE_BYTES = MAX_MESSAGE_BYTES + 64 * 1024
RX_LIMIT_KEY = "transport/link/rx/max_message_size"
# A router drops a request larger than this (payload and attachment) as it comes in (zenoh's low_pass_filter):
# queries (instructions, world-model builds, store gets, pings) and commands. Twice the largest valid
# request (MAX_REQUEST_BYTES), so a request just over that limit still reaches its service and is refused
# with a code (bad_request) in milliseconds; anything larger ends the sender's get at once, unanswered.
REQUEST_FILTER_BYTES = 2 * MAX_REQUEST_BYTES
FILTER_KEY = "low_pass_filter"


def request_filters() -> list[dict[str, object]]:
    """The routers' ``low_pass_filter`` section: requests over :data:`REQUEST_FILTER_BYTES` go nowhere."""
    queries = [instruct_selector(), build_selector(), info_selector(), f"{ROBOTS}/{ALL_KEYS}", f"cnlu/{ALL_KEYS}"]
    return [{"id": "bounded-queries", "flows": ["ingress"], "messages": ["query"], "key_exprs": queries,
             "size_limit": REQUEST_FILTER_BYTES},
            {"id": "bounded-commands", "flows": ["ingress"], "messages": ["put"], "key_exprs": [robot_selector("cmd")],
             "size_limit": REQUEST_FILTER_BYTES}]


ROUTER_PING = "cnlu/routers/{zid}/ping"   # every cnlu-router answers a query here (deploy/router.py)
ROUTER_PING_SELECTOR = "cnlu/routers/*/ping"


class ZenohConfigError(RuntimeError):
    """No session: the router cannot be reached or refused the connection (``code`` ``no_router``)."""
    code = "no_router"


class BadEndpoint(ZenohConfigError):
    """An endpoint that is no Zenoh locator (e.g. ``localhost:7447`` without its ``tcp/``)."""
    code = "bad_endpoint"


class AccessDenied(ZenohConfigError):
    """Connected, but the router's access control lets nothing of this session through."""
    code = "access_denied"


class TlsFiles(BaseModel):
    """A node's TLS files: ``ca`` (trusted CA, PEM) and, for mutual TLS, ``cert`` + ``key``."""
    cert: Path | None = None
    key: Path | None = None
    ca: Path | None = None

    @model_validator(mode="after")
    def _complete(self) -> TlsFiles:
        if (self.cert is None) != (self.key is None):
            raise ValueError("a TLS certificate needs its private key and a key its certificate "
                             "(give both --tls-cert and --tls-key)")
        if self.cert is not None and self.ca is None:
            raise ValueError("a TLS certificate needs the CA that signs the router's certificate (--tls-ca)")
        for what, f in (("certificate", self.cert), ("private key", self.key), ("CA certificate", self.ca)):
            if f is not None and not Path(f).is_file():
                raise ValueError(f"TLS {what} {f} is not a readable file")
        return self

    @property
    def enabled(self) -> bool:
        return self.ca is not None

    @property
    def mutual(self) -> bool:
        return self.cert is not None

    @classmethod
    def from_dir(cls, cert_dir: Path | str, name: str) -> TlsFiles:
        """``ca.pem`` and ``<name>.pem`` / ``<name>.key`` in ``cert_dir`` (python -m deploy.tls.certs)."""
        d = Path(cert_dir)
        return cls(cert=d / f"{name}.pem", key=d / f"{name}.key", ca=d / "ca.pem")

    def env(self) -> dict[str, str]:
        return {TLS_ENV[k]: str(Path(v).resolve()) for k, v in (("cert", self.cert), ("key", self.key), ("ca", self.ca))
                if v is not None}

    def settings(self, listen: bool = False) -> dict[str, object]:
        """``transport/link/tls/...`` keys → values (for ``Config.insert_json5``)."""
        out: dict[str, object] = {f"{TLS_KEY}/root_ca_certificate": str(Path(self.ca).resolve()),
                                  f"{TLS_KEY}/verify_name_on_connect": True}
        if self.mutual:
            out[f"{TLS_KEY}/connect_certificate"] = str(Path(self.cert).resolve())
            out[f"{TLS_KEY}/connect_private_key"] = str(Path(self.key).resolve())
            out[f"{TLS_KEY}/enable_mtls"] = True  # present the certificate (and, listening, demand one)
            if listen:
                out[f"{TLS_KEY}/listen_certificate"] = str(Path(self.cert).resolve())
                out[f"{TLS_KEY}/listen_private_key"] = str(Path(self.key).resolve())
        return out


def tls_from_env(environ: dict[str, str] | None = None) -> TlsFiles | None:
    """The process's TLS files from ``CNLU_TLS_*`` (``None`` when none is set)."""
    environ = os.environ if environ is None else environ
    vals = {k: environ.get(v) or None for k, v in TLS_ENV.items()}
    if not any(vals.values()):
        return None
    try:
        return TlsFiles(**vals)
    except ValueError as e:
        raise ZenohConfigError(f"TLS settings from {', '.join(TLS_ENV.values())}: {_first_error(e)}") from None


def use_tls(tls: TlsFiles | None) -> None:
    """Make ``tls`` this process's (and its children's) TLS files; ``None`` clears them."""
    for v in TLS_ENV.values():
        os.environ.pop(v, None)
    if tls is not None:
        os.environ.update(tls.env())


def _first_error(e: Exception) -> str:
    errs = getattr(e, "errors", None)
    if callable(errs):
        return "; ".join(str(x.get("msg", x)).removeprefix("Value error, ") for x in errs())
    return str(e).splitlines()[0]


def endpoint_protocol(endpoint: str) -> str:
    return endpoint.split("/", 1)[0].lower() if "/" in endpoint else ""


def endpoint_host(endpoint: str) -> str:
    """The address part of ``proto/host:port[#...]`` (``[v6]`` unbracketed)."""
    addr = endpoint.split("/", 1)[-1].split("#", 1)[0].split("?", 1)[0]
    host = addr.rsplit(":", 1)[0] if ":" in addr else addr
    return host.strip("[]")


def is_loopback(endpoint: str) -> bool:
    host = endpoint_host(endpoint)
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def plain_remote(endpoints: list[str]) -> list[str]:
    """The endpoints that are plain (unauthenticated, unencrypted) and not on loopback."""
    return [e for e in endpoints if endpoint_protocol(e) in ("tcp", "udp", "ws") and not is_loopback(e)]


def _endpoints(x: str | list[str] | None) -> list[str]:
    eps = [] if not x else ([x] if isinstance(x, str) else list(x))
    for e in eps:
        if "/" not in e or not endpoint_protocol(e) or endpoint_protocol(e)[0].isdigit():
            raise BadEndpoint(f"{e!r} is not a Zenoh endpoint: it needs its protocol, e.g. tcp/{e.lstrip('/')}")
    return eps


_RUST_PATH = re.compile(r"\s*(?:at\s+)?/\S+\.rs:\d+\.?|,?\s*location: Some\(Location \{[^}]*\}\)")


def zenoh_message(e: BaseException) -> str:
    """A Zenoh error's text without the Rust source paths and locations it carries."""
    text = " ".join(str(e).split())
    return _RUST_PATH.sub("", text).strip().rstrip(".")


def session_config(connect: str | list[str] | None = DEFAULT_ENDPOINT, mode: str = "client",
                   listen: str | list[str] | None = None, config_file: str | Path | None = None,
                   connect_timeout_ms: int = 5000, shm: bool = False, tls: TlsFiles | None = None,
                   max_message_bytes: int = LINK_MESSAGE_BYTES):
    """Build a ``zenoh.Config``. ``connect=None`` with ``mode='peer'`` gives a standalone session.
    A message larger than ``max_message_bytes`` is dropped by the transport on receipt.
    ``tls`` (default: :func:`tls_from_env`) adds the TLS files; a ``tls/`` endpoint without
    them raises :class:`ZenohConfigError`."""
    import zenoh

    conf = zenoh.Config.from_file(str(config_file)) if config_file else zenoh.Config()

    def ins(key: str, value) -> None:
        conf.insert_json5(key, json.dumps(value))

    ins("mode", mode)
    ins("scouting/multicast/enabled", False)
    ins("scouting/gossip/enabled", mode != "client")
    eps = _endpoints(connect)
    if eps:
        ins("connect/endpoints", eps)
        ins("connect/timeout_ms", connect_timeout_ms)
        ins("connect/exit_on_failure", True)
    if listen:
        ins("listen/endpoints", _endpoints(listen))
    elif mode == "peer" and not connect:
        ins("listen/endpoints", [])
    ins("transport/shared_memory/enabled", shm)
    ins(RX_LIMIT_KEY, max_message_bytes)
    tls = tls if tls is not None else tls_from_env()
    if tls is not None and tls.enabled:
        for k, v in tls.settings(listen=bool(listen)).items():
            ins(k, v)
    else:
        secure = [e for e in [*eps, *_endpoints(listen)] if endpoint_protocol(e) in ("tls", "quic")]
        if secure:
            raise ZenohConfigError(f"{secure[0]} is a TLS endpoint but no TLS files were given: pass --tls-ca CA.pem "
                                   "(and --tls-cert/--tls-key for mutual TLS), or set "
                                   f"{', '.join(TLS_ENV.values())}")
    return conf


def open_session(connect: str | list[str] | None = DEFAULT_ENDPOINT, check_access: bool | None = None, **kw):
    """Open a session; raise :class:`ZenohConfigError` with a clear message when the router is
    unreachable or refuses the session (TLS). With TLS (or ``check_access=True``) a client
    session then asks its router for :data:`ROUTER_PING`: a router whose access control does not
    know this session's certificate name answers nothing, and :class:`AccessDenied` is raised
    instead of a session that would see nothing."""
    import zenoh

    mode = kw.pop("mode", "client" if connect else "peer")
    tls = kw.get("tls") or tls_from_env()
    conf = session_config(connect, mode=mode, **kw)
    where = ", ".join(_endpoints(connect)) or "(standalone)"
    try:
        session = zenoh.open(conf)
    except Exception as e:
        raise ZenohConfigError(f"cannot open a Zenoh session to {where}: {zenoh_message(e)}. "
                               + _hint(_endpoints(connect))) from None
    if check_access is None:
        check_access = mode == "client" and tls is not None and tls.enabled
    if check_access and not router_answers(session):
        session.close()
        who = f"certificate {tls.cert}" if tls is not None and tls.mutual else "no client certificate"
        raise AccessDenied(f"access denied: connected to {where}, but its router answers nothing from this session "
                           f"({who}): its access control does not know this node's certificate name "
                           "(deploy/acl.py lists the names it grants)")
    return session


ACCESS_WINDOW_S = 2.5  # how long a session asks its router before it counts as not granted


def router_answers(session, timeout: float = 2.0, window: float = ACCESS_WINDOW_S) -> bool:
    """Whether a cnlu-router answers this session's :data:`ROUTER_PING` query (access control lets it through).

    Asked again (every 0.2 s, for ``window`` seconds) while nothing answers: a router in its first
    second listens before it declares its ping queryable, and a session that reached it then
    would be told "access denied" although it is granted (5 of 5 tries, issue 29). A session
    that is truly not granted is told so after ``window`` (plus one query's ``timeout / 2``)."""
    deadline = time.monotonic() + window
    while True:
        if any(r.ok is not None for r in session.get(ROUTER_PING_SELECTOR, timeout=timeout / 2)):
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.2)


def _hint(eps: list[str]) -> str:
    if any(endpoint_protocol(e) in ("tls", "quic") for e in eps):
        tls = tls_from_env()
        who = "no client certificate" if tls is None or not tls.mutual else f"certificate {tls.cert}"
        return ("Is the router running with TLS there, does it trust this session's CA and accept its "
                f"certificate ({who}; a mutual-TLS router refuses sessions without one)?")
    return f"Is the router running (cnlu-router --listen {DEFAULT_ENDPOINT})?"


def alive_names(session, service: str, timeout: float = 1.0) -> list[str]:
    """Names of the services whose liveliness token ``<service>/<name>/alive`` is up
    (``service`` is ``nlu`` or ``perception``: :data:`shared.keyspace.NLU`,
    :data:`shared.keyspace.PERCEPTION`), sorted."""
    names = set()
    for r in session.liveliness().get(alive_selector(service), timeout=timeout):
        if r.ok is not None:
            name = parse_alive_key(r.ok.key_expr)
            if name is not None:
                names.add(name)
    return sorted(names)


class RouterCheck:
    """Whether a session's router, which answered its ping once, still answers it: after a router hung
    past the link lease, a session can stay linked and get no reply to anything (no robot, no store, no
    ping) while new sessions get everything (issue 29, ``benchmarks/bench_restart.py --freeze``, zenoh
    #2806). What such a session sees is not true of the robot: its services say ``connection_lost``,
    not "robot absent" or an empty store. The first ping is asked in the background at start."""

    def __init__(self, session):
        self.session = session
        self.answered = threading.Event()  # its router (a cnlu-router) has answered this session's ping
        threading.Thread(target=self._first_ping, daemon=True, name="router-ping").start()

    def _first_ping(self) -> None:
        try:
            if router_answers(self.session):
                self.answered.set()
        except Exception:  # noqa: BLE001 - the session closed first: nothing to remember
            pass

    def stale(self) -> bool:
        """Linked to its router, which answered before and answers nothing now."""
        return (self.answered.is_set() and connected_routers(self.session) > 0
                and not router_answers(self.session, timeout=1.0, window=0.0))


def connected_routers(session) -> int:
    """How many routers this (client) session is linked to right now (0: the connection is lost)."""
    try:
        return len(list(session.info.routers_zid()))
    except Exception:
        return 0
