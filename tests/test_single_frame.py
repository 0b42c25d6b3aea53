"""``python -m deploy.frame``: one real redkitchen frame (colour + depth + a camera file) → the objects
with 3-D positions that agree with the depth under their boxes, JSON and an annotated PNG; a wrong
depth scale stops with the cause. Also ``deploy.demo --real``'s per-instruction outcome and camera
options, and ``replay-rgbd --poses auto``."""
import json
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
SEQ = DATA / "rgbd" / "7scenes-redkitchen"
NANODET = DATA / "models" / "nanodet-m-416-coco.onnx"
needs_data = pytest.mark.skipif(not (SEQ.is_dir() and NANODET.exists()),
                                reason=f"real RGB-D frames or NanoDet absent under {DATA} (not in the repository)")
CAMERA = ("name: 7scenes-kinect\nintrinsics: {fx: 585, fy: 585, cx: 320, cy: 240}\ndepth_scale: 1000\n"
          "registration: 7scenes\ndepth_range: {min: 0.5, max: 4.0}\n")


@needs_data
def test_one_frame_gives_objects_placed_where_the_depth_puts_them(tmp_path):
    from deploy.frame import app
    from robot_agent.rgbd_replay import SEVEN_SCENES_REGISTRATION, register_depth
    from shared.camera import Intrinsics

    cam = tmp_path / "camera.yaml"
    cam.write_text(CAMERA)
    out = tmp_path / "out"
    color, depth = SEQ / "frame-000000.color.jpg", SEQ / "frame-000000.depth.png"
    res = CliRunner().invoke(app, [str(color), str(depth), "--detector", f"nanodet:{NANODET}", "--camera", str(cam),
                                   "--out", str(out)])
    assert res.exit_code == 0, res.output
    doc = json.loads((out / "frame.json").read_text())
    assert doc["objects"] and {o["class"] for o in doc["objects"]} >= {"cup"}
    png = cv2.imread(str(out / "frame.png"))
    assert png.shape == (480, 640, 3) and not np.array_equal(png, cv2.imread(str(color)))  # boxes drawn
    raw = cv2.imread(str(depth), cv2.IMREAD_UNCHANGED)
    raw[raw == 65535] = 0
    reg = register_depth(raw, Intrinsics(640, 480, 585, 585, 320, 240), SEVEN_SCENES_REGISTRATION) / 1000.0
    for o in doc["objects"]:
        x0, y0, x1, y1 = (int(v) for v in o["box"])
        cx, cy, hw, hh = (x0 + x1) // 2, (y0 + y1) // 2, max(2, (x1 - x0) // 6), max(2, (y1 - y0) // 6)
        core = reg[cy - hh:cy + hh, cx - hw:cx + hw]
        near = float(np.median(core[core > 0]))
        # the object's centre lies within 0.3 m of the depth its box's core reads (give or take half its extent:
        # the core of a table's box reads its middle, its centre lies between its near and far edge)
        assert abs(o["camera_xyz"][2] - near) < 0.3 + 0.5 * max(o["size"][:2]), (o, near)
        assert o["level_xyz"][2] > 0.3  # above the floor (the cup on the table, the chair's back)
    bad = CliRunner().invoke(app, [str(color), str(depth), "--detector", f"nanodet:{NANODET}", "--camera", str(cam),
                                   "--depth-scale", "5000", "--out", str(tmp_path / "bad")])
    assert bad.exit_code == 2 and "depth looks like millimetres: pass --depth-scale 1000" in bad.output
    none = CliRunner().invoke(app, [str(color), str(depth), "--detector", f"nanodet:{NANODET}"])
    assert none.exit_code == 2 and "no intrinsics" in none.output


def test_the_demo_reports_a_command_or_a_refusal_per_instruction_and_passes_the_camera_on():
    from deploy.demo import RealCamera, outcome

    target = SimpleNamespace(cls="chair", center=[1.23456, -0.5, 0.4])
    got = outcome(SimpleNamespace(command=SimpleNamespace(target=target), no_match=None))
    assert got == {"command": {"class": "chair", "centre": [1.235, -0.5, 0.4]}}
    refused = outcome(SimpleNamespace(command=None, no_match="there is no monitor in the world model"))
    assert refused["refusal"]["sentence"].startswith("there is no monitor") and refused["refusal"]["code"]
    args = RealCamera(Path("cam.yaml"), "500,500,320,240", 1000.0, None, "0.3,5").args()
    assert args[:1] == ["--camera"] and args[2:] == ["--intrinsics", "500,500,320,240", "--depth-scale", "1000.0",
                                                     "--depth-range", "0.3,5"]
    assert RealCamera().args() == []
    assert RealCamera(depth_check=False, intrinsics_check=False, camera_height=0.45).args() == [
        "--camera-height", "0.45", "--no-depth-check", "--no-intrinsics-check"]  # the demo's way past a false stop


@needs_data
def test_poses_auto_takes_the_dataset_poses_when_the_folder_has_them(tmp_path):
    from robot_agent.rgbd_replay import RGBDReplaySource
    from tests.test_camera_model import as_tum, tum_folder

    assert RGBDReplaySource(SEQ, max_frames=1).poses == "dataset"
    assert RGBDReplaySource(tum_folder(tmp_path / "t", as_tum), max_frames=1).poses == "icp"
