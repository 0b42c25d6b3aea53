"""Access control in the router (deploy/acl.py, deploy/acl/access-control.json5): plain Zenoh
sessions play the services' roles (NLU publisher, robot subscriber, instruction client, a
perception worker, an intruder), each identified by its certificate over mutual TLS, through
a real ``cnlu-router --acl`` child process. What is refused must never arrive."""
import threading
import time
from pathlib import Path

import pytest

zenoh = pytest.importorskip("zenoh")
pytest.importorskip("cryptography")

from deploy.acl import AclPlan, config_text
from deploy.tls.certs import generate
from experiments.launch import RouterProcess, free_port
from shared.zenoh_config import AccessDenied, TlsFiles, open_session, session_config

ROOT = Path(__file__).resolve().parent.parent
PLAN = AclPlan(robots=["husky1", "husky2"], workers=["perception-worker"], ros_domain=0, ros_nodes=["ros2-node"])
NAMES = ["base-router", "nlu", "robot-husky1", "robot-husky2", "instruct-client", "perception-worker", "intruder",
         "robot-router-husky1", "ros2-node"]
SETTLE = 0.4  # seconds for declarations to reach the router


def test_committed_acl_file_is_the_generated_one():
    assert (ROOT / "deploy/acl/access-control.json5").read_text() == config_text(AclPlan())


def test_committed_acl_file_is_a_valid_zenoh_access_control_config():
    conf = zenoh.Config.from_file(str(ROOT / "deploy/acl/access-control.json5"))
    c = zenoh.Config()
    c.insert_json5("access_control", conf.get_json("access_control"))  # validated by zenoh
    assert '"default_permission":"deny"' in c.get_json("access_control").replace(" ", "")


@pytest.fixture(scope="module")
def acl_router(tmp_path_factory):
    d = tmp_path_factory.mktemp("acl")
    certs = generate(d / "certs", NAMES, local=True)
    acl = d / "acl.json5"
    acl.write_text(config_text(PLAN))
    ep = f"tls/127.0.0.1:{free_port()}"
    with RouterProcess(["--listen", ep, "--no-shm", "--tls-dir", str(certs), "--tls-name", "base-router", "--acl", str(acl)]):
        sessions = {"_ep": ep, "_certs": certs, "_acl": acl}
        try:
            # "robot-husky1/writer": a second session with the robot's certificate, so that its puts
            # go through the router (a session delivers its own puts to its own subscribers locally)
            for sid in [*NAMES[1:], "robot-husky1/writer"]:
                conf = session_config(ep, tls=TlsFiles.from_dir(certs, sid.split("/")[0]))
                sessions[sid] = zenoh.open(conf)
            yield sessions
        finally:
            for s in sessions.values():
                if hasattr(s, "close"):
                    s.close()


class Inbox:
    def __init__(self, session, key):
        self.got: list[tuple[str, bytes]] = []
        self.sub = session.declare_subscriber(key, lambda s: self.got.append((str(s.key_expr), s.payload.to_bytes())))

    def close(self):
        self.sub.undeclare()


def _puts(sessions, key, writers, wait=0.8):
    for w in writers:
        sessions[w].put(key, w.split("/")[0].encode())
    time.sleep(wait)


def test_only_the_nlu_service_commands_the_robot(acl_router):
    s = acl_router
    inbox = Inbox(s["robot-husky1"], "robots/husky1/cmd")
    time.sleep(SETTLE)
    try:
        _puts(s, "robots/husky1/cmd", ["intruder", "instruct-client", "perception-worker", "robot-husky2", "robot-husky1/writer", "nlu"])
        assert [p for _, p in inbox.got] == [b"nlu"]
    finally:
        inbox.close()


