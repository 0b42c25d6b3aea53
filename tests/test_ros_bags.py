"""ROS bags through the robot (``robot_agent/ros``, ``robot-agent replay-bag``): bags written here
with ``rosbags``' own writers (rosbag2 MCAP and SQLite 3, ROS 1), from synthetic frames (a camera
1.5 m above a floor, tests/test_real_rgbd.py) and from the real 7-Scenes frames and Intel lab scans
of ``../shared/data`` when present; the message conventions; the TF tree; the topic choice."""
import itertools
import json
import math
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from robot_agent.rgbd_replay import RGBDReplaySource, open_sequence
from robot_agent.ros import messages as rm
from robot_agent.ros.bag import BagError, BagRobotSource, BagSequence, TopicChoice, reproject_depth
from robot_agent.ros.bag_writer import (
    BagWriter,
    camera_info_msg,
    image_msg,
    odometry_msg,
    scan_msg,
    tf_msg,
    transform_msg,
    write_rgbd_bag,
)
from robot_agent.ros.tf import TransformError, TransformTree
from shared.camera import Intrinsics
from shared.geometry import Pose2D
from tests.test_real_rgbd import HEIGHT, F, H, W, camera, floor_depth, texture, tilt

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
SEQ = DATA / "rgbd" / "7scenes-redkitchen"
INTEL = DATA / "radish" / "intel.clf.bz2"
K = Intrinsics(W, H, F, F, W / 2, H / 2)


def synthetic(n: int = 6):
    """(stamp, colour, depth mm, camera-to-world) of a camera moving 0.1 m a frame over a floor."""
    for k in range(n):
        cam = tilt() @ camera(k)
        yield 100.0 + k / 30.0, cv2.cvtColor(texture(k), cv2.COLOR_BGR2RGB), floor_depth(camera(k), 1000.0), cam


def bag_path(tmp_path: Path, storage: str) -> Path:
    return tmp_path / ("cam.bag" if storage == "ros1" else "cam")


@pytest.mark.parametrize("storage,depth,color", [("mcap", "16UC1", "raw"), ("sqlite3", "32FC1", "jpeg"),
                                                 ("ros1", "16UC1", "jpeg"), ("ros1", "32FC1", "raw")])
def test_rgbd_bag_plays_as_the_sequence_it_was_made_of(tmp_path, storage, depth, color):
    path = write_rgbd_bag(bag_path(tmp_path, storage), synthetic(), K, storage=storage, depth=depth, color=color)
    seq = BagSequence(path)
    assert seq.layout == ("rosbag1" if storage == "ros1" else "rosbag2")
    assert seq.intrinsics == K and seq.depth_scale == 0.001 and not seq.problems  # from CameraInfo, ROS convention
    assert seq.topics.color.startswith("/camera/color/image_raw") and seq.topics.depth.endswith("aligned_depth_to_color/image_raw")
    src = RGBDReplaySource(seq, poses="dataset", scenes="kitchen")
    frames = list(src)
    assert len(frames) == 6 and not src.problems
    truth = list(synthetic())
    for f, (_, rgb, d, _) in zip(frames, truth):
        img = f.capture()
        assert np.abs(img.depth.astype(int) - d.astype(int)).max() <= (0 if depth == "16UC1" else 1)
        assert np.abs(img.color.astype(int) - rgb.astype(int)).mean() < (0.01 if color == "raw" else 8)
        assert img.extrinsics[2, 3] == pytest.approx(HEIGHT, abs=0.03)  # levelled: the camera 1.5 m up
    steps = [math.hypot(b.pose.x - a.pose.x, b.pose.y - a.pose.y) for a, b in itertools.pairwise(frames)]
    assert steps == pytest.approx([0.1] * 5, abs=0.005)  # the TF poses: 0.1 m a frame


