"""The RGB-D folder layouts beyond 7-Scenes and TUM's lists (``robot_agent.rgbd_replay.open_sequence``): a TUM
``associations.txt`` (either column order, ``groundtruth.txt`` or ICL-NUIM's ``*.gt.freiburg``), paired
``rgb|color|image/`` + ``depth/`` folders (Redwood-like, no depth unit: refused until one is given) and a ScanNet
export (millimetres, 4x4 intrinsic files, colour larger than the depth and resampled onto it, ``pose/N.txt``).
Folders are rendered by the simulator at test time (``tests/other_cameras.py``); each placed object is compared
with the simulator's true object centre through ``deploy.frame``'s path (``frame_objects``)."""
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from robot_agent.rgbd_replay import DepthCheckFailed, RGBDReplaySource, SequenceError, open_sequence
from shared.camera import Intrinsics
from shared.camera_model import camera_options
from simulator.rgbd import RGBDCamera
from tests.other_cameras import _quaternion, object_views, placement_errors, true_centres, world

DEPTH_K = Intrinsics(640, 480, 577.0, 577.0, 319.5, 239.5)  # a ScanNet depth camera
# ScanNet's colour camera: larger, its own focal length and a principal point off the centre (a plain resize is
# off by tens of colour pixels)
COLOR_K = Intrinsics(1296, 968, 1100.0, 1100.0, 680.0, 460.0)


@pytest.fixture(scope="module")
def poses():
    return object_views(world(), k=5)[3:5]  # views of several chairs, a suitcase, a sink, cups


@pytest.fixture(scope="module")
def detector():
    from detectors import load_detector
    return load_detector("cnlu")


def render(k: Intrinsics, pose, seed: int = 0):
    """(colour RGB, depth in metres, true id image, camera-to-world, true object centres) of one view."""
    cam = RGBDCamera(k)
    f, gt = cam.render(world(), pose, np.random.default_rng(seed))
    metres = f.depth.astype(np.float64) * f.depth_scale
    metres[metres > 6.0] = 0.0  # as a structured-light camera: no reading beyond its range
    return f.color, metres, gt.ids, cam.world_from_camera(pose), true_centres(world(), cam, pose, gt.ids, 20)


def stored(metres: np.ndarray, per_metre: float) -> np.ndarray:
    return np.clip(np.rint(metres * per_metre), 0, 65535).astype(np.uint16)


def tum_line(t: str, m: np.ndarray) -> str:
    qx, qy, qz, qw = _quaternion(m[:3, :3])
    return f"{t} {m[0, 3]:.5f} {m[1, 3]:.5f} {m[2, 3]:.5f} {qx:.7f} {qy:.7f} {qz:.7f} {qw:.7f}"


