"""The focal-length check from the room's right angles (``shared/room_geometry.py``) on depth images of
a box room ray-cast here (walls, floor, ceiling; exact planes, 3 mm noise): the scale that makes the
planes perpendicular again is the focal length's error; a camera that sees no oblique pair cannot tell;
a principal point far off the image's centre stops."""
import math
import re

import numpy as np
import pytest

from shared.camera import Intrinsics
from shared.room_geometry import back_project, check_intrinsics, find_planes, warning_code

K = Intrinsics(640, 480, 525.0, 525.0, 319.5, 239.5)
ROOM = [((1, 0, 0), 0.0), ((1, 0, 0), 5.0), ((0, 1, 0), 0.0), ((0, 1, 0), 4.0), ((0, 0, 1), 0.0), ((0, 0, 1), 2.6)]


def room_depth(yaw_deg: float, pitch_deg: float, at=(1.0, 1.0, 1.4), planes=ROOM, seed: int = 0) -> np.ndarray:
    """Millimetre depth of a camera at ``at`` in a room of ``planes`` (n . x = d, world z up), looking along
    ``yaw_deg`` (from +x) tilted down by ``pitch_deg``, with the intrinsics ``K``."""
    yaw, pitch = math.radians(yaw_deg), math.radians(pitch_deg)
    fwd = np.array([math.cos(pitch) * math.cos(yaw), math.cos(pitch) * math.sin(yaw), -math.sin(pitch)])
    right = np.cross(fwd, [0, 0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    v, u = np.mgrid[0:K.height, 0:K.width]
    rays = (((u - K.cx) / K.fx)[..., None] * right + ((v - K.cy) / K.fy)[..., None] * down + fwd)  # z = 1 along fwd
    c = np.asarray(at, float)
    z = np.full((K.height, K.width), np.inf)
    for n, d in planes:
        n = np.asarray(n, float) / np.linalg.norm(n)
        den = rays @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (d - n @ c) / den
        z = np.where((t > 0.05) & (t < z), t, z)
    z += np.random.default_rng(seed).normal(0, 0.003, z.shape)
    return np.where(np.isfinite(z), np.rint(z * 1000), 0).clip(0, 65535).astype(np.uint16)


def scaled(s: float) -> Intrinsics:
    return Intrinsics(K.width, K.height, K.fx * s, K.fy * s, K.cx, K.cy)


@pytest.fixture(scope="module")
def corners():
    """Three views into the room's far corners, the camera tilted down (floor-wall pairs tell too)."""
    return [room_depth(45, 20), room_depth(35, 15), room_depth(55, 25)]


def test_the_planes_of_a_room_are_found_thin_and_wide(corners):
    planes = find_planes(back_project(corners[0], K, 0.001))
    assert len(planes) >= 3 and all(p.thickness < 0.01 and p.extent > 0.15 for p in planes)


@pytest.mark.parametrize("s", [0.8, 1.25])
def test_a_wrong_focal_length_is_found_and_stops_with_its_scale(corners, s):
    res = check_intrinsics(corners, scaled(s), 0.001)
    assert not res.ok and res.cause == "focal_scale", res
    assert res.scale == pytest.approx(s, rel=0.03)
    assert res.agreeing >= 3 and res.frames >= 2 and res.agreeing_at_1 == 0
    word = "large" if s > 1 else "small"
    assert re.search(rf"looks about {s:.2f}x too {word} \(fx ≈ 52\d", res.line), res.line


def test_the_right_focal_length_passes_and_one_frame_only_warns(corners):
    res = check_intrinsics(corners, K, 0.001)
    assert res.ok and res.cause == "ok" and res.scale == pytest.approx(1.0, abs=0.02) and warning_code(res) is None
    one = check_intrinsics(corners[:1], scaled(0.8), 0.001)
    assert one.ok and one.cause == "focal_scale_suspect" and warning_code(one) == "intrinsics_suspect"
    assert one.line.startswith("[intrinsics_suspect]") and "one frame" in one.line


def test_a_level_camera_facing_a_wall_cannot_tell():
    """Looking straight along the room's axis, level: every plane's angle is the same at any focal length."""
    res = check_intrinsics([room_depth(0, 0)], scaled(0.8), 0.001)
    assert res.ok and res.cause == "cannot_tell" and warning_code(res) == "intrinsics_unverified"


def test_a_room_that_is_not_square_does_not_stop_the_right_camera():
    """One wall at 80° to its neighbours (a skewed room): the floor and the other walls still agree on 1."""
    skew = [*ROOM[:3], ((math.cos(math.radians(80)), math.sin(math.radians(80)), 0), 3.9), *ROOM[4:]]
    res = check_intrinsics([room_depth(45, 20, planes=skew), room_depth(35, 15, planes=skew)], K, 0.001)
    assert res.ok, res.line


def test_a_principal_point_of_another_image_size_stops():
    res = check_intrinsics([], Intrinsics(848, 480, 525.0, 525.0, 319.5, 239.5), 0.001)
    assert not res.ok and res.cause == "principal_point" and "another camera's" in res.line