def test_only_the_robot_writes_its_own_keys(acl_router):
    s = acl_router
    inbox = Inbox(s["nlu"], "robots/husky1/**")
    time.sleep(SETTLE)
    try:
        for key in ("robots/husky1/pose", "robots/husky1/status", "robots/husky1/live/kitchen/rgbd"):
            _puts(s, key, ["intruder", "instruct-client", "perception-worker", "robot-husky2", "robot-husky1"], wait=0.3)
        time.sleep(0.5)
        assert sorted(inbox.got) == sorted((k, b"robot-husky1") for k in (
            "robots/husky1/pose", "robots/husky1/status", "robots/husky1/live/kitchen/rgbd"))
    finally:
        inbox.close()


def _answered_keys(session, selector, timeout=1.5) -> list[str]:
    return sorted(str(r.ok.key_expr) for r in session.get(selector, timeout=timeout) if r.ok is not None)


def test_clients_may_only_query_the_instruct_queryable(acl_router):
    s = acl_router
    served = threading.Event()
    q_nlu = s["nlu"].declare_queryable("nlu/main/instruct", lambda q: (served.set(), q.reply("nlu/main/instruct", b"result")))
    q_obs = s["robot-husky1"].declare_queryable("robots/husky1/obs/**",
                                                lambda q: q.reply("robots/husky1/obs/kitchen/rgbd/000001", b"frame"))
    time.sleep(SETTLE)
    try:
        assert _answered_keys(s["instruct-client"], "nlu/main/instruct") == ["nlu/main/instruct"]
        assert served.is_set()
        # the same client may not read the robot's store, nor anything else
        assert _answered_keys(s["instruct-client"], "robots/husky1/obs/**") == []
        assert _answered_keys(s["intruder"], "nlu/main/instruct") == []
        # the NLU service and a perception worker may read the store
        assert _answered_keys(s["nlu"], "robots/husky1/obs/kitchen/**") == ["robots/husky1/obs/kitchen/rgbd/000001"]
        assert _answered_keys(s["perception-worker"], "robots/husky1/obs/**") == ["robots/husky1/obs/kitchen/rgbd/000001"]
    finally:
        q_nlu.undeclare()
        q_obs.undeclare()


def test_nobody_else_can_impersonate_a_service_queryable(acl_router):
    """An intruder's queryable on nlu/*/instruct is never declared into the router: no reply from it."""
    s = acl_router
    fake = s["intruder"].declare_queryable("nlu/evil/instruct", lambda q: q.reply("nlu/evil/instruct", b"forged"))
    fake_worker = s["instruct-client"].declare_queryable("perception/w9/build", lambda q: q.reply("perception/w9/build", b"forged"))
    time.sleep(SETTLE)
    try:
        assert _answered_keys(s["instruct-client"], "nlu/evil/instruct") == []
        assert _answered_keys(s["nlu"], "perception/w9/build") == []
    finally:
        fake.undeclare()
        fake_worker.undeclare()


def test_only_a_worker_announces_what_it_sees(acl_router):
    """perception/<w>/info (issue 27): the worker's answer reaches the NLU; a client's forged one does not,
    and a client cannot ask."""
    s = acl_router
    real = s["perception-worker"].declare_queryable("perception/w1/info", lambda q: q.reply("perception/w1/info", b"w1"))
    fake = s["instruct-client"].declare_queryable("perception/w9/info", lambda q: q.reply("perception/w9/info", b"forged"))
    time.sleep(SETTLE)
    try:
        assert _answered_keys(s["nlu"], "perception/*/info") == ["perception/w1/info"]
        assert _answered_keys(s["intruder"], "perception/*/info") == []
    finally:
        real.undeclare()
        fake.undeclare()


