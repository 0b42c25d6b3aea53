"""Cameras the project never saw: TUM-layout folders rendered by the simulator at other resolutions and
intrinsics (640x480 fx 525 in 1/5000 m, 848x480 fx 420 and 1280x720 fx 910 in millimetres, each with a
camera file; one without groundtruth.txt), run through ``python -m deploy.frame`` with the project's
detector. Each placed object is compared with the simulator's true object centre; each wrong input
(depth scale, all-zero depth) must stop with the line naming the cause. Folders are written in
``tmp_path`` at test time (``tests/other_cameras.py``)."""
import json
import math
import re

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from deploy.frame import app
from robot_agent.rgbd_replay import DepthCheckFailed, RGBDReplaySource, SequenceError, floor_below
from shared.camera_model import camera_options
from shared.depth_check import check_depth
from shared.geometry import Pose2D
from tests.other_cameras import CAMERAS, object_under, object_views, placement_errors, world, write_folder

D415 = CAMERAS[1]  # 848x480, fx 420, millimetres
FLOOR = "floor_not_found"


def codes(doc: dict) -> set[str]:
    return {w["code"] for w in doc["warnings"]}


@pytest.fixture(scope="module")
def poses():
    return object_views(world(), k=5)[3:5]  # views of several chairs, a suitcase, a sink, cups


def run_frames(folder, frames, *opts):
    """(per frame: exit code, last output line, placement errors of the objects off the image border)."""
    out = []
    for color, depth, truth, ids in frames:
        r = CliRunner().invoke(app, [str(color), str(depth), "--detector", "cnlu", "--out", str(folder / "out"),
                                     "--camera", str(folder / "camera.json"), *opts])
        errs = []
        if r.exit_code == 0:
            objs = json.loads((folder / "out" / "frame.json").read_text())["objects"]
            m = 0.03 * ids.shape[1]  # an object cut by the image's border is placed by its visible part
            errs, _ = placement_errors([o for o in objs if o["box"][0] > m and o["box"][2] < ids.shape[1] - m],
                                       truth, ids)
        out.append((r.exit_code, r.output.strip().splitlines()[-1] if r.output.strip() else "", errs))
    return out


@pytest.mark.parametrize("camera", CAMERAS, ids=[c.name for c in CAMERAS])
def test_another_camera_places_its_objects_within_0_3_m_of_the_truth(tmp_path, poses, camera):
    f = write_folder(tmp_path / camera.name, camera, poses)
    res = run_frames(tmp_path / camera.name, f["frames"])
    assert all(code == 0 for code, _, _ in res), res
    errs = [e for _, _, es in res for e in es]
    assert len(errs) >= 2, res
    assert max(errs) <= 0.3 and np.median(errs) <= 0.2, errs


def test_millimetres_declared_as_1_5000_stop_with_the_line_naming_millimetres(tmp_path, poses):
    """Read at 5000 per metre, millimetre depth is a room 5 times smaller: plausible to the depth check,
    but every object 5 times smaller than its class; the size check names the unit."""
    f = write_folder(tmp_path / "mm", D415, poses)
    res = run_frames(tmp_path / "mm", f["frames"], "--depth-scale", "5000")
    assert all(code == 2 and "depth looks like millimetres: pass --depth-scale 1000" in line for code, line, _ in res), res


def test_1_5000_declared_as_millimetres_and_an_all_zero_depth_stop_with_their_causes(tmp_path, poses):
    tum = write_folder(tmp_path / "tum", D415, poses[:1], depth_of=lambda m: np.rint(m * 5000).astype(np.uint16))
    [(code, line, _)] = run_frames(tmp_path / "tum", tum["frames"], "--depth-scale", "1000")
    assert code == 2 and "pass --depth-scale 5000" in line, line
    zero = write_folder(tmp_path / "zero", D415, poses[:1], depth_of=lambda m: np.zeros(m.shape, np.uint16))
    [(code, line, _)] = run_frames(tmp_path / "zero", zero["frames"])
    assert code == 2 and "0 % of the depth pixels have a reading" in line, line
    with pytest.raises(SequenceError, match="0 % of the depth pixels"):
        RGBDReplaySource(tmp_path / "zero", camera_file=tmp_path / "zero" / "camera.json")


