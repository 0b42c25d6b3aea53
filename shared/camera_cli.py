"""The camera options every command that reads RGB-D frames shares (``replay-rgbd``, ``realsense``,
``frame``, the perception worker, ``deploy.demo --real``): one spelling and one help text each."""
from __future__ import annotations

import typer

CAMERA_FILE = typer.Option("--camera", help="camera file (YAML or JSON: intrinsics fx/fy/cx/cy, depth_scale, "
                           "depth_shift, registration, depth_range min/max); default: the folder's camera.yaml / "
                           "camera.json, else the layout's own camera", dir_okay=False)
INTRINSICS = typer.Option("--intrinsics", help="fx,fy,cx,cy in pixels (of the depth image, = the colour image's "
                          "when registered); names the camera, so the layout's own camera facts do not apply")
DEPTH_SCALE = typer.Option("--depth-scale", help="depth units per metre: 1000 for millimetres, 5000 for the TUM "
                           "format (default: the layout's)", min=1e-6)
DEPTH_SHIFT = typer.Option("--depth-shift", help="bits the stored depth values are shifted left by", min=0, max=8)
DEPTH_RANGE = typer.Option("--depth-range", help="MIN,MAX metres of depth the sensor measures reliably "
                           "(default: the camera file's, else the layout's camera, else 0.1,10)")
DEPTH_CHECK = typer.Option("--depth-check/--no-depth-check", help="check the first frames' depth (valid share, "
                           "the range floor and walls give) and stop with the likely cause when it is implausible")
INTRINSICS_CHECK = typer.Option("--intrinsics-check/--no-intrinsics-check", help="check the focal length against the "
                                "room's right angles (walls, floor, box faces) in frames spread over the input; stop "
                                "when they say it is wrong (one frame: warn), warn when they cannot tell")
POSE_CHECK = typer.Option("--pose-check/--no-pose-check", help="check that the dataset's poses move as its depth "
                          "does (ICP on frame pairs of the first seconds); stop naming the likely convention "
                          "(world-to-camera, OpenGL axes, y flip, w-first quaternions) when they disagree, warn "
                          "poses_unverified when the depth cannot tell")
POSE_CONVENTION = typer.Option("--pose-convention", help="how the dataset's pose files were written, when not "
                               "camera-to-world in OpenCV axes (x y z w quaternions): world-to-camera, opengl (camera "
                               "y up, z back), flip-y (ICL-NUIM), wxyz (quaternions w first), comma-separated; the "
                               "pose check names the one that fits")
CAMERA_HEIGHT = typer.Option("--camera-height", help="metres the camera stands above the floor (default: from the "
                             "first frame's depth, the lowest large horizontal layer; where it shows none, 1.5 m "
                             "with a floor_not_found warning)", min=0.01)
