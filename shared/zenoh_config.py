"""Zenoh session configuration with the project's hygiene rules: multicast scouting off,
client mode behind a router, a connect timeout so a client whose router is down fails with a
clear error, optional shared memory off. :data:`DEFAULT_ENDPOINT` is where every command line
looks for (or starts) the router unless told otherwise."""
from __future__ import annotations

import json
from pathlib import Path

from shared.keyspace import alive_selector, parse_alive_key

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


class ZenohConfigError(RuntimeError):
    pass


def session_config(connect: str | list[str] | None = DEFAULT_ENDPOINT, mode: str = "client",
                   listen: str | list[str] | None = None, config_file: str | Path | None = None,
                   connect_timeout_ms: int = 5000, shm: bool = False):
    """Build a ``zenoh.Config``. ``connect=None`` with ``mode='peer'`` gives a standalone session."""
    import zenoh

    conf = zenoh.Config.from_file(str(config_file)) if config_file else zenoh.Config()

    def ins(key: str, value) -> None:
        conf.insert_json5(key, json.dumps(value))

    ins("mode", mode)
    ins("scouting/multicast/enabled", False)
    ins("scouting/gossip/enabled", mode != "client")
    if connect:
        eps = [connect] if isinstance(connect, str) else list(connect)
        ins("connect/endpoints", eps)
        ins("connect/timeout_ms", connect_timeout_ms)
        ins("connect/exit_on_failure", True)
    if listen:
        ins("listen/endpoints", [listen] if isinstance(listen, str) else list(listen))
    elif mode == "peer" and not connect:
        ins("listen/endpoints", [])
    ins("transport/shared_memory/enabled", shm)
    return conf


def open_session(connect: str | list[str] | None = DEFAULT_ENDPOINT, **kw):
    """Open a session; raise :class:`ZenohConfigError` with a clear message when the router is unreachable."""
    import zenoh

    mode = kw.pop("mode", "client" if connect else "peer")
    try:
        return zenoh.open(session_config(connect, mode=mode, **kw))
    except Exception as e:
        where = connect if connect else "(standalone)"
        raise ZenohConfigError(f"cannot open a Zenoh session to {where}: {e}. Is the router running "
                               f"(cnlu-router --listen {DEFAULT_ENDPOINT})?") from None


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
