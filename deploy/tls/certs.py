"""Test certificates for TLS between routers and clients: one CA, one certificate per node.

Every certificate is signed by the CA and carries its node name as common name (the ACL's
``cert_common_names`` match on it). Each carries only what its role needs: a router's
(a name containing ``router``) is valid as server and as client certificate, so one file serves
its listener and its link to another router, and its subject alternative names list the host
names and IP addresses it is reached at (Zenoh checks them when it connects); every other
node's is a client certificate only, with no names to be reached at, so a stolen service key
cannot pose as a router. ``localhost``/``127.0.0.1`` are added only when asked (``--local``, or
as SANs of one node: a robot router listening on loopback is ``robot-router-husky1:127.0.0.1``).
Keys are generated at run time into a directory of your choice: never commit them.

    python -m deploy.tls.certs /tmp/cnlu-tls --node base-router:10.77.1.2,10.77.2.1 --node nlu --worker w1 --worker w2

``--worker W`` issues worker ``W``'s own identity, ``perception-worker-W``: the access control
(deploy/acl.py) lets it serve only ``perception/W/...`` and the worker takes its name from it.
"""
from __future__ import annotations

import datetime as dt
import ipaddress
from pathlib import Path
from typing import Annotated

import typer
from pydantic import BaseModel, Field

from shared.identity import certificate_name, worker_cn

app = typer.Typer(add_completion=False, help=__doc__)

CA_NAME = "ca"
LOCAL_SANS = ("localhost", "127.0.0.1")


class NodeCert(BaseModel):
    """One node: its common name and where it is reached (DNS names or IP addresses; a router's only)."""
    name: str = Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.\-]*$")
    sans: list[str] = []

    @property
    def is_router(self) -> bool:
        """Routers listen (server certificate); every other node only connects (client certificate)."""
        return "router" in self.name

    @classmethod
    def parse(cls, spec: str) -> "NodeCert":
        name, _, rest = spec.partition(":")
        return cls(name=name, sans=[s for s in rest.split(",") if s])


def _key():
    from cryptography.hazmat.primitives.asymmetric import ec
    return ec.generate_private_key(ec.SECP256R1())


def _write(path: Path, data: bytes, private: bool = False) -> None:
    path.write_bytes(data)
    if private:
        path.chmod(0o600)


def _pem_key(key) -> bytes:
    from cryptography.hazmat.primitives import serialization
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _alt_names(sans: list[str]):
    from cryptography import x509
    out = []
    for s in dict.fromkeys(sans):
        try:
            out.append(x509.IPAddress(ipaddress.ip_address(s)))
        except ValueError:
            out.append(x509.DNSName(s))
    return out


def make_ca(out: Path, days: int = 7):
    """Create ``ca.pem`` / ``ca.key`` in ``out``; returns (certificate, key)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.x509.oid import NameOID

    key = _key()
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "cnlu test CA")])
    now = dt.datetime.now(dt.timezone.utc)
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5)).not_valid_after(now + dt.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                         content_commitment=False, key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
            .sign(key, hashes.SHA256()))
    _write(out / f"{CA_NAME}.pem", cert.public_bytes(serialization.Encoding.PEM))
    _write(out / f"{CA_NAME}.key", _pem_key(key), private=True)
    return cert, key


def issue(out: Path, node: NodeCert, ca_cert, ca_key, days: int = 7, local: bool = False) -> Path:
    """Write ``<name>.pem`` (certificate) and ``<name>.key`` (private key) signed by the CA;
    ``local``: a router's certificate also names ``localhost`` and ``127.0.0.1``."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    key = _key()
    now = dt.datetime.now(dt.timezone.utc)
    builder = (x509.CertificateBuilder()
               .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, node.name)]))
               .issuer_name(ca_cert.subject).public_key(key.public_key())
               .serial_number(x509.random_serial_number())
               .not_valid_before(now - dt.timedelta(minutes=5)).not_valid_after(now + dt.timedelta(days=days))
               .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True))
    if node.is_router:
        sans = [*node.sans, *(LOCAL_SANS if local else ())]
        if sans:
            builder = builder.add_extension(x509.SubjectAlternativeName(_alt_names(sans)), critical=False)
        usage = [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
    else:
        if node.sans:
            raise ValueError(f"{node.name} is a client certificate: it is reached at no address (only routers listen)")
        usage = [ExtendedKeyUsageOID.CLIENT_AUTH]
    cert = builder.add_extension(x509.ExtendedKeyUsage(usage), critical=False).sign(ca_key, hashes.SHA256())
    _write(out / f"{node.name}.pem", cert.public_bytes(serialization.Encoding.PEM))
    _write(out / f"{node.name}.key", _pem_key(key), private=True)
    return out / f"{node.name}.pem"


def generate(out: Path | str, nodes: list[NodeCert | str], days: int = 7, local: bool = False) -> Path:
    """A fresh CA plus one certificate per node in ``out`` (created if missing); ``local``: the
    routers' certificates also name ``localhost``/``127.0.0.1`` (routers on one machine, tests)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ca_cert, ca_key = make_ca(out, days)
    for n in nodes:
        issue(out, n if isinstance(n, NodeCert) else NodeCert.parse(n), ca_cert, ca_key, days, local)
    return out


def common_name(cert_file: Path | str) -> str:
    return certificate_name(cert_file)


@app.command()
def main(
    out: Annotated[Path, typer.Argument(help="directory to write ca.pem, ca.key and <name>.pem/.key into")],
    node: Annotated[list[str], typer.Option("--node", "-n", help="NAME[:SAN,SAN...] (repeatable), e.g. base-router:10.77.1.2")] = [],
    days: Annotated[int, typer.Option(help="validity in days")] = 7,
    local: Annotated[bool, typer.Option("--local", help="routers' certificates also name localhost and 127.0.0.1")] = False,
    worker: Annotated[list[str], typer.Option("--worker", "-w", help="a perception worker's own identity: "
                                              "perception-worker-<NAME> (repeatable)")] = [],
) -> None:
    """Generate a test CA and one certificate per node."""
    nodes = [NodeCert.parse(n) for n in [*node, *map(worker_cn, worker)]]
    generate(out, nodes, days, local)
    typer.echo(f"CA and {len(nodes)} certificate(s) in {out}: " + ", ".join(n.name for n in nodes))


if __name__ == "__main__":
    app()
