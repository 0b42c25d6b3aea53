"""The secure deployment across hosts (network namespaces), with the REAL services: both routers
on mutual TLS with the deployment's access control (deploy/acl/access-control.json5), the robot
router under its own identity (robot-router-husky1) on a TLS uplink, the robot agent, the
perception worker, the NLU service and the instruction client each with its own certificate
(``--tls-cert/--tls-key/--tls-ca``). Rogue clients — no certificate, another CA's, a name the
access control does not know, and granted nodes that may not command — try to move the robot,
read its observations and forge liveliness; the robot's own status reports say what it
executed. Skipped unless root with ``ip netns``."""

import itertools
import json
import os
import sys
import time

import pytest

from deploy.netns import ROOT, NetnsError, Topology, netns_available

_why = netns_available()
pytestmark = [pytest.mark.multihost, pytest.mark.skipif(_why is not None, reason=_why or "")]
PY = sys.executable
_ids = itertools.count()
ACL = ROOT / "deploy" / "acl" / "access-control.json5"


def probe(*args: str) -> list[str]:
    return [PY, "-m", "deploy.probe", *args]


@pytest.fixture
def topo():
    with Topology(f"s{os.getpid() % 100000}{next(_ids)}") as t:
        yield t


@pytest.fixture
def pki(tmp_path):
    from deploy.tls.certs import generate

    certs = generate(
        tmp_path / "certs",
        [
            "base-router:10.77.1.2,10.77.2.1,10.77.3.1",
            "robot-router-husky1:127.0.0.1",
            "nlu",
            "perception-worker-w1",  # worker w1's own identity (deploy/acl.py)
            "robot-husky1",
            "instruct-client",
            "intruder",
        ],
    )
    other = generate(tmp_path / "other-ca", ["nlu", "instruct-client"])
    return certs, other


def _tls(certs, name) -> list[str]:
    return [
        "--tls-cert",
        str(certs / f"{name}.pem"),
        "--tls-key",
        str(certs / f"{name}.key"),
        "--tls-ca",
        str(certs / "ca.pem"),
    ]


def _last_event(p, name):
    ev = p.events(name)
    assert ev, f"{p.host}: no {name!r} event: {p.stdout[-400:]} {p.stderr[-800:]}"
    return ev[-1]