def write_associations(root, poses, *, depth_first: bool = False, trajectory: str | None = "groundtruth.txt") -> list:
    """A folder as TUM's associate.py leaves it (ICL-NUIM's TUM-compatible release: rgb/N.png, depth/N.png, frame
    numbers as stamps, depth in 1/5000 m); returns [(camera-to-world, truth, ids)] per frame."""
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    lines, gt, truth = [], [], []
    for j, pose in enumerate(poses):
        color, metres, ids, wc, centres = render(DEPTH_K, pose, j)
        cv2.imwrite(str(root / "rgb" / f"{j}.png"), cv2.cvtColor(color, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(root / "depth" / f"{j}.png"), stored(metres, 5000.0))
        t_rgb, t_depth = f"{j}.004", f"{j}.000"  # the colour frame 4 ms after the depth's
        lines.append(f"{t_depth} depth/{j}.png {t_rgb} rgb/{j}.png" if depth_first
                     else f"{t_rgb} rgb/{j}.png {t_depth} depth/{j}.png")
        gt.append(tum_line(t_depth, wc))
        truth.append((wc, centres, ids))
    (root / "associations.txt").write_text("\n".join(lines) + "\n")
    if trajectory:
        (root / trajectory).write_text("\n".join(gt) + "\n")
    np.savetxt(root / "camera-intrinsics.txt", [[DEPTH_K.fx, 0, DEPTH_K.cx], [0, DEPTH_K.fy, DEPTH_K.cy], [0, 0, 1]])
    return truth


def write_scannet(root, poses, step: int = 10) -> list:
    """A ScanNet export (SensReader's: color/N.jpg, depth/N.png in mm, pose/N.txt, intrinsic/*.txt 4x4), frames
    numbered every ``step``-th; colour from COLOR_K, depth from DEPTH_K at the same optical centre."""
    for d in ("color", "depth", "pose", "intrinsic"):
        (root / d).mkdir(parents=True)
    for name, k in (("intrinsic_depth", DEPTH_K), ("intrinsic_color", COLOR_K)):
        np.savetxt(root / "intrinsic" / f"{name}.txt", [[k.fx, 0, k.cx, 0], [0, k.fy, k.cy, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    for name in ("extrinsic_depth", "extrinsic_color"):
        np.savetxt(root / "intrinsic" / f"{name}.txt", np.eye(4))
    truth = []
    for j, pose in enumerate(poses):
        n = step * j
        color, _, _, _, _ = render(COLOR_K, pose, j)
        depth_color, metres, ids, wc, centres = render(DEPTH_K, pose, j)
        cv2.imwrite(str(root / "color" / f"{n}.jpg"), cv2.cvtColor(color, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 95])
        cv2.imwrite(str(root / "depth" / f"{n}.png"), stored(metres, 1000.0))
        np.savetxt(root / "pose" / f"{n}.txt", wc)
        truth.append((wc, centres, ids, depth_color))
    return truth


def write_paired(root, poses, per_metre: float = 1000.0, color_dir: str = "image") -> list:
    """Redwood-like: image/000000.jpg + depth/000000.png, nothing else (no unit, no intrinsics, no poses)."""
    (root / color_dir).mkdir(parents=True)
    (root / "depth").mkdir()
    truth = []
    for j, pose in enumerate(poses):
        color, metres, ids, wc, centres = render(DEPTH_K, pose, j)
        cv2.imwrite(str(root / color_dir / f"{j:06d}.jpg"), cv2.cvtColor(color, cv2.COLOR_RGB2BGR),
                    [cv2.IMWRITE_JPEG_QUALITY, 95])
        cv2.imwrite(str(root / "depth" / f"{j:06d}.png"), stored(metres, per_metre))
        truth.append((wc, centres, ids))
    return truth


def placed(seq, truth, detector) -> list[float]:
    """The placement errors (m) of the sequence's frames' objects off the image border, through deploy.frame's path."""
    from deploy.frame import frame_objects

    errs = []
    for ref, (_, centres, ids, *_) in zip(seq.frames, truth, strict=True):
        bgr, raw = seq.read_raw(ref)
        doc = frame_objects(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), raw, seq.camera, detector)
        m = 0.03 * ids.shape[1]  # an object cut by the image's border is placed by its visible part
        e, _ = placement_errors([o for o in doc["objects"] if o["box"][0] > m and o["box"][2] < ids.shape[1] - m],
                                centres, ids)
        errs += e
    return errs


def assert_poses(seq, truth):
    for ref, (wc, *_) in zip(seq.frames, truth, strict=True):
        assert np.allclose(seq.pose(ref), wc, atol=1e-4), (ref, seq.pose(ref), wc)


@pytest.mark.parametrize("depth_first,trajectory", [(False, "groundtruth.txt"), (True, "livingRoom0.gt.freiburg")],
                         ids=["rgb-first+groundtruth", "depth-first+gt.freiburg"])
def test_an_associations_file_gives_its_frames_tum_depth_poses_and_placed_objects(tmp_path, poses, detector,
                                                                                  depth_first, trajectory):
    truth = write_associations(tmp_path / "icl", poses, depth_first=depth_first, trajectory=trajectory)
    seq = open_sequence(tmp_path / "icl")
    assert seq.layout == "tum-associations" and len(seq.frames) == 2 and not seq.problems
    assert [r.depth.name for r in seq.frames] == ["0.png", "1.png"] and all(r.color.parent.name == "rgb"
                                                                          for r in seq.frames)
    assert [r.stamp for r in seq.frames] == [0.0, 1.0]  # the depth image's stamp, whichever column it is in
    assert seq.depth_scale == pytest.approx(1 / 5000) and seq.camera.sources["depth_scale"] == "format"
    assert seq.intrinsics.fx == DEPTH_K.fx and seq.camera.sources["intrinsics"] == "format"
    assert_poses(seq, truth)
    src = RGBDReplaySource(tmp_path / "icl")  # the depth check and the focal-length check pass
    assert src.poses == "dataset" and len(list(src)) == 2 and not src.problems
    errs = placed(seq, truth, detector)
    assert len(errs) >= 2 and max(errs) <= 0.3, errs


def test_an_associations_file_without_a_trajectory_plays_with_depth_odometry_and_odd_files_are_named(tmp_path, poses):
    write_associations(tmp_path / "a", poses, trajectory=None)
    src = RGBDReplaySource(tmp_path / "a")
    assert src.seq.layout == "tum-associations" and src.poses == "icp"
    assert len(list(src)) == 2 and src.odometry is not None and src.odometry.frames == 2
    (tmp_path / "a" / "x.gt.freiburg").write_text("0 0 0 0 0 0 0 1\n")
    (tmp_path / "a" / "y.gt.freiburg").write_text("0 0 0 0 0 0 0 1\n")
    with pytest.raises(SequenceError, match="2 trajectories \\(x.gt.freiburg, y.gt.freiburg\\)"):
        open_sequence(tmp_path / "a")
    (tmp_path / "a" / "y.gt.freiburg").unlink()
    (tmp_path / "a" / "camera-intrinsics.txt").unlink()  # not the TUM benchmark's camera: its defaults do not apply
    with pytest.raises(SequenceError, match="no intrinsics .* does not say which camera"):
        open_sequence(tmp_path / "a")
    assert open_sequence(tmp_path / "a", options=camera_options("481.2,480,319.5,239.5")).camera.sensor.name == "camera"
    (tmp_path / "a" / "associations.txt").write_text("0 a/0.png 0 b/0.png\n")
    with pytest.raises(SequenceError, match="cannot tell the depth image from the colour image"):
        open_sequence(tmp_path / "a")


def test_a_scannet_export_reads_millimetres_registers_its_colour_and_takes_its_poses(tmp_path, poses, detector):
    truth = write_scannet(tmp_path / "scene0000_00", poses)
    seq = open_sequence(tmp_path / "scene0000_00")
    assert seq.layout == "scannet" and [r.depth.name for r in seq.frames] == ["0.png", "10.png"]
    assert seq.depth_scale == pytest.approx(1 / 1000) and seq.camera.sources["depth_scale"] == "format"
    assert seq.intrinsics == DEPTH_K and seq.registration.identity  # the colour is resampled onto the depth pixels
    assert seq.rate_hz == pytest.approx(3.0)  # every 10th frame of 30 Hz
    def smooth(rgb):  # the renders' pixel noise averaged out
        return cv2.GaussianBlur(rgb, (0, 0), 3).astype(float)

    for ref, (*_, want) in zip(seq.frames, truth, strict=True):
        bgr, _ = seq.read_raw(ref)
        naive = cv2.resize(cv2.imread(str(ref.color)), (640, 480), interpolation=cv2.INTER_AREA)
        # the depth camera's own colour render: the resampled image matches it (the measured mean difference: 0.5-1
        # grey levels), a plain resize does not (15)
        got, off = (np.mean(np.abs(smooth(cv2.cvtColor(x, cv2.COLOR_BGR2RGB)) - smooth(want))) for x in (bgr, naive))
        assert got < 3 < off, (got, off)
    assert_poses(seq, truth)
    src = RGBDReplaySource(tmp_path / "scene0000_00")
    assert src.poses == "dataset" and len(list(src)) == 2 and not src.problems
    from robot_agent.cli import app

    res = CliRunner().invoke(app, ["replay-rgbd", str(tmp_path / "scene0000_00"), "--scene", "kitchen", "--rate", "0"])
    assert res.exit_code == 0 and "depth scale 1000/m (format)" in res.output, res.output
    played = json.loads(next(ln for ln in res.output.splitlines() if ln.startswith("RGBD "))[5:])
    assert played["frames"] == 2 and played["poses"] == "dataset" and played["skipped"] == []
    errs = placed(seq, truth, detector)
    assert len(errs) >= 2 and max(errs) <= 0.3, errs


def test_a_scannet_pose_of_inf_drops_its_frame_and_apart_cameras_are_refused(tmp_path, poses):
    root = tmp_path / "s"
    write_scannet(root, poses)
    (root / "pose" / "10.txt").write_text("-inf -inf -inf -inf\n" * 4)  # ScanNet's mark of a frame it lost track of
    src = RGBDReplaySource(root, poses="dataset")
    assert len(list(src)) == 1 and len(src.problems) == 1 and "10.txt" in src.problems[0]
    shifted = np.eye(4)
    shifted[0, 3] = 0.025
    np.savetxt(root / "intrinsic" / "extrinsic_color.txt", shifted)
    with pytest.raises(SequenceError, match="0.025 m and 0.0° apart"):
        open_sequence(root)


def test_a_paired_folder_without_a_unit_stops_with_one_line_and_plays_once_it_is_given(tmp_path, poses, detector):
    from robot_agent.cli import app

    root = tmp_path / "redwood"
    truth = write_paired(root, poses)
    k = f"{DEPTH_K.fx},{DEPTH_K.fy},{DEPTH_K.cx},{DEPTH_K.cy}"
    with pytest.raises(SequenceError, match="do not say the depth unit: pass --depth-scale") as e:
        open_sequence(root, options=camera_options(k))
    assert "\n" not in str(e.value)
    res = CliRunner().invoke(app, ["replay-rgbd", str(root), "--intrinsics", k, "--max-frames", "1"])
    err = [ln for ln in res.output.splitlines() if "error" in ln]
    assert res.exit_code == 2 and len(err) == 1 and "--depth-scale" in err[0], res.output
    from deploy.demo import RealCamera, real_robot  # deploy.demo --real checks the folder before it starts anything
    with pytest.raises(SequenceError, match="do not say the depth unit"):
        real_robot(root, "auto", RealCamera(intrinsics=k))
    cmd, args, used, camera = real_robot(root, "auto", RealCamera(intrinsics=k, depth_scale=1000.0))
    assert cmd == "replay-rgbd" and used == "auto" and args[-2:] == ["--depth-scale", "1000.0"]
    assert camera["depth_scale"] == 1000.0 and camera["sources"]["depth_scale"] == "option"
    seq = open_sequence(root, options=camera_options(k, depth_scale=1000.0))
    assert seq.layout == "paired" and len(seq.frames) == 2 and seq.camera.sources["depth_scale"] == "option"
    assert seq.registration.identity and seq.intrinsics == DEPTH_K
    src = RGBDReplaySource(root, camera=camera_options(k, depth_scale=1000.0))
    assert src.poses == "icp" and len(list(src)) == 2 and src.odometry.frames == 2  # no pose/: kiss-icp
    errs = placed(seq, truth, detector)
    assert len(errs) >= 2 and max(errs) <= 0.3, errs
    # a camera file in the folder gives the unit as well
    (root / "camera.json").write_text(json.dumps({"intrinsics": {"fx": DEPTH_K.fx, "fy": DEPTH_K.fy, "cx": DEPTH_K.cx,
                                                                 "cy": DEPTH_K.cy}, "depth_scale": 1000}))
    assert open_sequence(root).camera.sources["depth_scale"] == "camera.json"


def test_a_wrong_declared_unit_is_caught_by_the_depth_check(tmp_path, poses):
    root = tmp_path / "tum_units"
    write_paired(root, poses[:1], per_metre=5000.0, color_dir="rgb")
    k = f"{DEPTH_K.fx},{DEPTH_K.fy},{DEPTH_K.cx},{DEPTH_K.cy}"
    with pytest.raises(DepthCheckFailed, match="pass --depth-scale 5000"):
        RGBDReplaySource(root, camera=camera_options(k, depth_scale=1000.0))
    assert RGBDReplaySource(root, camera=camera_options(k, depth_scale=5000.0)).seq.depth_scale == 1 / 5000


def test_paired_folders_name_what_does_not_pair(tmp_path, poses):
    root = tmp_path / "p"
    write_paired(root, poses, color_dir="color")
    cv2.imwrite(str(root / "color" / "000007.jpg"), np.zeros((480, 640, 3), np.uint8))
    opts = camera_options(f"{DEPTH_K.fx},{DEPTH_K.fy},{DEPTH_K.cx},{DEPTH_K.cy}", depth_scale=1000.0)
    seq = open_sequence(root, options=opts)
    assert len(seq.frames) == 2 and seq.problems == ["color/000007.jpg has no depth/000007.png"]
    for p in (root / "color").glob("*.jpg"):
        cv2.imwrite(str(p), np.zeros((720, 1280, 3), np.uint8))
    with pytest.raises(SequenceError, match="colour 1280x720 and depth 640x480 images differ in size"):
        open_sequence(root, options=opts)
    for p in (root / "depth").glob("*.png"):
        p.rename(p.with_name("d" + p.name))
    with pytest.raises(SequenceError, match="share no file stem"):
        open_sequence(root, options=opts)


SEQ = Path(__file__).resolve().parents[2] / "shared" / "data" / "rgbd" / "7scenes-redkitchen"


@pytest.mark.skipif(not SEQ.is_dir(), reason=f"real RGB-D frames absent ({SEQ}; outside the repository)")
def test_real_kitchen_frames_in_paired_folders_take_the_camera_file_as_they_would_in_tum(tmp_path):
    """Five real redkitchen frames as rgb/N.jpg + depth/N.png: the layout adds nothing, the folder's camera file gives
    all (7-Scenes registration, millimetres, 585 px), and the checks run on it as on any layout: the right file plays
    (focal check ok), 1/5000 m declared stops naming millimetres, no file stops on the unit."""
    from robot_agent.rgbd_replay import SEVEN_SCENES_REGISTRATION

    root = tmp_path / "kitchen"
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    for n in (0, 100, 300, 500, 800):
        (root / "rgb" / f"{n}.jpg").write_bytes((SEQ / f"frame-{n:06d}.color.jpg").read_bytes())
        (root / "depth" / f"{n}.png").write_bytes((SEQ / f"frame-{n:06d}.depth.png").read_bytes())
    with pytest.raises(SequenceError, match="do not say the depth unit"):
        open_sequence(root, options=camera_options("585,585,320,240"))
    (root / "camera.yaml").write_text("name: 7scenes-kinect\nintrinsics: {fx: 585, fy: 585, cx: 320, cy: 240}\n"
                                      "depth_scale: 1000\nregistration: 7scenes\ndepth_range: {min: 0.5, max: 4.0}\n")
    src = RGBDReplaySource(root, poses="icp", max_frames=2)
    assert src.seq.layout == "paired" and [r.depth.name for r in src.seq.frames] == [f"{n}.png" for n in
                                                                                      (0, 100, 300, 500, 800)]
    assert src.seq.registration == SEVEN_SCENES_REGISTRATION and src.seq.camera.sources["registration"] == "camera.yaml"
    assert src.seq.rate_hz == pytest.approx(30 / 200) and src.intrinsics_check.cause == "ok"  # numbers 200 apart (median)
    assert src.depth_sensor.name == "7scenes-kinect" and len(list(src)) == 2
    with pytest.raises(DepthCheckFailed, match="millimetres: pass --depth-scale 1000"):
        RGBDReplaySource(root, poses="icp", camera=camera_options(depth_scale=5000.0))
