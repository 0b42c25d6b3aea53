"""The camera model per sequence (``shared/camera_model.py``) and the depth plausibility check
(``shared/depth_check.py``) on inputs made from the real 7-Scenes redkitchen frames: TUM-layout
folders written here with the depth in 1/5000 m, in millimetres, as Kinect disparity and shifted
by 3 bits; the replay must stop on each wrong one with the line naming the cause, and play the
right one."""
import json
import re
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from robot_agent.rgbd_replay import DepthCheckFailed, RGBDReplaySource, SequenceError, open_sequence
from shared.camera_model import (
    KINECT_V1,
    REGISTERED,
    SEVEN_SCENES_REGISTRATION,
    CameraModelError,
    CameraSpec,
    Pinhole,
    camera_options,
    load_camera_file,
    resolve,
    worker_sensor,
)
from shared.depth_check import check_depth

ROOT = Path(__file__).resolve().parents[1]
SEQ = ROOT.parent / "shared" / "data" / "rgbd" / "7scenes-redkitchen"
needs_seq = pytest.mark.skipif(not SEQ.is_dir(), reason=f"real RGB-D frames absent ({SEQ}; outside the repository)")
FRAMES = (0, 100, 300, 500, 800)  # frame numbers of the redkitchen copy (every 10th of the sequence)


def _mm(n: int) -> np.ndarray:
    d = cv2.imread(str(SEQ / f"frame-{n:06d}.depth.png"), cv2.IMREAD_UNCHANGED)
    d[d == 65535] = 0
    return d


def as_tum(mm: np.ndarray) -> np.ndarray:
    return np.clip(mm.astype(np.int64) * 5, 0, 65534).astype(np.uint16)


def as_shifted(mm: np.ndarray) -> np.ndarray:
    return (mm.astype(np.int64) << 3).clip(0, 65535).astype(np.uint16)


def as_disparity(mm: np.ndarray, invalid: int = 2047) -> np.ndarray:
    """Kinect v1 raw disparity of the depth (z = 1 / (3.3309495 - 0.0030711016 d) m), no reading = ``invalid``."""
    ok = mm > 0
    d = np.full(mm.shape, float(invalid))
    d[ok] = (1.0 / (mm[ok] / 1000.0) - 3.3309495161) / -0.0030711016
    return np.clip(np.rint(d), 0, 2047).astype(np.uint16)


def tum_folder(root: Path, depth_of, camera: dict | None = None) -> Path:
    """A TUM-layout folder of five real redkitchen frames, the depth transformed by ``depth_of``."""
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    rgb, dep = [], []
    for i, n in enumerate(FRAMES):
        t = 1.0 + i / 3.0
        shutil.copy(SEQ / f"frame-{n:06d}.color.jpg", root / "rgb" / f"{t:.6f}.jpg")
        cv2.imwrite(str(root / "depth" / f"{t:.6f}.png"), depth_of(_mm(n)))
        rgb.append(f"{t:.6f} rgb/{t:.6f}.jpg")
        dep.append(f"{t:.6f} depth/{t:.6f}.png")
    (root / "rgb.txt").write_text("# timestamp filename\n" + "\n".join(rgb) + "\n")
    (root / "depth.txt").write_text("# timestamp filename\n" + "\n".join(dep) + "\n")
    if camera is not None:
        (root / "camera.json").write_text(json.dumps(camera))
    return root


# -- the camera model ------------------------------------------------------------------------

def test_options_override_the_file_which_overrides_the_layout_field_by_field():
    fmt = CameraSpec(depth_scale=5000.0)
    cam = CameraSpec(name="kinect-v1", intrinsics=Pinhole(fx=525, fy=525, cx=319.5, cy=239.5),
                     registration=SEVEN_SCENES_REGISTRATION, depth_range={"min": 0.5, "max": 4.0})
    plain = resolve(fmt, cam)
    assert plain.registration == SEVEN_SCENES_REGISTRATION and plain.sensor == KINECT_V1
    assert plain.sources["registration"] == "layout default" and plain.depth_scale == 5000
    # a file names the camera: none of the layout's camera facts (registration, range) remain
    own = resolve(fmt, cam, CameraSpec(name="xtion", intrinsics=Pinhole(fx=570, fy=570, cx=320, cy=240)),
                  camera_options(depth_scale=1000.0), file_name="camera.yaml")
    assert own.registration == REGISTERED and own.sources["registration"] == "assumed registered"
    assert own.depth_range.max == 10.0 and own.intrinsics.fx == 570 and own.sources["intrinsics"] == "camera.yaml"
    assert own.depth_scale == 1000 and own.sources["depth_scale"] == "option" and own.metres_per_unit == 0.001
    # --intrinsics alone names the camera too
    assert resolve(fmt, cam, None, camera_options(intrinsics="600,600,320,240")).registration == REGISTERED
    with pytest.raises(CameraModelError, match="no intrinsics"):
        resolve(fmt, CameraSpec())


