"""The pose plausibility check (robot_agent.pose_check): a dataset's poses must move as its depth does.

Sequences are rendered by the simulator into tmp_path as TUM folders (rgb.txt, depth.txt, groundtruth.txt,
camera.json) with a hand-held-like camera (it walks, turns, bobs, pitches and rolls) and their true poses
written right or in another convention; the real redkitchen frames are read in place (skipped without them)."""
from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from robot_agent.pose_check import FLIP_Y, OPENGL, POSES_UNVERIFIED, parse_convention
from robot_agent.rgbd_replay import PoseCheckFailed, RGBDReplaySource, SequenceError, open_sequence
from shared.camera import Intrinsics, camera_extrinsics
from shared.geometry import Pose2D
from simulator.rgbd import RGBDCamera
from tests.other_cameras import object_views, world

ROOT = Path(__file__).resolve().parents[1]
SEQ = ROOT.parent / "shared" / "data" / "rgbd" / "7scenes-redkitchen"
K = Intrinsics(320, 240, 262.5, 262.5, 159.5, 119.5)
RATE = 10.0  # Hz
FRAMES = 14


def hand_held(start: Pose2D, n: int = FRAMES, static: bool = False, step_m: float = 0.04,
              turn_deg: float = 2.5) -> list[tuple[Pose2D, np.ndarray]]:
    """(robot pose, camera-to-base) per frame: ``step_m`` forward and ``turn_deg`` left a frame, the camera bobbing,
    pitching and rolling a little (so that every axis moves)."""
    out = []
    for k in range(n):
        s = 0 if static else k
        yaw = start.yaw + math.radians(turn_deg * s)
        back = -0.8 + step_m * s  # start 0.8 m further from the object, walk towards it
        pose = Pose2D(start.x + back * math.cos(yaw), start.y + back * math.sin(yaw), yaw)
        extr = camera_extrinsics(height=1.2 + 0.03 * math.sin(0.7 * s), forward=0.0,
                                 pitch=math.radians(15 + 3 * math.sin(0.5 * s)))
        roll = np.eye(4)
        roll[:3, :3] = Rotation.from_euler("z", 2.0 * math.sin(0.6 * s), degrees=True).as_matrix()
        out.append((pose, extr @ roll))
    return out


