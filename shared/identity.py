"""Who sent a message: the name in its key, never the name in its payload.

The access control (``deploy/acl.py``) guards keys: only robot ``r``'s certificates may write
``robots/r/**``, only workers serve ``perception/*/build``. What a payload says about itself
is not guarded, so every service takes the robot's (the worker's, the NLU service's) name from
the key a sample, reply or token came on, and refuses a payload that names anyone else:
``robot-husky2``'s key publishing ``Pose{robot: "husky1"}`` on ``robots/husky2/pose`` is a
forgery, not husky1's pose.

    robot = sender(sample.key_expr, ROBOTS, m.robot, "pose")   # raises ForgedName, logged

A perception worker has its own identity too: the certificate ``perception-worker-<w>`` (made by
``python -m deploy.tls.certs --worker w``), which the access control lets serve, announce and
show only ``perception/<w>/...`` (deploy/acl.py). The worker takes its name from that
certificate (:func:`worker_name`), so what it serves is what its key is granted.
"""
from __future__ import annotations

import logging
from pathlib import Path

from shared.errors import CodedError

log = logging.getLogger("cnlu.identity")

CODE = "identity_mismatch"


class ForgedName(CodedError):
    """A payload names another robot (worker, service) than the key it came on."""

    def __init__(self, message: str):
        super().__init__(CODE, message)


def key_name(key, root: str) -> str | None:
    """The name chunk of ``<root>/<name>/...`` (None when ``key`` is not under ``root``)."""
    parts = str(key).split("/")
    return parts[1] if len(parts) >= 2 and parts[0] == root and parts[1] else None


def sender(key, root: str, claimed: str | None, what: str) -> str:
    """The name ``key`` was sent under (``<root>/<name>/...``); :class:`ForgedName` (and a warning
    in the log) when the payload's own name ``claimed`` is another one, or the key is not
    under ``root``. ``claimed`` None or empty: the payload names nobody (nothing to disagree)."""
    name = key_name(key, root)
    if name is None:
        raise _refused(f"refusing a {what} on {key}: not a {root}/<name>/... key")
    if claimed and claimed != name:
        raise _refused(f"refusing a {what} on {key}: its payload names {claimed!r}, its key {name!r} "
                       "(the key is what the access control guards)")
    return name


def same_name(expected: str, claimed: str | None, what: str, where: str) -> None:
    """:class:`ForgedName` (logged) when a reply's payload names another one than it was asked for."""
    if claimed and claimed != expected:
        raise _refused(f"refusing a {what} from {where}: it names {claimed!r}, it was asked for {expected!r}")


def _refused(message: str) -> ForgedName:
    log.warning("%s", message)
    return ForgedName(message)


WORKER_CN_PREFIX = "perception-worker-"  # a worker's own certificate: perception-worker-<worker name>


def worker_cn(worker: str) -> str:
    """The certificate name of worker ``worker``'s own identity."""
    from shared.keyspace import check_chunk

    return WORKER_CN_PREFIX + check_chunk(worker, "worker name")


def worker_of_cn(cn: str) -> str | None:
    """The worker a certificate name is the identity of (``None``: no single worker's)."""
    name = cn.removeprefix(WORKER_CN_PREFIX) if cn.startswith(WORKER_CN_PREFIX) else ""
    return name or None


def certificate_name(cert_file: Path | str) -> str:
    """The common name of a PEM certificate (what the routers' access control knows a node by)."""
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    cert = x509.load_pem_x509_certificate(Path(cert_file).read_bytes())
    names = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    return str(names[0].value) if names else ""


DEFAULT_WORKER = "w1"


def worker_name(requested: str | None, cert_file: Path | str | None) -> str:
    """The name a worker serves under: its certificate's (``perception-worker-<w>``: ``w``), else
    ``requested`` (or :data:`DEFAULT_WORKER`). :class:`ForgedName` when ``requested`` is another
    worker than its certificate: it would serve keys its key is not granted."""
    own = worker_of_cn(certificate_name(cert_file)) if cert_file is not None else None
    if own is not None and requested is not None and requested != own:
        raise _refused(f"this worker's certificate {cert_file} is worker {own!r}'s identity, but --name asks for "
                       f"{requested!r}: the access control lets it serve only perception/{own}/...")
    return own or requested or DEFAULT_WORKER