def test_topics_are_found_by_type_and_chosen_where_several(tmp_path):
    path = tmp_path / "two"
    with BagWriter(path, "mcap") as w:
        for k, (t, rgb, d, cam) in enumerate(synthetic(3)):
            for ns in ("/front", "/rear"):
                w.write(f"{ns}/color/image_raw", image_msg(rgb, t, "cam"), t)
                w.write(f"{ns}/color/camera_info", camera_info_msg(K, t, "cam"), t)
            w.write("/front/depth/image_rect_raw", image_msg(d, t, "cam"), t)
            w.write("/odom", odometry_msg(Pose2D(0.1 * k, 0, 0), t), t)
    with pytest.raises(BagError, match=r"2 colour image topics \(/front/color/image_raw, /rear/color/image_raw\).*--color"):
        BagSequence(path)
    seq = BagSequence(path, TopicChoice(color="/rear/color/image_raw"))
    assert seq.topics.camera_info == "/rear/color/camera_info"  # the one in the image's namespace
    assert seq.topics.depth == "/front/depth/image_rect_raw" and seq.topics.odom == "/odom"
    assert seq.frames[0].pose is None  # no TF: poses must come from kiss-icp
    with pytest.raises(Exception, match="no poses"):
        RGBDReplaySource(seq, poses="dataset")
    seq.close()
    with pytest.raises(BagError, match="--color /odom: type nav_msgs/msg/Odometry, expected"):
        BagSequence(path, TopicChoice(color="/odom"))
    with pytest.raises(BagError, match="--depth /nope: not in the bag"):
        BagSequence(path, TopicChoice(color="/rear/color/image_raw", depth="/nope"))
    with pytest.raises(BagError, match="does not exist"):
        BagSequence(tmp_path / "missing")
    (tmp_path / "junk.bag").write_bytes(b"not a bag at all")
    with pytest.raises(BagError, match="not a readable"):
        BagSequence(tmp_path / "junk.bag")


def test_the_camera_model_and_the_depth_check_apply_to_a_bag(tmp_path):
    from shared.camera_model import CameraSpec, DepthRange, Pinhole

    tum_scaled = ((t, rgb, np.clip(d.astype(int) * 5, 0, 65535).astype(np.uint16), cam) for t, rgb, d, cam in synthetic())
    path = write_rgbd_bag(tmp_path / "x5", tum_scaled, K)  # a driver writing 1/5000 m into a 16UC1 topic
    with pytest.raises(BagError, match="depth looks like 1/5000"):
        RGBDReplaySource(BagSequence(path), poses="dataset")
    seq = BagSequence(path, options=CameraSpec(depth_scale=5000.0, depth_range=DepthRange(min=0.2, max=3.0)))
    src = RGBDReplaySource(seq, poses="dataset")
    assert seq.depth_scale == pytest.approx(1 / 5000) and src.depth_sensor.max_range == 3.0
    assert seq.camera.sources["intrinsics"] == "/camera/color/camera_info" and seq.camera.sources["depth_scale"] == "option"
    own = BagSequence(path, options=CameraSpec(intrinsics=Pinhole(fx=100, fy=100, cx=80, cy=60)))
    assert own.intrinsics == Intrinsics(W, H, 100, 100, 80, 60)  # an option over the CameraInfo


def test_bad_messages_are_named_and_the_rest_plays(tmp_path):
    path = tmp_path / "bad"
    with BagWriter(path, "mcap") as w:
        w.write("/tf_static", tf_msg(transform_msg("base_link", "cam", np.eye(4), 100.0)), 100.0)
        for k, (t, rgb, d, cam) in enumerate(synthetic(4)):
            w.write("/tf", tf_msg(transform_msg("map", "base_link", cam, t)), t)
            w.write("/cam/color/camera_info", camera_info_msg(K, t, "cam"), t)
            w.write("/cam/color/image_raw", image_msg(rgb if k != 1 else rgb[:, :-4].copy(), t, "cam"), t)
            w.write("/cam/depth/image_raw", image_msg(d, t, "cam", encoding="16UC1" if k != 2 else "32FC1"), t)
    src = RGBDReplaySource(BagSequence(path), poses="dataset")
    assert len(list(src)) == 2
    text = "\n".join(src.problems)
    assert "colour 156x120 / depth 160x120 do not match /cam/color/camera_info's 160x120" in text, text
    assert "32FC1 image 160x120" in text, text  # 2 bytes a pixel where 32FC1 needs 4