@pytest.mark.timeout(240)
def test_rogue_clients_cannot_move_the_robot_read_it_or_forge_liveliness(topo, pki, tmp_path):
    certs, other = pki
    tls_dir = ["--tls-dir", str(certs), "--acl", str(ACL)]
    topo.start_routers(
        ["--listen", "tls/0.0.0.0:7447", *tls_dir, "--tls-name", "base-router"],
        [
            "--listen",
            "tls/127.0.0.1:7447",
            "--connect",
            "tls/10.77.1.2:7447",
            *tls_dir,
            "--tls-name",
            "robot-router-husky1",
        ],
    )
    ep = {h: topo.router_endpoint(h, "tls") for h in ("robot", "compute", "client")}
    oracle = tmp_path / "oracle.json"
    oracle.write_text("{}")
    agent = topo.spawn(
        "robot",
        [
            PY,
            "-m",
            "robot_agent.cli",
            "sim",
            "--site",
            "site1",
            "--record",
            str(tmp_path / "husky1.mcap"),
            "--truth-labels",
            "--rate",
            "1",
            "--connect",
            ep["robot"],
            *_tls(certs, "robot-husky1"),
        ],
    )
    worker = topo.spawn(
        "compute",
        [
            PY,
            "-m",
            "perception_worker.cli",
            "serve",
            "--name",
            "w1",
            "--connect",
            ep["compute"],
            "--detector",
            f"oracle:{oracle}",
            "--processes",
            "0",
            "--robot-timeout",
            "2",
            *_tls(certs, "perception-worker-w1"),
        ],
    )
    nlu = topo.spawn(
        "compute",
        [PY, "-m", "nlu_server.cli", "serve", "--name", "nlu1", "--connect", ep["compute"], *_tls(certs, "nlu")],
    )
    status = topo.spawn(
        "compute",
        probe(
            "sub",
            "robots/husky1/status",
            "--connect",
            ep["compute"],
            "--show",
            "--count",
            "100000",
            "--timeout",
            "200",
            "--tls-dir",
            str(certs),
            "--tls-name",
            "nlu",
        ),
    )
    for p, what in ((agent, "robot agent"), (worker, "perception worker")):
        p.wait_for("READY", 150, what)
    try:
        nlu.wait_for("READY", 150, "NLU service")
        nlu_ok = True
    except NetnsError:
        # the NLU models are another part's (retrained while this runs?): the security checks below
        # do not need the service; only the instruction client's part is left out, and said so
        if "retrain" not in nlu.stderr and "ModelsMissing" not in nlu.stderr:
            raise
        nlu_ok = False
        print(f"NOTE: NLU service not started (models): {nlu.stderr.strip().splitlines()[-1][:200]}")
    status.wait_for('"ready"', 30, "status watcher")
    if nlu_ok:
        _instruction_client_is_served_and_an_unknown_name_is_told_access_denied(topo, ep, certs)
    # the rogues, all at once, each holding its forged tokens while the control looks
    rogues = {
        "no-certificate": ("client", [], {"CNLU_TLS_CA": str(certs / "ca.pem")}),
        "other-ca": ("client", ["--tls-dir", str(other), "--tls-name", "instruct-client"], {}),
        "unknown-name": ("client", ["--tls-dir", str(certs), "--tls-name", "intruder"], {}),
        "instruct-client": ("client", ["--tls-dir", str(certs), "--tls-name", "instruct-client"], {}),
        "perception-worker": ("compute", ["--tls-dir", str(certs), "--tls-name", "perception-worker-w1"], {}),
        "robot-router-key": ("client", ["--tls-dir", str(certs), "--tls-name", "robot-router-husky1"], {}),
    }
    procs = {
        case: topo.spawn(host, probe("attack", "--connect", ep[host], "--label", case, "--listen", "6", *args), env=env)
        for case, (host, args, env) in rogues.items()
    }
    for case, p in procs.items():
        deadline = time.monotonic() + 40
        while not (p.events("ready") or p.events("attack")):
            assert time.monotonic() < deadline and p.returncode in (None, 0), f"{case}: {p.stderr[-800:]}"
            time.sleep(0.1)
    control = topo.run(
        "compute",
        probe(
            "attack",
            "--connect",
            ep["compute"],
            "--label",
            "nlu",
            "--listen",
            "4",
            "--no-forge",
            "--tls-dir",
            str(certs),
            "--tls-name",
            "nlu",
        ),
        timeout=60,
    )
    client_view = topo.run(
        "client",
        probe(
            "attack",
            "--connect",
            ep["client"],
            "--label",
            "client-view",
            "--listen",
            "0.5",
            "--no-forge",
            "--tls-dir",
            str(certs),
            "--tls-name",
            "instruct-client",
        ),
        timeout=60,
    )
    assert control.returncode == 0 and client_view.returncode == 0, control.stderr[-800:] + client_view.stderr[-800:]
    ctl, cview = _last_event(control, "attack"), _last_event(client_view, "attack")
    results = {}
    for case, p in procs.items():
        assert p.wait(40) == 0, f"{case} exited {p.returncode}: {p.stderr[-800:]}"
        results[case] = _last_event(p, "attack")

    # what the robot executed: its status reports (read as the NLU service)
    deadline, states = time.monotonic() + 30, {}
    while time.monotonic() < deadline:
        states = {}
        for e in status.events("sample"):
            m = e.get("message") or {}
            states.setdefault(m.get("command_id"), []).append(m.get("state"))
        if "arrived" in states.get(ctl["cmd_id"], []) or "failed" in states.get(ctl["cmd_id"], []):
            break
        time.sleep(0.3)
    rogue_ids = {r["cmd_id"] for r in results.values() if r["cmd_id"]}
    assert not rogue_ids & set(states), f"a rogue command reached the robot: {rogue_ids & set(states)}"
    assert "accepted" in states.get(ctl["cmd_id"], []) and "arrived" in states[ctl["cmd_id"]], states  # the robot moved
    # the control (the NLU service's identity) reads the robot and sees only the true liveliness tokens
    assert ctl["session"] == "opened" and ctl["obs_replies"] > 0 and ctl["samples"] > 0, ctl
    assert "robots/husky1/alive" in ctl["alive_seen"] and "perception/w1/alive" in ctl["alive_seen"], ctl
    assert ("nlu/nlu1/alive" in cview["alive_seen"]) == nlu_ok, cview  # the client finds the NLU service ...
    assert not [k for k in ctl["alive_seen"] + cview["alive_seen"] if "forged" in k], (ctl, cview)  # ... not the forged
    # no certificate / another CA: no session at all; an unknown name: a session that gets nothing;
    # granted nodes get what their role allows and no more (a worker reads observations, the client
    # follows the status, a stolen robot key reads that robot's own keys), and none commands (above)
    assert results["no-certificate"]["session"] == "refused" and results["other-ca"]["session"] == "refused"
    r = results["unknown-name"]
    assert r["session"] == "opened" and r["obs_replies"] == 0 and r["samples"] == 0, r
    r = results["instruct-client"]
    assert r["obs_replies"] == 0 and set(r["sample_keys"]) <= {"robots/husky1/status"}, r
    r = results["perception-worker"]
    assert r["obs_replies"] > 0 and r["samples"] == 0, r

    table = {
        case: (
            "no session (TLS refused)"
            if r["session"] == "refused"
            else f"session; command not executed; {r['obs_replies']} observations, {r['samples']} samples read; "
            "forged tokens unseen"
        )
        for case, r in results.items()
    }
    print("refusals: " + json.dumps(table, indent=1))