def test_a_stolen_robot_router_key_writes_only_that_robots_keys(acl_router):
    """Each robot router has its own identity (robot-router-<r>): a session holding husky1's router
    key may publish husky1's pose, but not husky2's, and commands no robot."""
    s = acl_router
    inbox = Inbox(s["nlu"], "robots/**")
    cmd_inbox = Inbox(s["robot-husky1"], "robots/*/cmd")
    time.sleep(SETTLE)
    try:
        stolen = s["robot-router-husky1"]
        for key in ("robots/husky1/pose", "robots/husky2/pose", "robots/husky2/status", "robots/husky1/cmd",
                    "robots/husky2/cmd"):
            stolen.put(key, b"stolen")
        time.sleep(0.8)
        assert [k for k, _ in inbox.got] == ["robots/husky1/pose"]
        assert cmd_inbox.got == []
    finally:
        inbox.close()
        cmd_inbox.close()


def test_a_robot_router_with_its_own_identity_links_and_carries_its_robot(acl_router):
    """The real link: a robot router named robot-router-husky1 dials the ACL'd base router; the
    NLU's command reaches the robot behind it, the robot's store answers the NLU's query, and
    the robot's liveliness token is seen."""
    s = acl_router
    certs, robot_ep = s["_certs"], f"tls/127.0.0.1:{free_port()}"
    with RouterProcess(["--listen", robot_ep, "--connect", s["_ep"], "--no-shm", "--tls-dir", str(certs),
                        "--tls-name", "robot-router-husky1", "--acl", str(s["_acl"])]):
        with open_session(robot_ep, tls=TlsFiles.from_dir(certs, "robot-husky1")) as robot:
            got: list[bytes] = []
            robot.declare_subscriber("robots/husky1/cmd", lambda x: got.append(x.payload.to_bytes()))
            robot.declare_queryable("robots/husky1/obs/**", lambda q: q.reply("robots/husky1/obs/kitchen/rgbd/000001", b"f"))
            token = robot.liveliness().declare_token("robots/husky1/alive")
            deadline = time.monotonic() + 10
            while not got and time.monotonic() < deadline:  # the router link comes up asynchronously
                s["nlu"].put("robots/husky1/cmd", b"go")
                time.sleep(0.3)
            assert got and got[0] == b"go"
            assert _answered_keys(s["nlu"], "robots/husky1/obs/**") == ["robots/husky1/obs/kitchen/rgbd/000001"]
            alive = [str(r.ok.key_expr) for r in s["nlu"].liveliness().get("robots/*/alive", timeout=1.5) if r.ok]
            assert alive == ["robots/husky1/alive"]
            token.undeclare()


def test_only_the_robots_agent_and_its_ros_nodes_use_the_ros_domain(acl_router):
    """--ros-domain 0: the robot's ROS 2 nodes publish their topics and tokens; the robot's agent reads them and
    hands nav2 a goal; nobody else (a client, the NLU, an intruder's name) reads a topic or sends a goal."""
    s = acl_router
    scans = {w: Inbox(s[w], "0/scan/**") for w in ("robot-husky1", "nlu", "instruct-client")}
    goals = Inbox(s["ros2-node"], "0/goal_pose/**")
    token = s["ros2-node"].liveliness().declare_token("@ros2_lv/0/zid/1/1/MP/%/%/robot/%scan/t/h/::,:,:,:,,")
    time.sleep(SETTLE)
    try:
        s["ros2-node"].put("0/scan/sensor_msgs::msg::dds_::LaserScan_/RIHS01_x", b"scan")
        for w in ("instruct-client", "nlu", "perception-worker", "robot-husky1/writer"):
            s[w].put("0/goal_pose/geometry_msgs::msg::dds_::PoseStamped_/RIHS01_y", w.split("/")[0].encode())
        time.sleep(0.8)
        assert [p for _, p in scans["robot-husky1"].got] == [b"scan"]
        assert scans["nlu"].got == [] and scans["instruct-client"].got == []
        assert [p for _, p in goals.got] == [b"robot-husky1"]
        seen = [str(r.ok.key_expr) for r in s["robot-husky1"].liveliness().get("@ros2_lv/0/**", timeout=1.5) if r.ok]
        assert len(seen) == 1
        assert [r for r in s["nlu"].liveliness().get("@ros2_lv/0/**", timeout=1.5) if r.ok] == []
        # /tf_static as rmw_zenoh publishes it (an advanced publisher's cache): the robot's agent joining
        # later gets it, the NLU does not
        from zenoh import ext

        conf = session_config(s["_ep"], tls=TlsFiles.from_dir(s["_certs"], "ros2-node"))
        conf.insert_json5("timestamping/enabled", "true")
        with zenoh.open(conf) as node:
            pub = ext.declare_advanced_publisher(node, "0/tf_static/tf2_msgs::msg::dds_::TFMessage_/RIHS01_z",
                                                 cache=ext.CacheConfig(max_samples=1), publisher_detection=True)
            pub.put(b"static")
            time.sleep(SETTLE)
            late = {w: [] for w in ("robot-husky1", "nlu")}
            subs = [ext.declare_advanced_subscriber(s[w], "0/tf_static/**", lambda x, w=w: late[w].append(x.payload.to_bytes()),
                                                    history=ext.HistoryConfig(detect_late_publishers=True)) for w in late]
            time.sleep(1.0)
            for sub in subs:
                sub.undeclare()
            pub.undeclare()
        assert late == {"robot-husky1": [b"static"], "nlu": []}
    finally:
        token.undeclare()
        goals.close()
        for i in scans.values():
            i.close()