def test_image_and_depth_conventions():
    rgb = np.random.default_rng(1).integers(0, 255, (4, 5, 3), dtype=np.uint8)
    for enc, arr in (("rgb8", rgb), ("bgr8", rgb[..., ::-1]), ("bgra8", np.dstack([rgb[..., ::-1], np.full((4, 5), 9, np.uint8)]))):
        assert (rm.color_image(image_msg(arr, 0.0, "c", enc)) == rgb).all()
    gray = rm.color_image(image_msg(rgb[..., 0].copy(), 0.0, "c", "mono8"))
    assert (gray[..., 1] == rgb[..., 0]).all()
    padded = image_msg(np.pad(rgb, ((0, 0), (0, 3), (0, 0))), 0.0, "c", "rgb8")  # rows padded: step > width * 3
    padded.width = 5
    assert (rm.color_image(padded) == rgb).all()
    mm = np.array([[0, 1500, 65535]], np.uint16)
    big = image_msg(mm, 0.0, "d")
    big.is_bigendian, big.data = 1, np.frombuffer(mm.astype(">u2").tobytes(), np.uint8)
    assert (rm.depth_millimetres(big) == mm).all()
    metres = np.array([[np.nan, 1.5, 0.0, -1.0, np.inf, 70.0]], np.float32)
    assert rm.depth_millimetres(image_msg(metres, 0.0, "d")).tolist() == [[0, 1500, 0, 0, 0, 0]]
    png = cv2.imencode(".png", mm)[1].tobytes()
    comp = rm.message(rm.COMPRESSED, header=rm.message("std_msgs/msg/Header", stamp=rm.time_msg(0), frame_id="d"),
                      format="16UC1; compressedDepth png", data=np.frombuffer(b"\0" * 12 + png, np.uint8))
    assert (rm.depth_millimetres(comp) == mm).all()
    with pytest.raises(rm.RosMessageError, match="'yuv422' is not one of"):
        rm.color_image(image_msg(rgb, 0.0, "c", "yuv422"))
    with pytest.raises(rm.RosMessageError, match="depth image encoding 'rgb8'"):
        rm.depth_millimetres(image_msg(rgb, 0.0, "c"))
    info = camera_info_msg(Intrinsics(640, 480, 600, 601, 320, 240), 0.0, "c")
    info.binning_x = info.binning_y = 2
    assert rm.camera_intrinsics(info) == Intrinsics(320, 240, 300, 300.5, 160, 120)
    info.k = np.zeros(9)
    with pytest.raises(rm.RosMessageError, match="not calibrated"):
        rm.camera_intrinsics(info)


def test_tf_tree_chains_interpolates_and_refuses_to_guess():
    tree = TransformTree(tolerance=0.05)
    for t, x in ((0.0, 0.0), (1.0, 1.0)):
        tree.add_message(tf_msg(transform_msg("odom", "base_link", Pose2D(x, 0, x * math.pi / 2).matrix4(), t)), False)
    tree.add_message(tf_msg(transform_msg("map", "odom", Pose2D(10, 0, 0).matrix4(), 0.0)), True)
    mount = np.eye(4)
    mount[:3, 3] = [0.2, 0.0, 0.5]
    tree.add("base_link", "camera", 0.0, mount, static=True)
    m = tree.lookup("map", "camera", 0.5)  # halfway: x 0.5 and a 45° turn, camera 0.2 m ahead
    assert m[:3, 3] == pytest.approx([10.5 + 0.2 * math.cos(math.pi / 4), 0.2 * math.sin(math.pi / 4), 0.5])
    assert np.allclose(tree.lookup("camera", "map", 0.5), np.linalg.inv(m))
    assert tree.root("camera") == "map" and tree.span("camera") == (0.0, 1.0)
    with pytest.raises(TransformError, match="outside its samples"):
        tree.lookup("map", "camera", 1.2)
    tree.add("world", "other", 0.0, np.eye(4), static=True)
    with pytest.raises(TransformError, match="not connected"):
        tree.lookup("map", "other", 0.5)
    with pytest.raises(TransformError, match="'ghost' is not in the TF tree"):
        tree.lookup("map", "ghost", 0.5)