def render(views) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(colour RGB, depth in 1/5000 m, camera-to-world) per view."""
    frames = []
    for j, (pose, extr) in enumerate(views):
        cam = RGBDCamera(K, extrinsics=extr)
        f, _ = cam.render(world(), pose, np.random.default_rng(j))
        metres = f.depth.astype(np.float64) * f.depth_scale
        metres[metres > 6.0] = 0.0
        frames.append((f.color, np.clip(np.rint(metres * 5000), 0, 65535).astype(np.uint16), cam.world_from_camera(pose)))
    return frames


@pytest.fixture(scope="module")
def start():
    return object_views(world(), k=1)[0]


@pytest.fixture(scope="module")
def moving(start):
    return render(hand_held(start))


@pytest.fixture(scope="module")
def still(start):
    return render(hand_held(start, n=8, static=True))


def quat_line(m: np.ndarray, w_first: bool = False) -> str:
    x, y, z, w = Rotation.from_matrix(m[:3, :3]).as_quat()
    q = (w, x, y, z) if w_first else (x, y, z, w)
    return " ".join(f"{v:.5f}" for v in m[:3, 3]) + " " + " ".join(f"{v:.7f}" for v in q)


def write_tum(root: Path, frames, convert=lambda m: m, w_first: bool = False, poses_of=None) -> Path:
    """A TUM folder of ``frames`` whose groundtruth.txt holds ``convert`` of each true camera-to-world (of the frames
    ``poses_of`` when given: another sequence's)."""
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    rgb, depth, gt = [], [], []
    for j, (color, d, _) in enumerate(frames):
        t = f"{100 + j / RATE:.6f}"
        cv2.imwrite(str(root / "rgb" / f"{t}.png"), cv2.cvtColor(color, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(root / "depth" / f"{t}.png"), d)
        rgb.append(f"{t} rgb/{t}.png")
        depth.append(f"{t} depth/{t}.png")
        m = (poses_of or frames)[j][2]
        gt.append(f"{t} {quat_line(convert(m), w_first)}")
    (root / "rgb.txt").write_text("\n".join(rgb) + "\n")
    (root / "depth.txt").write_text("\n".join(depth) + "\n")
    (root / "groundtruth.txt").write_text("# timestamp tx ty tz qx qy qz qw\n" + "\n".join(gt) + "\n")
    (root / "camera.json").write_text(json.dumps({"name": "sim", "intrinsics": {"fx": K.fx, "fy": K.fy, "cx": K.cx,
                                                                             "cy": K.cy},
                                                  "depth_scale": 5000.0, "depth_range": {"min": 0.2, "max": 6.0}}))
    return root


def test_right_poses_pass(tmp_path, moving):
    res = open_sequence(write_tum(tmp_path / "seq", moving)).check_poses()
    assert res.ok and res.cause == "ok" and res.code is None, res.line
    tell = [p for p in res.pairs if p.tells]
    assert len(tell) >= 4, res.pairs
    assert max(p.move_off_m for p in tell) < 0.03 and max(p.turn_off_deg for p in tell) < 1.5, res.pairs


@pytest.mark.parametrize("cause,convert,w_first,says", [
    ("world-to-camera", np.linalg.inv, False, "world-to-camera"),
    ("opengl", lambda m: m @ OPENGL, False, "OpenGL"),
    ("flip-y", lambda m: FLIP_Y @ m @ FLIP_Y, False, "y-flipped"),
    ("wxyz", lambda m: m, True, "quaternion w-first"),
    ("world-to-camera,opengl", lambda m: np.linalg.inv(m @ OPENGL), False, "world-to-camera and OpenGL"),
], ids=["inverse", "opengl", "flip-y", "wxyz", "inverse+opengl"])
def test_a_wrong_convention_stops_naming_it_and_its_option_reads_the_poses_right(tmp_path, moving, cause, convert,
                                                                                 w_first, says):
    seq = open_sequence(write_tum(tmp_path / "seq", moving, convert, w_first))
    with pytest.raises(PoseCheckFailed) as e:
        seq.check_poses()
    assert e.value.cause == cause, str(e.value)
    line = str(e.value)
    assert f"the poses look {says}" in line and f"pass --pose-convention {cause} (or --poses icp)" in line, line
    assert "\n" not in line
    seq.pose_convention = parse_convention(cause)
    assert seq.check_poses().cause == "ok"
    for ref, (*_, truth) in zip(seq.frames, moving, strict=True):
        assert np.allclose(seq.pose(ref), truth, atol=1e-3)


def test_poses_of_another_sequence_stop_without_a_convention(tmp_path, moving, start):
    other = render(hand_held(Pose2D(start.x, start.y, start.yaw + math.pi / 2)))
    seq = open_sequence(write_tum(tmp_path / "seq", moving, poses_of=[(None, None, m) for *_, m in other[::-1]]))
    with pytest.raises(PoseCheckFailed) as e:
        seq.check_poses()
    assert e.value.cause == "disagree" and "no usual convention fits" in str(e.value), str(e.value)


def test_a_static_camera_warns_unverified_and_does_not_stop(tmp_path, still):
    res = open_sequence(write_tum(tmp_path / "seq", still)).check_poses()
    assert res.ok and res.code == POSES_UNVERIFIED, res.line
    assert res.line.startswith(f"[{POSES_UNVERIFIED}]") and "--poses icp" in res.line
    assert res.pairs and not any(p.tells for p in res.pairs)


def test_replay_rgbd_and_the_demo_stop_before_starting_and_the_check_can_be_turned_off(tmp_path, moving):
    from typer.testing import CliRunner

    from deploy.demo import RealCamera, real_robot
    from robot_agent.cli import app

    root = write_tum(tmp_path / "seq", moving[:8], np.linalg.inv)
    r = CliRunner().invoke(app, ["replay-rgbd", str(root), "--max-frames", "1"])
    assert r.exit_code == 2 and "the poses look world-to-camera" in r.output, r.output
    with pytest.raises(SequenceError, match="world-to-camera"):
        real_robot(root, "auto", RealCamera())
    real_robot(root, "icp", RealCamera())  # depth odometry: the dataset's poses are not used, not checked
    command, args, _, _ = real_robot(root, "auto", RealCamera(pose_check=False))
    assert command == "replay-rgbd" and "--no-pose-check" in args
    _, args, _, _ = real_robot(root, "auto", RealCamera(pose_convention="world-to-camera"))  # the fix it names
    assert args[args.index("--pose-convention") + 1] == "world-to-camera"


def test_pose_conventions_parse_in_any_order_and_wxyz_needs_quaternions(tmp_path):
    assert parse_convention(None) is None and parse_convention("camera-to-world") is None
    assert parse_convention("opengl, world-to-camera").name == "world-to-camera,opengl"
    with pytest.raises(ValueError, match="opengl | flip-y"):
        parse_convention("opengl,flip-y")
    with pytest.raises(ValueError, match="not camera-to-world"):
        parse_convention("c2w")


@pytest.mark.skipif(not SEQ.is_dir(), reason=f"real RGB-D frames absent ({SEQ}; outside the repository)")
def test_the_real_kitchen_poses_pass_and_inverted_stop(monkeypatch):
    seq = open_sequence(SEQ)  # read in place
    res = seq.check_poses()
    assert res.ok and res.cause == "ok", res.line
    assert sum(p.tells for p in res.pairs) >= 4
    as_read = seq.pose
    monkeypatch.setattr(seq, "pose", lambda ref: np.linalg.inv(as_read(ref)))
    with pytest.raises(PoseCheckFailed) as e:
        seq.check_poses()
    assert e.value.cause == "world-to-camera", str(e.value)
    with pytest.raises(SequenceError, match="wxyz is a quaternion order"):  # its poses are 4x4 matrices
        RGBDReplaySource(SEQ, pose_convention="wxyz")


@pytest.mark.skipif(not SEQ.is_dir(), reason=f"real RGB-D frames absent ({SEQ}; outside the repository)")
@pytest.mark.parametrize("k", [3, -3])
def test_the_real_kitchen_poses_out_of_step_stop_naming_the_offset(monkeypatch, k):
    """Each stored frame given the pose of the frame k after it (k x 0.33 s). (A rendered walk of constant speed
    would not tell: an offset changes positions, not the motion between frames.)"""
    seq = open_sequence(SEQ)
    as_read, frames = seq.pose, seq.frames
    monkeypatch.setattr(seq, "pose", lambda ref: as_read(frames[min(max(ref.index + k, 0), len(frames) - 1)]))
    with pytest.raises(PoseCheckFailed) as e:
        seq.check_poses()
    says = f"the one listed {abs(k)} frames {'earlier' if k > 0 else 'later'}"
    assert e.value.cause == "time_offset" and says in str(e.value), str(e.value)
