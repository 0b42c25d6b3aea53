"""One RGB-D frame → the objects in it with their 3-D positions: ``python -m deploy.frame COLOR DEPTH``.

The frame goes through what a replayed sequence goes through: the camera model (a camera file,
``--intrinsics``, ``--depth-scale`` ...; :mod:`shared.camera_model`), the depth plausibility check
(:mod:`shared.depth_check`: the depth's statistics, then the detected objects' sizes against their
classes'), the focal-length check (:mod:`shared.room_geometry`: the room's right angles; one frame only
warns), the colour-to-depth registration, levelling (floor from the frame's
largest horizontal plane), and the perception worker's pipeline (detector, depth denoising, box).
Writes ``frame.json`` (each object: class, score, box, its centre in the camera's optical frame
— x right, y down, z forward, metres — its distance, and its centre and size in the levelled frame:
z up from the floor) and ``frame.png`` (the colour image with each object's box, class and distance).
A wrong input exits 2 with one line naming the cause.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import cv2
import numpy as np
import typer

from detectors import load_detector, parse_detector_spec
from perception_worker.config import CLASS_EXTENT, PipelineConfig
from perception_worker.frame import Frame
from perception_worker.pipeline import Pipeline
from perception_worker.plan import Plan
from robot_agent.rgbd_replay import (
    FLOOR_NOT_FOUND,
    base_and_extrinsics,
    color_intrinsics,
    floor_warning,
    levelling,
    register_depth,
)
from shared.camera_cli import (
    CAMERA_FILE,
    CAMERA_HEIGHT,
    DEPTH_CHECK,
    DEPTH_RANGE,
    DEPTH_SCALE,
    DEPTH_SHIFT,
    INTRINSICS,
    INTRINSICS_CHECK,
)
from shared.camera_model import CameraModel, CameraModelError, CameraSpec, camera_options, load_camera_file, resolve
from shared.depth_check import check_depth, check_sizes, object_size_ratios
from shared.messages import RGBD, encode
from shared.room_geometry import check_intrinsics, warning_code

app = typer.Typer(add_completion=False, help=__doc__, rich_markup_mode=None)


class FrameInputError(ValueError):
    """An input that cannot be used; the message says which and why."""


def read_pair(color: Path, depth: Path) -> tuple[np.ndarray, np.ndarray]:
    """(colour RGB uint8, depth uint16 as stored) of one frame; :class:`FrameInputError` naming the file."""
    bgr = cv2.imread(str(color), cv2.IMREAD_COLOR)
    if bgr is None:
        raise FrameInputError(f"{color}: not a readable colour image")
    d = cv2.imread(str(depth), cv2.IMREAD_UNCHANGED)
    if d is None or d.ndim != 2 or d.dtype != np.uint16:
        raise FrameInputError(f"{depth}: not a single-channel 16-bit depth PNG")
    if d.shape != bgr.shape[:2]:
        raise FrameInputError(f"{color.name} is {bgr.shape[1]}x{bgr.shape[0]}, {depth.name} {d.shape[1]}x{d.shape[0]}")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), d


def frame_message(rgb: np.ndarray, raw_depth: np.ndarray, camera: CameraModel,
                  camera_height: float | None = None) -> tuple[RGBD, np.ndarray, str]:
    """The frame as the robot would send it (registered depth, colour intrinsics, levelled extrinsics),
    its camera-to-level 4x4 and where the floor came from ("given" | "depth" | "assumed")."""
    h, w = raw_depth.shape
    depth = raw_depth.copy()
    depth[depth == 65535] = 0
    if camera.depth_shift:
        depth >>= camera.depth_shift
    k_depth = camera.depth_intrinsics(w, h)
    depth = register_depth(depth, k_depth, camera.registration, camera.metres_per_unit)
    k = color_intrinsics(k_depth, camera.registration)
    cam_to_level, floor_from = levelling(np.eye(4), depth, k, camera.metres_per_unit, camera.depth_range.max,
                                         camera_height=camera_height)
    base, extr = base_and_extrinsics(cam_to_level)
    ok, jpg = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 95])
    ok2, png = cv2.imencode(".png", depth)
    if not (ok and ok2):
        raise FrameInputError("the frame's images cannot be encoded")
    msg = RGBD(robot="frame", seq=0, stamp=0.0, scene="frame", pose=list(base.as_tuple()), intrinsics=k.as_list(),
               extrinsics=[float(v) for v in extr.ravel()], color_jpeg=jpg.tobytes(), depth_png=png.tobytes(),
               depth_scale=camera.metres_per_unit, depth_sensor=camera.sensor)
    return msg, cam_to_level, floor_from


def frame_intrinsics(raw_depth: np.ndarray, camera: CameraModel) -> tuple[dict, list[dict]]:
    """The focal-length check on the frame's depth (:mod:`shared.room_geometry`): ``frame.json``'s ``intrinsics``
    entry and its coded warnings; :class:`FrameInputError` when it stops (a principal point off the image's
    centre). One frame never stops on the angles alone: too little evidence, it warns."""
    depth = raw_depth.copy()
    depth[depth == 65535] = 0
    if camera.depth_shift:
        depth >>= camera.depth_shift
    h, w = depth.shape
    res = check_intrinsics([depth], camera.depth_intrinsics(w, h), camera.metres_per_unit,
                           max_range=min(camera.depth_range.max, 8.0))
    if not res.ok:
        raise FrameInputError(res.line)
    code = warning_code(res)
    entry = {"check": res.cause, "scale": None if np.isnan(res.scale) else round(res.scale, 3), "pairs": res.pairs,
             "agreeing": res.agreeing, "agreeing_at_1": res.agreeing_at_1}
    return entry, ([{"code": code, "line": res.line}] if code else [])


def frame_objects(rgb: np.ndarray, raw_depth: np.ndarray, camera: CameraModel, detector, classes=None,
                  check: bool = True, cfg: PipelineConfig | None = None, camera_height: float | None = None,
                  intrinsics_check: bool = True) -> dict:
    """The objects of one frame with their 3-D positions (the ``frame.json`` document)."""
    intrinsics, warnings = {"check": "off"}, []
    if check:
        res = check_depth([raw_depth], camera.depth_scale, camera.depth_shift)
        if not res.ok:
            raise FrameInputError(res.line)
        if intrinsics_check:
            intrinsics, warnings = frame_intrinsics(raw_depth, camera)
    msg, cam_to_level, floor_from = frame_message(rgb, raw_depth, camera, camera_height)
    frame = Frame.from_payload(encode(msg))
    asked = tuple(classes) if classes else tuple(detector.classes)
    if check:  # the depth scale again, from the objects: each class has a size (millimetres read as 1/5000 m pass above)
        k = frame.intrinsics
        ratios = object_size_ratios([(d.cls, d.box) for d in detector.detect(frame.rgb, asked)], frame.depth,
                                    k.fx, k.fy, 1.0, CLASS_EXTENT)
        sizes = check_sizes(ratios, camera.depth_scale)
        if not sizes.ok:
            raise FrameInputError(sizes.line)
    result = Pipeline(detector, cfg or PipelineConfig()).process(frame, Plan(asked, denoise=True, bbox=True))
    cam_from_base = np.linalg.inv(frame.extrinsics)
    level_from_base = cam_to_level @ cam_from_base
    objects = []
    for o in result.objects:
        if o.center is None:
            continue
        c = np.append(np.asarray(o.center, float), 1.0)
        in_cam = (cam_from_base @ c)[:3]
        objects.append({"class": o.cls, "score": round(o.score, 3), "box": [round(v, 1) for v in o.box],
                        "camera_xyz": [round(float(v), 3) for v in in_cam],
                        "distance_m": round(float(np.linalg.norm(in_cam)), 3),
                        "level_xyz": [round(float(v), 3) for v in (level_from_base @ c)[:3]],
                        "size": None if o.size is None else [round(float(v), 3) for v in o.size],
                        "weak": o.weak})
    if floor_from == "assumed":
        warnings.append({"code": FLOOR_NOT_FOUND, "line": floor_warning()})
    return {"camera": camera.model_dump(), "camera_line": camera.describe(), "detections": result.detections,
            "floor": {"from": floor_from, "camera_height_m": round(float(cam_to_level[2, 3]), 3)},
            "intrinsics": intrinsics, "warnings": warnings, "objects": objects}


def annotate(rgb: np.ndarray, doc: dict, path: Path) -> Path:
    """The colour image with each object's box, class and distance."""
    img = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    for o in doc["objects"]:
        x0, y0, x1, y1 = (round(v) for v in o["box"])
        cv2.rectangle(img, (x0, y0), (x1, y1), (0, 200, 255), 2)
        label = f"{o['class']} {o['score']:.2f} {o['distance_m']:.2f} m"
        cv2.putText(img, label, (x0 + 2, max(12, y0 - 4)), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 3)
        cv2.putText(img, label, (x0 + 2, max(12, y0 - 4)), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1)
    cv2.imwrite(str(path), img)
    return path