def test_unregistered_depth_is_reprojected_onto_the_colour_camera():
    """A depth camera 5 cm beside the colour camera (its own intrinsics): its image re-projected
    through the transform between them is the colour camera's own view of the floor."""
    kd = Intrinsics(W, H, F * 0.9, F * 0.9, W / 2 + 3, H / 2 - 2)
    cam_d = camera(0)
    beside = np.eye(4)
    beside[0, 3] = 0.05
    cam_c = cam_d @ beside
    v, u = np.mgrid[0:H, 0:W].astype(float)

    def view(cam, k):
        rays = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u)], axis=-1) @ cam[:3, :3].T
        t = np.where(rays[..., 2] < -1e-6, -cam[2, 3] / np.minimum(rays[..., 2], -1e-6), 0)
        return np.rint(np.where((t > 0) & (t <= 4.0), t, 0.0) * 1000).astype(np.uint16)

    depth, want = view(cam_d, kd), view(cam_c, K)
    assert (reproject_depth(want, K, K, np.eye(4)) == want).all()
    got = reproject_depth(depth, kd, K, np.linalg.inv(cam_c) @ cam_d)
    both = (got > 0) & (want > 0)
    assert both.mean() > 0.5
    rel = np.abs(got[both].astype(float) - want[both]) / want[both]
    assert np.median(rel) < 0.005  # within a pixel's rounding on a floor seen at a grazing angle
    naive = np.abs(depth[both].astype(float) - want[both]) / want[both]  # the pixels taken as registered
    assert np.median(naive) > 4 * np.median(rel)


def carmen_bag(tmp_path: Path, scans, storage: str = "mcap") -> Path:
    path = tmp_path / ("laser.bag" if storage == "ros1" else "laser")
    with BagWriter(path, storage) as w:
        for s in scans:
            t = s.ipc_timestamp
            w.write("/odom", odometry_msg(s.odom, t), t)
            w.write("/scan", scan_msg(s.ranges, s.angle_min, s.angle_increment, 50.0, t), t)
    return path


@pytest.mark.skipif(not INTEL.exists(), reason=f"Intel lab laser log absent ({INTEL}; it lives outside the repository)")
def test_a_laser_robots_bag_is_localised_like_its_log(tmp_path):
    from robot_agent.agent import Agent, AgentConfig
    from robot_agent.localization.carmen import read_scans
    from robot_agent.localization.odometry import SIM_CONFIG
    from robot_agent.localization.offline import localize_scans
    from robot_agent.recording.store import ObservationStore

    scans = read_scans(INTEL)[:400]
    path = carmen_bag(tmp_path, scans, "ros1")
    src = BagRobotSource(path, scenes="office")
    frames = list(src)
    assert len(frames) == 400 and not src.problems and not src.camera
    for f, s in zip(frames[:20], scans):  # the bag carries the log's readings as they were
        assert np.array_equal(np.isfinite(f.ranges), np.isfinite(s.ranges) & (s.ranges <= 50.0) & (s.ranges >= 0.05))
        assert f.odom.x == pytest.approx(s.odom.x) and f.odom.yaw == pytest.approx(s.odom.yaw)
    store = ObservationStore(tmp_path / "r.mcap", "husky1")
    agent = Agent(AgentConfig(), store, None, start_pose=frames[0].odom)
    agent.run(BagRobotSource(path, scenes="office"), rate=0)
    assert agent.stats.stored["scan"] == 400 and agent.stats.stored["odom"] == 400
    store.close()
    # the same localiser on the log's own scans ends where the robot fed from the bag ends
    direct = localize_scans(scans, SIM_CONFIG, start_pose=frames[0].odom).poses[-1]
    moved = math.hypot(direct.x - frames[0].odom.x, direct.y - frames[0].odom.y)
    assert moved > 1.0, moved
    assert math.hypot(agent.pose.x - direct.x, agent.pose.y - direct.y) < 0.1 and \
        abs(math.remainder(agent.pose.yaw - direct.yaw, math.tau)) < 0.02  # 4 cm after 7.4 m on this log