def _instruction_client_is_served_and_an_unknown_name_is_told_access_denied(topo, ep, certs) -> None:
    # the real instruction client, granted, is answered through both ACL'd routers (a result or "no match"),
    # once the robot has recorded frames (before that, 0 objects is all there is to say)
    deadline = time.monotonic() + 90
    while True:
        ins = topo.run(
            "client",
            [
                PY,
                "-m",
                "nlu_server.instruct_cli",
                "go to the nearest cup in the kitchen",
                "--robot",
                "husky1",
                "--mode",
                "b",
                "--dry-run",
                "--json",
                "--timeout",
                "20",
                "--connect",
                ep["client"],
                *_tls(certs, "instruct-client"),
            ],
            timeout=90,
        )
        doc = json.loads(ins.lines[-1])
        if doc.get("frames", 0) > 0 or "error" in doc or time.monotonic() > deadline:
            break
        time.sleep(3)
    # a command, or "no match" only from a whole world model of the store's frames (issue 29: exit 1 from
    # a model of 0 frames, or of fewer than the store had, is a failure that looks like an answer)
    answered = ins.returncode == 0 or (ins.returncode == 1 and doc.get("frames", 0) > 0
                                       and doc.get("frames_missing", 0) == 0)
    assert answered and doc["robot"] == "husky1" and "error" not in doc, (
        ins.returncode,
        {k: doc.get(k) for k in ("no_match", "code", "frames", "frames_missing", "world_model_size", "warnings")},
        ins.stderr[-600:],
    )
    # ... and the same client without a granted name is told "access denied" (exit 4), not "no service"
    denied = topo.run(
        "client",
        [
            PY,
            "-m",
            "nlu_server.instruct_cli",
            "go to the cup",
            "--robot",
            "husky1",
            "--json",
            "--connect",
            ep["client"],
            *_tls(certs, "intruder"),
        ],
        timeout=60,
    )
    assert denied.returncode == 4 and json.loads(denied.lines[-1])["error"] == "access_denied", denied.stdout