def test_a_folder_without_groundtruth_replays_with_depth_odometry(tmp_path, poses):
    write_folder(tmp_path / "nogt", CAMERAS[2], poses, groundtruth=False)
    src = RGBDReplaySource(tmp_path / "nogt", camera_file=tmp_path / "nogt" / "camera.json")
    assert src.poses == "icp" and len(src) == 2


@pytest.fixture(scope="module")
def corner_views():
    """Views that see two perpendicular walls (or box faces) at an angle: the room tells the focal length."""
    views = object_views(world(), k=12)
    return [views[i] for i in (0, 4, 11)]


def scaled(camera, s: float) -> str:
    k = camera.intrinsics
    return f"{k.fx * s},{k.fy * s},{k.cx},{k.cy}"


@pytest.mark.parametrize("s", [0.8, 1.2])
def test_intrinsics_20_percent_off_stop_the_replay_with_the_focal_scale(tmp_path, corner_views, s):
    """fx and fy 20 % off place objects up to 0.55 m sideways; the room's right angles say so before any frame
    plays: the replay stops with the scale the planes ask for, and plays with the right intrinsics."""
    from robot_agent.cli import app as robot_app

    f = tmp_path / "fx"
    write_folder(f, D415, corner_views)
    with pytest.raises(DepthCheckFailed) as e:
        RGBDReplaySource(f, camera_file=f / "camera.json", camera=camera_options(scaled(D415, s)))
    assert e.value.cause == "focal_scale", e.value
    found = float(re.search(r"looks about ([0-9.]+)x too (large|small)", str(e.value)).group(1))
    assert found == pytest.approx(s, abs=0.06) and ("large" if s > 1 else "small") in str(e.value)
    res = CliRunner().invoke(robot_app, ["replay-rgbd", str(f), "--camera", str(f / "camera.json"),
                                         "--intrinsics", scaled(D415, s), "--max-frames", "1"])
    err = [ln for ln in res.output.splitlines() if "error" in ln]
    assert res.exit_code == 2 and len(err) == 1 and "check --intrinsics / the camera file" in err[0], res.output
    # (views far apart, not a walk: their poses cannot be checked against the depth, tests/test_pose_check.py)
    ok = RGBDReplaySource(f, camera_file=f / "camera.json", pose_check=False)
    assert ok.intrinsics_check.cause == "ok" and ok.warnings == []
    skipped = RGBDReplaySource(f, camera_file=f / "camera.json", camera=camera_options(scaled(D415, s)),
                               intrinsics_check=False)
    assert skipped.intrinsics_check is None


def test_another_cameras_intrinsics_stop_with_the_principal_point(tmp_path, poses):
    f = write_folder(tmp_path / "other", D415, poses[:1])
    [(code, line, _)] = run_frames(tmp_path / "other", f["frames"], "--intrinsics", "525,525,319.5,239.5")
    assert code == 2 and "principal point (319.5, 239.5)" in line and "another camera's" in line, line
    with pytest.raises(DepthCheckFailed, match="another camera's") as e:
        RGBDReplaySource(tmp_path / "other", camera_file=tmp_path / "other" / "camera.json",
                         camera=camera_options("525,525,319.5,239.5"))
    assert e.value.cause == "principal_point"


def test_one_frame_with_intrinsics_20_percent_off_stays_within_0_3_m_or_says_so(tmp_path, poses, corner_views):
    """One frame is too little evidence to stop on (the redkitchen's single frames would stop 2-3 in 100): it
    warns with a coded reason, ``intrinsics_suspect`` with the scale where the room tells, else
    ``intrinsics_unverified``; never silently shifted."""
    folder = tmp_path / "fx"
    f = write_folder(folder, D415, [*corner_views[:1], *poses])
    docs = []
    for color, depth, truth, ids in f["frames"]:
        r = CliRunner().invoke(app, [str(color), str(depth), "--detector", "cnlu", "--out", str(folder / "out"),
                                     "--camera", str(folder / "camera.json"), "--intrinsics", scaled(D415, 0.8)])
        assert r.exit_code == 0, r.output
        doc = json.loads((folder / "out" / "frame.json").read_text())
        m = 0.03 * ids.shape[1]
        errs, _ = placement_errors([o for o in doc["objects"] if o["box"][0] > m and o["box"][2] < ids.shape[1] - m],
                                   truth, ids)
        said = codes(doc) & {"intrinsics_suspect", "intrinsics_unverified"}
        assert max(errs, default=0) <= 0.3 or said, (errs, doc["intrinsics"])
        assert all(f"[{c}]" in r.output for c in said)
        docs.append(doc)
    corner = docs[0]["intrinsics"]
    assert corner["check"] == "focal_scale_suspect" and corner["scale"] == pytest.approx(0.8, abs=0.06), corner