def test_laser_bag_with_tf_poses_and_a_camera(tmp_path):
    path = tmp_path / "robot"
    ranges = np.full(181, 3.0, np.float32)
    mount = np.eye(4)
    mount[:3, :3] = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]  # optical frame: z forward
    mount[:3, 3] = [0.2, 0.0, 0.45]
    with BagWriter(path, "sqlite3") as w:
        w.write("/tf_static", tf_msg(transform_msg("base_link", "cam", mount, 0.0)), 0.0)
        for k, (_t, rgb, d, _cam) in enumerate(synthetic(5)):
            t = 10.0 + 0.1 * k
            pose = Pose2D(0.1 * k, 0.0, 0.0)
            w.write("/tf", tf_msg(transform_msg("map", "odom", Pose2D(1.0, 2.0, 0.0).matrix4(), t),
                                  transform_msg("odom", "base_link", pose.matrix4(), t)), t)
            w.write("/cam/color/image_raw", image_msg(rgb, t, "cam"), t)
            w.write("/cam/color/camera_info", camera_info_msg(K, t, "cam"), t)
            w.write("/cam/depth/image_raw", image_msg(d, t, "cam"), t)
            w.write("/scan", scan_msg(ranges, -math.pi / 2, math.pi / 180, 30.0, t), t)
    with pytest.raises(BagError, match="--poses tf: the TF tree has no 'world' frame"):
        BagRobotSource(path, poses="tf", map_frame="world")
    src = BagRobotSource(path, poses="tf")
    frames = list(src)
    assert len(frames) == 5 and src.camera, src.problems
    assert [round(f.pose.x, 6) for f in frames] == [1.0, 1.1, 1.2, 1.3, 1.4]  # map = odom + (1, 2)
    assert frames[2].odom.x == pytest.approx(0.2) and frames[2].pose.y == pytest.approx(2.0)
    img = frames[3].capture()
    assert img is not None and np.allclose(img.extrinsics, mount, atol=1e-9) and img.intrinsics == K.as_list()


@pytest.mark.skipif(not SEQ.is_dir(), reason=f"real RGB-D frames absent ({SEQ}; they live outside the repository)")
def test_real_frames_as_a_bag_and_as_a_tum_folder_give_the_same_observations(tmp_path):
    """The issue's check, on three frames: the bag (CameraInfo, 16UC1 mm, TF; no options) and a TUM
    folder of the same frames (its intrinsics file, depth at 5000 per metre) store the same RGB-D
    observations: same poses, extrinsics, intrinsics and depth in metres."""
    from tests.bag_frames import redkitchen_frames, write_tum_folder

    frames = list(redkitchen_frames(SEQ, 3))
    seq = open_sequence(SEQ)
    bag = write_rgbd_bag(tmp_path / "kitchen", iter(frames), seq.intrinsics, storage="mcap")
    tum = write_tum_folder(tmp_path / "tum", frames, seq.intrinsics)
    a = list(RGBDReplaySource(BagSequence(bag), poses="dataset", scenes="kitchen"))
    b = list(RGBDReplaySource(tum, poses="dataset", scenes="kitchen"))
    assert len(a) == len(b) == 3
    for fa, fb in zip(a, b):
        ia, ib = fa.capture(), fb.capture()
        assert fa.pose.x == pytest.approx(fb.pose.x, abs=1e-4) and fa.pose.yaw == pytest.approx(fb.pose.yaw, abs=1e-4)
        assert np.allclose(ia.extrinsics, ib.extrinsics, atol=1e-4)
        assert ia.intrinsics == pytest.approx(ib.intrinsics)
        da, db = ia.depth * ia.depth_scale, ib.depth * ib.depth_scale
        assert np.abs(da - db).max() <= 0.0011 and ((da > 0) == (db > 0)).all()
        assert (ia.color == ib.color).all()


