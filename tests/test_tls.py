"""TLS for routers and clients: generated certificates, mutual authentication, a TLS link
between two routers. Real routers (``cnlu-router`` child processes) on loopback."""
import json
import threading
import time

import pytest

zenoh = pytest.importorskip("zenoh")
pytest.importorskip("cryptography")

from cryptography import x509  # noqa: E402
from cryptography.hazmat.primitives.asymmetric import ec  # noqa: E402
from cryptography.x509.oid import NameOID  # noqa: E402

from experiments.launch import RouterProcess, free_port  # noqa: E402
from deploy.tls.certs import common_name, generate  # noqa: E402
from deploy.tls.settings import apply_tls, client_config_text  # noqa: E402
from shared.zenoh_config import session_config  # noqa: E402

NODES = ["base-router", "robot-router", "nlu", "robot-husky1"]


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    return generate(tmp_path_factory.mktemp("tls"), NODES)


@pytest.fixture(scope="module")
def other_ca(tmp_path_factory):
    """Certificates with the same names from a CA the routers do not trust."""
    return generate(tmp_path_factory.mktemp("tls-other"), ["nlu"])


def _session(endpoint, cert_dir=None, name=None, mtls=True, timeout_ms=1500):
    conf = session_config(endpoint, connect_timeout_ms=timeout_ms)
    if cert_dir:
        apply_tls(conf, cert_dir, name, mtls)
    return zenoh.open(conf)


def _roundtrip(pub_sess, sub_sess, key="tls/check", n=3, wait=5.0) -> list[bytes]:
    got, ev = [], threading.Event()

    def on(s):
        got.append(s.payload.to_bytes())
        if len(got) >= n:
            ev.set()

    sub = sub_sess.declare_subscriber(key, on)
    time.sleep(0.3)
    for i in range(n):
        pub_sess.put(key, f"m{i}".encode())
    ev.wait(wait)
    sub.undeclare()
    return got


def test_certificates_are_signed_by_the_ca_and_name_the_node(certs):
    ca = x509.load_pem_x509_certificate((certs / "ca.pem").read_bytes())
    for name in NODES:
        cert = x509.load_pem_x509_certificate((certs / f"{name}.pem").read_bytes())
        assert common_name(certs / f"{name}.pem") == name
        assert cert.issuer == ca.subject
        ca.public_key().verify(cert.signature, cert.tbs_certificate_bytes, ec.ECDSA(cert.signature_hash_algorithm))
        sans = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert "localhost" in sans.get_values_for_type(x509.DNSName)
        assert (certs / f"{name}.key").stat().st_mode & 0o077 == 0  # private keys are private
    assert ca.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == "cnlu test CA"


@pytest.fixture(scope="module")
def tls_router(certs):
    ep = f"tls/127.0.0.1:{free_port()}"
    with RouterProcess(["--listen", ep, "--no-shm", "--tls-dir", str(certs), "--tls-name", "base-router", "--mtls"]):
        yield ep


def test_clients_with_certificates_talk_through_a_mutual_tls_router(tls_router, certs):
    with _session(tls_router, certs, "nlu") as a, _session(tls_router, certs, "robot-husky1") as b:
        assert _roundtrip(a, b) == [b"m0", b"m1", b"m2"]


def test_client_with_a_certificate_from_another_ca_is_refused(tls_router, other_ca):
    with pytest.raises(Exception):
        _session(tls_router, other_ca, "nlu").close()


def test_client_without_a_certificate_is_refused_when_mtls_is_on(tls_router, certs, tmp_path):
    # trusts the CA but presents no certificate of its own
    conf = session_config(tls_router, connect_timeout_ms=1500)
    conf.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(certs / "ca.pem")))
    with pytest.raises(Exception):
        zenoh.open(conf).close()


def test_plain_tcp_client_cannot_use_a_tls_endpoint(tls_router):
    with pytest.raises(Exception):
        _session(tls_router.replace("tls/", "tcp/")).close()


def test_router_to_router_link_over_tls(certs):
    """The robot router dials the base router over TLS (the robot uplink); data crosses it."""
    base_ep, robot_ep = f"tls/127.0.0.1:{free_port()}", f"tls/127.0.0.1:{free_port()}"
    with RouterProcess(["--listen", base_ep, "--no-shm", "--tls-dir", str(certs), "--tls-name", "base-router"]), \
         RouterProcess(["--listen", robot_ep, "--connect", base_ep, "--no-shm", "--tls-dir", str(certs), "--tls-name", "robot-router"]):
        with _session(base_ep, certs, "nlu") as base_side, _session(robot_ep, certs, "robot-husky1") as robot_side:
            got = []
            for _ in range(20):  # the inter-router link comes up asynchronously
                got = _roundtrip(base_side, robot_side, key="robots/husky1/cmd", n=1, wait=0.5)
                if got:
                    break
            assert got == [b"m0"]


def test_client_config_file_is_a_loadable_zenoh_config(certs, tmp_path, tls_router):
    f = tmp_path / "nlu-tls.json5"
    f.write_text(client_config_text(certs, "nlu", tls_router))
    conf = zenoh.Config.from_file(str(f))
    assert json.loads(conf.get_json("transport/link/tls/enable_mtls")) is True
    with zenoh.open(conf) as s, _session(tls_router, certs, "robot-husky1") as other:
        assert _roundtrip(s, other, n=1) == [b"m0"]