def test_camera_files_yaml_and_json_and_their_errors_name_the_field(tmp_path):
    y = tmp_path / "cam.yaml"
    y.write_text("name: xtion\nintrinsics: {fx: 570.3, fy: 570.3, cx: 319.5, cy: 239.5}\ndepth_scale: 1000\n"
                 "registration: registered\ndepth_range: {min: 0.6, max: 3.5}\n")
    spec = load_camera_file(y)
    assert spec.intrinsics.fx == 570.3 and spec.registration == REGISTERED and spec.depth_range.max == 3.5
    j = tmp_path / "cam.json"
    j.write_text(json.dumps({"intrinsics": {"fx": 500, "fy": 500, "cx": 320, "cy": 240}, "registration": "7scenes"}))
    assert load_camera_file(j).registration == SEVEN_SCENES_REGISTRATION
    for body, msg in [("intrinsics: {fx: -1, fy: 5, cx: 1, cy: 1}", "intrinsics.fx"),
                      ("depth_scal: 1000", "depth_scal"), ("depth_range: {min: 4, max: 1}", "below max"),
                      ("registration: kinect", "unknown registration"), ("[1, 2", "not valid YAML"),
                      ("- 1\n- 2", "expected a mapping")]:
        y.write_text(body)
        with pytest.raises(CameraModelError, match=msg):
            load_camera_file(y)
    with pytest.raises(CameraModelError, match="cannot read"):
        load_camera_file(tmp_path / "none.yaml")
    with pytest.raises(CameraModelError, match="fx,fy,cx,cy"):
        camera_options(intrinsics="525,525,319.5")
    with pytest.raises(CameraModelError, match="MIN,MAX"):
        camera_options(depth_range="3,1")
    with pytest.raises(CameraModelError, match="outside"):
        Pinhole(fx=500, fy=500, cx=900, cy=240).at(640, 480)
    with pytest.raises(CameraModelError, match="for 320x240 images"):
        Pinhole(fx=500, fy=500, cx=160, cy=120, width=320, height=240).at(640, 480)


def test_the_worker_takes_the_range_of_frames_that_name_no_camera(tmp_path):
    from perception_worker.config import PipelineConfig
    from perception_worker.pipeline import Pipeline

    assert worker_sensor(None) is None
    s = worker_sensor(CameraSpec(name="d455", depth_range={"min": 0.4, "max": 6.0}))
    assert (s.name, s.min_range, s.max_range) == ("d455", 0.4, 6.0)
    assert worker_sensor(None, "0.2,3").max_range == 3.0
    with pytest.raises(CameraModelError, match="no depth_range"):
        worker_sensor(CameraSpec(name="x"))
    cfg = PipelineConfig(depth_sensor=s)
    assert cfg.fingerprint() != PipelineConfig().fingerprint()  # cached per-frame results do not mix

    class _Msg:
        depth_sensor = None

    class _Frame:
        msg = _Msg()

    pipe = Pipeline.__new__(Pipeline)
    pipe.cfg = cfg
    assert pipe._sensor(_Frame()) == s
    _Frame.msg.depth_sensor = KINECT_V1
    assert pipe._sensor(_Frame()) == KINECT_V1  # a frame's own camera wins


# -- layouts: defaults only where the layout fixes them -----------------------------------------

@needs_seq
def test_a_7scenes_folder_gets_its_registration_but_not_when_it_carries_its_own_camera_file(tmp_path):
    seq = open_sequence(SEQ)
    assert seq.registration == SEVEN_SCENES_REGISTRATION and seq.camera.sensor == KINECT_V1
    assert round(seq.intrinsics.fx) == 529  # the colour camera's, through the registration
    own = tmp_path / "kitchen"
    own.mkdir()
    for n in FRAMES[:2]:
        for suffix in ("color.jpg", "depth.png", "pose.txt"):
            shutil.copy(SEQ / f"frame-{n:06d}.{suffix}", own / f"frame-{n:06d}.{suffix}")
    shutil.copy(SEQ / "camera-intrinsics.txt", own)
    (own / "camera.yaml").write_text("name: registered-kinect\ndepth_range: {min: 0.5, max: 4.5}\n")
    seq = open_sequence(own)
    assert seq.registration == REGISTERED and seq.intrinsics.fx == 585.0  # the folder's intrinsics, unregistered
    assert seq.camera.sensor.max_range == 4.5 and seq.camera.sources["intrinsics"] == "format"


@needs_seq
def test_a_tum_folder_with_its_own_camera_file_gets_its_intrinsics_scale_and_range(tmp_path):
    tum = tum_folder(tmp_path / "tum", lambda mm: mm, camera={
        "name": "dining-cam", "intrinsics": {"fx": 540.0, "fy": 541.0, "cx": 318.0, "cy": 242.0},
        "depth_scale": 1000, "depth_range": {"min": 0.3, "max": 5.0}})
    src = RGBDReplaySource(tum, poses="icp", max_frames=1)
    cam = src.seq.camera
    assert cam.registration == REGISTERED and cam.depth_scale == 1000 and src.seq.intrinsics.fx == 540.0
    assert src.depth_sensor.name == "dining-cam" and src.depth_sensor.max_range == 5.0
    assert "intrinsics 540,541,318,242 (camera.json)" in cam.describe()
    with pytest.raises(SequenceError, match="camera.json"):
        (tum / "camera.json").write_text('{"intrinsics": {"fx": 540}}')
        open_sequence(tum)


