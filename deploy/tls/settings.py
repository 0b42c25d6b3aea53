"""Zenoh 1.x TLS settings for a node whose certificates live in one directory
(``ca.pem``, ``<name>.pem``, ``<name>.key``, as written by :mod:`deploy.tls.certs`).

The same certificate is used to listen (routers) and to connect (routers linking to another
router, clients), so one set of keys covers the inter-router link and the clients.
``mtls=True`` makes a listener demand a client certificate signed by the CA, and is what lets
the access-control rules recognise a node by its certificate's common name.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

TLS = "transport/link/tls"


def tls_settings(cert_dir: Path | str, name: str, mtls: bool = True) -> dict[str, Any]:
    """Config keys → values (insert each with ``Config.insert_json5``)."""
    d = Path(cert_dir).resolve()
    cert, key, ca = d / f"{name}.pem", d / f"{name}.key", d / "ca.pem"
    for f in (cert, key, ca):
        if not f.is_file():
            raise FileNotFoundError(f"TLS file {f} is missing (generate it with python -m deploy.tls.certs)")
    return {
        f"{TLS}/root_ca_certificate": str(ca),
        f"{TLS}/listen_certificate": str(cert),
        f"{TLS}/listen_private_key": str(key),
        f"{TLS}/connect_certificate": str(cert),
        f"{TLS}/connect_private_key": str(key),
        f"{TLS}/enable_mtls": mtls,
        f"{TLS}/verify_name_on_connect": True,
    }


def apply_tls(conf, cert_dir: Path | str, name: str, mtls: bool = True):
    """Insert the TLS settings into a ``zenoh.Config``; returns it."""
    for k, v in tls_settings(cert_dir, name, mtls).items():
        conf.insert_json5(k, json.dumps(v))
    return conf


def client_config_text(cert_dir: Path | str, name: str, connect: str, mtls: bool = True) -> str:
    """A complete client config (JSON, which JSON5 readers accept) for a service behind a TLS router."""
    tls: dict[str, Any] = {}
    for k, v in tls_settings(cert_dir, name, mtls).items():
        tls[k.rsplit("/", 1)[1]] = v
    conf = {
        "mode": "client",
        "connect": {"endpoints": [connect], "timeout_ms": 5000, "exit_on_failure": True},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"shared_memory": {"enabled": False}, "link": {"tls": tls}},
    }
    return json.dumps(conf, indent=2)
