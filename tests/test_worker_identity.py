"""Per-worker identities (issue 29): worker ``w`` has its own certificate ``perception-worker-<w>``
(``python -m deploy.tls.certs --worker w``), the access control lets it serve, announce and show
only ``perception/<w>/...``, and the worker takes its name from that certificate. Two worker
certificates through a real TLS + ACL ``cnlu-router``: worker w1's key cannot act as w2."""
import subprocess
import sys
import time
from pathlib import Path

import pytest

zenoh = pytest.importorskip("zenoh")
pytest.importorskip("cryptography")

from deploy.acl import AclPlan, config_text
from deploy.tls.certs import generate
from experiments.launch import RouterProcess, child_env, free_port
from shared.identity import ForgedName, worker_cn, worker_name
from shared.zenoh_config import TlsFiles, open_session

ROOT = Path(__file__).resolve().parent.parent
SETTLE = 0.5


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    return generate(tmp_path_factory.mktemp("workers"), ["base-router", "nlu", "robot-husky1", worker_cn("w1"),
                                                         worker_cn("w2")], local=True)


@pytest.fixture(scope="module")
def router(certs, tmp_path_factory):
    acl = tmp_path_factory.mktemp("acl") / "acl.json5"
    acl.write_text(config_text(AclPlan(robots=["husky1"], worker_names=["w1", "w2"])))
    ep = f"tls/127.0.0.1:{free_port()}"
    with RouterProcess(["--listen", ep, "--no-shm", "--tls-dir", str(certs), "--tls-name", "base-router", "--acl",
                        str(acl)]):
        yield ep


def _session(ep, certs, name):
    return open_session(ep, tls=TlsFiles.from_dir(certs, name))


def test_a_worker_key_serves_announces_and_shows_only_its_own_name(router, certs):
    """Fails when the access control lets one worker certificate use another worker's keys (e.g.
    a shared grant on perception/*/build): w1's forged w2 replies, token or building view get through."""
    with _session(router, certs, worker_cn("w1")) as w1, _session(router, certs, worker_cn("w2")) as w2, \
            _session(router, certs, "nlu") as nlu, _session(router, certs, "robot-husky1") as robot:
        w1.declare_queryable("perception/w1/build", lambda q: q.reply("perception/w1/build", b"w1"))
        w1.declare_queryable("perception/w2/build", lambda q: q.reply("perception/w2/build", b"w1 as w2"))
        w2.declare_queryable("perception/w2/build", lambda q: q.reply("perception/w2/build", b"w2"))
        tokens = [w1.liveliness().declare_token("perception/w1/alive"),
                  w1.liveliness().declare_token("perception/w2/alive")]  # kept: a dropped token is undeclared
        seen = []
        robot.declare_subscriber("perception/*/building/husky1", lambda s: seen.append(s.payload.to_bytes()))
        time.sleep(SETTLE)
        for who, key in ((b"w1", "perception/w1/building/husky1"), (b"w1 as w2", "perception/w2/building/husky1")):
            w1.put(key, who)
        time.sleep(SETTLE)

        def answers(key):
            return sorted(r.ok.payload.to_bytes() for r in nlu.get(key, timeout=2.0) if r.ok is not None)

        assert answers("perception/w1/build") == [b"w1"]
        assert answers("perception/w2/build") == [b"w2"], "worker w1's key served as w2"
        alive = [str(r.ok.key_expr) for r in nlu.liveliness().get("perception/*/alive", timeout=2.0) if r.ok]
        assert alive == ["perception/w1/alive"], f"worker w1's key announced: {alive}"
        assert len(tokens) == 2
        assert seen == [b"w1"], f"worker w1's key showed a model as w2: {seen}"


def test_the_worker_takes_its_name_from_its_certificate(certs):
    assert worker_name(None, certs / f"{worker_cn('w2')}.pem") == "w2"
    assert worker_name("w2", certs / f"{worker_cn('w2')}.pem") == "w2"
    assert worker_name("w7", certs / "nlu.pem") == "w7"  # a certificate of no single worker: the name asked for
    assert worker_name(None, None) == "w1"
    with pytest.raises(ForgedName) as e:
        worker_name("w1", certs / f"{worker_cn('w2')}.pem")
    assert e.value.code == "identity_mismatch"
    tls = TlsFiles.from_dir(certs, worker_cn("w2"))
    r = subprocess.run([sys.executable, "-m", "perception_worker.cli", "serve", "--name", "w1", "--tls-cert", str(tls.cert),
                        "--tls-key", str(tls.key), "--tls-ca", str(tls.ca), "--connect", "tls/127.0.0.1:9"],
                       cwd=ROOT, env=child_env(), capture_output=True, text=True, timeout=60, check=False)
    assert r.returncode == 2 and "worker 'w2'" in r.stderr, (r.returncode, r.stderr[-400:])


def test_the_certificate_tool_issues_a_worker_identity(tmp_path):
    r = subprocess.run([sys.executable, "-m", "deploy.tls.certs", str(tmp_path), "--worker", "w3"], cwd=ROOT,
                       env=child_env(), capture_output=True, text=True, timeout=60, check=False)
    assert r.returncode == 0, r.stderr
    assert worker_name(None, tmp_path / "perception-worker-w3.pem") == "w3"