@app.command()
def main(
    color: Annotated[Path, typer.Argument(help="colour image (JPEG/PNG)", dir_okay=False)],
    depth: Annotated[Path, typer.Argument(help="16-bit depth PNG", dir_okay=False)],
    detector: Annotated[str, typer.Option("--detector", help="nanodet:PATH or yolo:PATH (a COCO model)")],
    out: Annotated[Path, typer.Option(help="frame.json and frame.png go here")] = Path("out/frame"),
    classes: Annotated[str | None, typer.Option("--classes", help="comma-separated classes to report "
                                                "(default: every class the detector reports)")] = None,
    camera: Annotated[Path | None, CAMERA_FILE] = None,
    intrinsics: Annotated[str | None, INTRINSICS] = None,
    depth_scale: Annotated[float | None, DEPTH_SCALE] = None,
    depth_shift: Annotated[int | None, DEPTH_SHIFT] = None,
    depth_range: Annotated[str | None, DEPTH_RANGE] = None,
    depth_check: Annotated[bool, DEPTH_CHECK] = True,
    intrinsics_check: Annotated[bool, INTRINSICS_CHECK] = True,
    camera_height: Annotated[float | None, CAMERA_HEIGHT] = None,
) -> None:
    """Detect the objects of one RGB-D frame and place them in 3-D (JSON + annotated PNG)."""
    try:
        spec = load_camera_file(camera) if camera is not None else None
        model = resolve(CameraSpec(), CameraSpec(), spec, camera_options(intrinsics, depth_scale, depth_shift,
                                                                         depth_range),
                        file_name=camera.name if camera is not None else "camera file")
        rgb, raw = read_pair(color, depth)
        kind, path = parse_detector_spec(detector)
        det = load_detector(kind, path)
        doc = frame_objects(rgb, raw, model, det, classes.split(",") if classes else None, depth_check,
                            camera_height=camera_height, intrinsics_check=intrinsics_check)
    except (CameraModelError, FrameInputError, ValueError, OSError) as e:
        typer.echo(f"frame: error: {e}", err=True)
        raise typer.Exit(2) from None
    out.mkdir(parents=True, exist_ok=True)
    doc |= {"color": str(color), "depth": str(depth), "detector": detector}
    (out / "frame.json").write_text(json.dumps(doc, indent=1))
    annotate(rgb, doc, out / "frame.png")
    typer.echo(model.describe())
    for w in doc["warnings"]:
        typer.echo(f"frame: warning: {w['line']}", err=True)
    for o in doc["objects"]:
        x, y, z = o["camera_xyz"]
        typer.echo(f"{o['class']:<14} {o['score']:.2f}  camera ({x:+.2f}, {y:+.2f}, {z:.2f}) m  {o['distance_m']:.2f} m")
    typer.echo(f"{len(doc['objects'])} object(s); {out / 'frame.json'}, {out / 'frame.png'}")


if __name__ == "__main__":
    app()