# -- the plausibility check on transformed real frames ----------------------------------------

@needs_seq
def test_the_right_scale_plays_and_each_wrong_input_stops_with_its_cause(tmp_path):
    right = tum_folder(tmp_path / "right", as_tum)
    src = RGBDReplaySource(right, poses="icp", max_frames=1)  # 1/5000 m: the TUM format's own scale
    frame = next(iter(src)).capture()
    assert abs(float(np.median(frame.depth[frame.depth > 0])) * frame.depth_scale
               - float(np.median(_mm(FRAMES[0])[_mm(FRAMES[0]) > 0])) / 1000) < 0.01
    cases = [("mm", lambda mm: mm, "millimetres: pass --depth-scale 1000", "scale"),
             ("disparity", as_disparity, "disparity", "disparity"),
             ("disparity0", lambda mm: as_disparity(mm, 0), "disparity", "disparity"),
             # millimetres shifted by 3 bits read as 1/5000 m: a room 1.6 times too deep, plausible but wrong
             ("shifted", as_shifted, "--depth-shift 3 --depth-scale 1000", "bit_shift")]
    for name, fn, line, cause in cases:
        folder = tum_folder(tmp_path / name, fn)
        with pytest.raises(DepthCheckFailed, match=line) as e:
            RGBDReplaySource(folder, poses="icp")
        assert e.value.cause == cause and "\n" not in str(e.value)
    with pytest.raises(DepthCheckFailed, match="pass --depth-shift 3$"):
        RGBDReplaySource(tmp_path / "shifted", poses="icp", camera=camera_options(depth_scale=1000.0))
    # the fixes the lines name make the inputs play, with the depth the real frames have
    for name, opts in [("mm", camera_options(depth_scale=1000.0)),
                       ("shifted", camera_options(depth_scale=1000.0, depth_shift=3))]:
        src = RGBDReplaySource(tmp_path / name, poses="icp", camera=opts, max_frames=1)
        _, depth = src.seq.read(src.seq.frames[0])
        assert np.array_equal(depth, _mm(FRAMES[0]))


@needs_seq
def test_millimetres_read_as_tum_are_caught_by_the_check_and_by_the_command(tmp_path):
    from robot_agent.cli import app

    folder = tum_folder(tmp_path / "mm", lambda mm: mm)
    res = CliRunner().invoke(app, ["replay-rgbd", str(folder), "--max-frames", "2"])
    assert res.exit_code == 2
    err = [ln for ln in res.output.splitlines() if "error" in ln]
    assert len(err) == 1 and "depth looks like millimetres: pass --depth-scale 1000" in err[0]
    # the check is what stops it: without it the sequence opens (and would play a world 5x too small)
    assert RGBDReplaySource(folder, poses="icp", check=False).seq.depth_scale == 1 / 5000


@needs_seq
def test_the_real_frames_pass_and_a_sparse_depth_does_not():
    mm = [_mm(n) for n in FRAMES]
    assert check_depth(mm, 1000.0).ok
    assert check_depth([as_tum(m) for m in mm], 5000.0).ok
    sparse = [np.where(np.random.default_rng(0).random(m.shape) < 0.1, m, 0).astype(np.uint16) for m in mm]
    r = check_depth(sparse, 1000.0)
    assert not r.ok and r.cause == "sparse"
    far = check_depth([m * 0 + 60001 for m in mm], 1000.0)
    assert not far.ok and far.cause in ("scale", "range")


@needs_seq
def test_the_kitchen_with_its_intrinsics_passes_the_focal_check_and_20_percent_off_stops():
    """The real redkitchen (read in place, 8 frames spread over it): its own intrinsics (585) agree with its
    right angles; fx and fy 20 % off stop with the scale; a 848x480 camera's intrinsics stop on the principal
    point. (Over 32 sets of 8 of its frames, none stops or warns with 585; 32/32 stop at x0.8; x1.2 21 stop,
    10 warn.)"""
    src = RGBDReplaySource(SEQ, poses="dataset")
    assert src.intrinsics_check.cause == "ok" and src.intrinsics_check.scale == pytest.approx(1.0, abs=0.06)
    assert src.warnings == []
    for s in (0.8, 1.2):
        with pytest.raises(DepthCheckFailed, match="check --intrinsics / the camera file$") as e:
            RGBDReplaySource(SEQ, poses="dataset", camera=camera_options(f"{585 * s},{585 * s},320,240"))
        assert e.value.cause == "focal_scale"
        assert float(re.search(r"looks about ([0-9.]+)x too", str(e.value)).group(1)) == pytest.approx(s, abs=0.05)
    with pytest.raises(DepthCheckFailed, match="principal point") as e:
        RGBDReplaySource(SEQ, poses="dataset", camera=camera_options("420,420,423.5,239.5"))
    assert e.value.cause == "principal_point"