@pytest.mark.integration
@pytest.mark.timeout(120)
def test_replay_bag_over_zenoh_serves_the_robots_key_space(tmp_path):
    from experiments.launch import PY, Launcher, free_port, router_cmd
    from robot_agent.service import fetch
    from shared.messages import RGBD, decode
    from shared.zenoh_config import open_session

    path = write_rgbd_bag(tmp_path / "cam", synthetic(5), K, storage="mcap")
    ep = f"tcp/127.0.0.1:{free_port()}"
    with Launcher() as L:
        L.start("router", router_cmd(ep), ready_timeout=30)
        c = L.start("bag", [PY, "-m", "robot_agent.cli", "replay-bag", str(path), "--poses", "tf", "--scene", "kitchen",
                            "--rate", "0", "--record", str(tmp_path / "r.mcap"), "--connect", ep], ready_timeout=60)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not any(x.startswith("DRIVE-DONE") for x in list(c.output)):
            time.sleep(0.1)
        done = next(x for x in list(c.output) if x.startswith("DRIVE-DONE"))
        assert json.loads(done.split(" ", 1)[1])["stored"] == {"rgbd": 5, "scan": 0, "odom": 5}
        with open_session(ep) as s:
            res = fetch(s, "robots/husky1/obs/kitchen/rgbd/**")
        assert len(res["samples"]) == 5
        msg = decode(res["samples"][0][1], RGBD)
        assert msg.intrinsics == pytest.approx(K.as_list()) and msg.depth_sensor.name == "CameraInfo /camera/color/camera_info"
        c.stop()


def test_demo_real_takes_a_bag_and_checks_it_first(tmp_path):
    """``deploy.demo --real BAG``: replay-bag with the bag's TF poses (auto), the CameraInfo's camera model;
    a camera file or bit shift (a folder's options) is refused before any process starts."""
    import typer

    from deploy.demo import RealCamera, real_robot

    path = write_rgbd_bag(tmp_path / "cam", synthetic(5), K)
    command, args, poses, camera = real_robot(path, "auto", RealCamera(depth_range="0.2,3"))
    assert command == "replay-bag" and poses == "tf"
    assert args[:4] == [str(path.resolve()), "--camera-only", "--poses", "tf"] and args[-2:] == ["--depth-range", "0.2,3"]
    assert camera["intrinsics"]["fx"] == F and camera["depth_range"] == {"min": 0.2, "max": 3.0, "flying_pixels": True}
    with pytest.raises(typer.BadParameter, match="CameraInfo"):
        real_robot(path, "auto", RealCamera(file=tmp_path / "camera.yaml"))
    with pytest.raises(typer.BadParameter, match="no such directory or ROS bag"):
        real_robot(tmp_path / "nothing", "auto", RealCamera())


def test_replay_bag_takes_the_camera_height_and_a_region_file(tmp_path):
    """A camera bag plays with the operator's places (region file: the keys carry them) and the
    camera's height above the floor as given (the levelled extrinsics stand that high)."""
    from typer.testing import CliRunner

    from robot_agent.cli import app
    from robot_agent.recording.store import ObservationStore

    bag = write_rgbd_bag(tmp_path / "cam", synthetic(), K, storage="mcap")
    regions = tmp_path / "regions.yaml"
    regions.write_text("regions:\n  - name: kitchen\n    polygon: [[-20, -20], [20, -20], [20, 20], [-20, 20]]\n")
    rec = tmp_path / "r.mcap"
    r = CliRunner().invoke(app, ["replay-bag", str(bag), "--poses", "tf", "--camera-height", "0.8", "--regions",
                                 str(regions), "--record", str(rec), "--rate", "0"])
    assert r.exit_code == 0, r.output[-2000:]
    store = ObservationStore(rec, read_only=True)
    rgbd = [e for e in store.entries if e.sensor == "rgbd"]
    assert len(rgbd) == 6 and {e.scene for e in rgbd} == {"kitchen"}
    assert all(e.key.startswith("robots/husky1/obs/kitchen/rgbd/") for e in rgbd)
    heights = [np.asarray(store.message(e).extrinsics).reshape(4, 4)[2, 3] for e in rgbd]
    store.close()
    assert heights == pytest.approx([0.8] * 6, abs=0.03)  # not the 1.5 m the floor in the depth gives