def test_a_low_camera_puts_its_objects_at_their_true_height(tmp_path, poses):
    f = write_folder(tmp_path / "low", D415, poses)
    w = world()
    for color, depth, _, ids in f["frames"]:
        r = CliRunner().invoke(app, [str(color), str(depth), "--detector", "cnlu", "--out", str(tmp_path / "out"),
                                     "--camera", str(tmp_path / "low" / "camera.json")])
        assert r.exit_code == 0, r.output
        doc = json.loads((tmp_path / "out" / "frame.json").read_text())
        assert doc["floor"]["from"] == "depth" and FLOOR not in codes(doc)
        assert doc["floor"]["camera_height_m"] == pytest.approx(0.45, abs=0.05)
        for o in doc["objects"]:
            ob = object_under(o["box"], ids, w.site)
            assert abs(o["level_xyz"][2] - (ob.z + ob.size[2] / 2)) <= 0.3, (o, ob.id)


def test_a_frame_without_floor_says_so_and_a_given_camera_height_places_it(tmp_path, poses):
    """The image's lower half blanked (no floor below the camera): the 1.5 m guess comes with a coded
    warning; ``--camera-height 0.45`` (the simulator's camera) gives the true heights, and no warning."""
    f = write_folder(tmp_path / "top", D415, poses[:1],
                     depth_of=lambda m: np.where(np.arange(m.shape[0])[:, None] < m.shape[0] * 0.55,
                                                 np.round(m * 1000), 0).astype(np.uint16))
    color, depth, _, ids = f["frames"][0]
    base = [str(color), str(depth), "--detector", "cnlu", "--out", str(tmp_path / "out"),
            "--camera", str(tmp_path / "top" / "camera.json")]
    r = CliRunner().invoke(app, base)
    assert r.exit_code == 0, r.output
    doc = json.loads((tmp_path / "out" / "frame.json").read_text())
    assert doc["floor"]["from"] == "assumed" and FLOOR in codes(doc)
    assert "[floor_not_found]" in r.output
    r = CliRunner().invoke(app, [*base, "--camera-height", "0.45"])
    assert r.exit_code == 0, r.output
    doc = json.loads((tmp_path / "out" / "frame.json").read_text())
    assert doc["floor"] == {"from": "given", "camera_height_m": 0.45} and FLOOR not in codes(doc)
    w = world()
    assert doc["objects"]
    for o in doc["objects"]:
        ob = object_under(o["box"], ids, w.site)
        assert abs(o["level_xyz"][2] - (ob.z + ob.size[2] / 2)) <= 0.3, (o, ob.id)


def test_the_floor_is_the_lowest_dense_layer_not_a_wall():
    rng = np.random.default_rng(0)
    clutter = rng.uniform(-1.0, 1.0, 15000)  # walls and furniture: an even spread of heights
    assert floor_below(clutter) is None
    for h in (0.3, 0.45, 1.5):
        assert floor_below(np.r_[rng.normal(-h, 0.01, 3000), clutter[clutter > -h]]) == pytest.approx(h, abs=0.02)
    assert floor_below(np.r_[rng.normal(-0.05, 0.005, 3000), clutter[clutter > 0]]) is None  # 5 cm down: not a floor


def _world_model(folder, frames, depth_scale: float | None):
    """The world model a worker builds from the folder's frames sent as a robot would send them, the robot
    declaring ``depth_scale`` units per metre (None: the camera file's)."""
    import cv2

    from deploy.frame import frame_message
    from detectors import load_detector
    from perception_worker.builder import WorldModelBuilder
    from perception_worker.config import FusionConfig, PipelineConfig
    from perception_worker.frame import Frame
    from perception_worker.pipeline import Pipeline
    from perception_worker.plan import Plan
    from shared.camera_model import CameraSpec, load_camera_file, resolve
    from shared.messages import encode

    model = resolve(CameraSpec(), CameraSpec(), load_camera_file(folder / "camera.json"),
                    camera_options(depth_scale=depth_scale))
    det = load_detector("cnlu")
    plan = Plan(tuple(det.classes), denoise=True, bbox=True)
    pipe, builder = Pipeline(det, PipelineConfig()), WorldModelBuilder(plan, None, FusionConfig())
    for i, (color, depth, _, _) in enumerate(frames):
        rgb = cv2.cvtColor(cv2.imread(str(color)), cv2.COLOR_BGR2RGB)
        msg, _, _ = frame_message(rgb, cv2.imread(str(depth), cv2.IMREAD_UNCHANGED), model)
        msg.seq = i
        r = pipe.process(Frame.from_payload(encode(msg)), plan)
        builder.add(r, 0)
    return builder.finish()