def test_nobody_can_forge_a_liveliness_token(acl_router):
    """An intruder, a client or a worker announcing a robot or an NLU service is not believed."""
    s = acl_router
    tokens = [s["intruder"].liveliness().declare_token("robots/husky1/alive"),
              s["instruct-client"].liveliness().declare_token("nlu/evil/alive"),
              s["perception-worker"].liveliness().declare_token("robots/husky2/alive"),
              s["robot-husky2"].liveliness().declare_token("robots/husky1/alive")]
    time.sleep(SETTLE)
    try:
        seen = [str(r.ok.key_expr) for r in s["nlu"].liveliness().get("**", timeout=1.5) if r.ok]
        assert seen == []  # (a session sees its own tokens locally: asked from another session)
    finally:
        for t in tokens:
            t.undeclare()


def test_a_session_whose_name_is_not_granted_is_told_access_denied(acl_router):
    """Connected, but the access control does not know the certificate's name: the session is
    refused at once with AccessDenied (not a session that sees nothing); granted names pass."""
    s = acl_router
    t0 = time.monotonic()
    with pytest.raises(AccessDenied, match="access denied") as e:
        open_session(s["_ep"], tls=TlsFiles.from_dir(s["_certs"], "intruder"))
    assert e.value.code == "access_denied" and time.monotonic() - t0 < 5
    for name in ("nlu", "instruct-client", "perception-worker", "robot-husky1"):
        open_session(s["_ep"], tls=TlsFiles.from_dir(s["_certs"], name)).close()


def test_a_service_whose_name_is_not_granted_exits_4_instead_of_serving_blind(acl_router, tmp_path):
    """A real service (perception-worker serve) with a certificate the access control does not
    know: it never prints READY, and exits 4 saying access is denied."""
    import subprocess
    import sys

    from experiments.launch import child_env

    oracle = tmp_path / "oracle.json"
    oracle.write_text("{}")
    certs = acl_router["_certs"]
    r = subprocess.run([sys.executable, "-m", "perception_worker.cli", "serve", "--name", "w9", "--connect",
                        acl_router["_ep"], "--detector", f"oracle:{oracle}", "--processes", "0",
                        "--tls-cert", str(certs / "intruder.pem"), "--tls-key", str(certs / "intruder.key"),
                        "--tls-ca", str(certs / "ca.pem")], cwd=ROOT, env=child_env(), capture_output=True, text=True,
                       timeout=90, check=False)
    assert r.returncode == 4 and "access denied" in r.stderr and "READY" not in r.stdout, (r.returncode, r.stderr[-500:])