def test_a_worker_marks_a_world_model_whose_objects_are_5_times_too_small_and_the_nlu_refuses_it(tmp_path, poses,
                                                                                                    corner_views):
    """Millimetre depth declared as 1/5000 m passes the robot's depth check (a plausible room 5 times smaller;
    replay-rgbd has no detector): the worker's objects over the request measure 0.2 times their classes, so
    its world model carries ``depth_scale_suspect`` with the line naming the scale, through the message, and
    the NLU refuses with that code instead of answering from it. The right scale carries none."""
    from nlu_server.instruction import InstructionFailed
    from nlu_server.nlu import NLU
    from nlu_server.service import NLUService, ServiceSettings
    from shared.depth_check import DEPTH_SCALE_SUSPECT
    from shared.messages import InstructRequest, WorldModelMsg, decode, encode
    from shared.world import WorldModel

    f = write_folder(tmp_path / "mm", D415, [*poses, *corner_views])
    right = _world_model(tmp_path / "mm", f["frames"], None)
    assert right.input_codes == [] and not any(DEPTH_SCALE_SUSPECT in w for w in right.warnings)
    wrong = _world_model(tmp_path / "mm", f["frames"], 5000.0)
    assert wrong.input_codes == [DEPTH_SCALE_SUSPECT], wrong.warnings
    [line] = [w for w in wrong.warnings if DEPTH_SCALE_SUSPECT in w]
    assert "depth looks like millimetres: pass --depth-scale 1000" in line
    sent = WorldModel.from_msg(decode(encode(wrong.to_msg("husky1", worker="w1")), WorldModelMsg))
    assert sent.input_codes == [DEPTH_SCALE_SUSPECT]

    class _Session:
        def get(self, *a, **kw):
            return []

        def put(self, *a, **kw):
            pass

        def liveliness(self):
            return self

    svc = NLUService(_Session(), ServiceSettings(), NLU.load())
    svc.robot_alive = lambda robot: True
    svc.perceive = lambda robot, z, p, timeout, request_id="": sent
    with pytest.raises(InstructionFailed) as e:
        svc.handle(InstructRequest(text="go to the chair", robot="husky1", dry_run=True))
    assert e.value.code == DEPTH_SCALE_SUSPECT and "--depth-scale 1000" in str(e.value)
    svc.perceive = lambda robot, z, p, timeout, request_id="": right
    assert svc.handle(InstructRequest(text="go to the chair", robot="husky1", dry_run=True)).command is not None


def test_a_close_up_is_not_called_disparity(tmp_path):
    """A sink cabinet 0.9 m away filling the frame, right millimetre depth: its values (850-900) are what a room's
    Kinect disparity gives. Before, it stopped as "depth looks like disparity" (the wrong cause); now the planes
    decide: a close-up with a tilted surface plays, one facing the camera flat says it cannot tell which."""
    a = math.radians(110)  # 20° off the fridge's front, 0.95 m from it
    oblique = Pose2D(7.0 + 1.325 * math.cos(a), 0.45 + 1.325 * math.sin(a), a + math.pi)
    flat = Pose2D(13.0, 1.75, -math.pi / 2)  # facing the sink and the wall behind it
    f = write_folder(tmp_path / "close", D415, [oblique, flat])
    [(code_o, _, _), (code_f, line_f, _)] = run_frames(tmp_path / "close", f["frames"])
    assert code_o == 0
    assert code_f == 2 and "cannot tell raw disparity from a close-up" in line_f and "looks like disparity" not in line_f
    assert check_depth([cv2.imread(str(f["frames"][1][1]), cv2.IMREAD_UNCHANGED)], 1000.0).cause == \
        "disparity_or_closeup"
    [(code, _, errs)] = run_frames(tmp_path / "close", f["frames"][1:], "--no-depth-check")
    assert code == 0 and max(errs, default=0) <= 0.3
