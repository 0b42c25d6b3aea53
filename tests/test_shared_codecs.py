import math

import msgpack
import numpy as np
import pytest

from shared import keyspace as ks
from shared.geometry import Pose2D, quaternion_to_yaw, yaw_to_quaternion
from shared.messages import RGBD, Command, DecodeError, Scan, Target, decode, encode


def test_obs_keys_roundtrip():
    k = ks.obs_key("husky1", "parking_lot", "rgbd", 123)
    assert k == "robots/husky1/obs/parking_lot/rgbd/000123"
    p = ks.parse_obs_key(k)
    assert (p.robot, p.scene, p.sensor, p.seq) == ("husky1", "parking_lot", "rgbd", 123)
    assert ks.obs_selector("husky1", "kitchen", "rgbd") == "robots/husky1/obs/kitchen/rgbd/*"


@pytest.mark.parametrize("bad", ["Husky", "a/b", "", "x*", "über"])
def test_bad_chunks_rejected(bad):
    with pytest.raises(ks.KeyError_):
        ks.obs_key(bad, "kitchen", "rgbd", 1)


def test_unknown_scene_and_sensor_rejected():
    with pytest.raises(ks.KeyError_, match="scene"):
        ks.obs_key("r", "attic", "rgbd", 1)
    with pytest.raises(ks.KeyError_, match="sensor"):
        ks.obs_key("r", "kitchen", "sonar", 1)


def _rgbd():
    return RGBD(robot="husky1", seq=3, stamp=1.5, scene="kitchen", pose=[1, 2, 0.3], intrinsics=[640, 480, 615, 615, 320, 240],
                extrinsics=list(np.eye(4).ravel()), color_jpeg=b"\xff\xd8jpeg", depth_png=b"\x89PNG")


def test_message_roundtrip():
    m = _rgbd()
    back = decode(encode(m), RGBD)
    assert back == m
    c = Command(id="c1", robot="husky1", target=Target(id="o3", cls="cup", color="red", center=[1, 2, 0.8], scene="kitchen"))
    assert decode(encode(c)) == c


@pytest.mark.parametrize(
    "payload, reason",
    [
        (b"", "empty"),
        (b"\xc1\xc1\xc1", "msgpack"),
        (msgpack.packb([1, 2, 3]), "map"),
        (msgpack.packb({"robot": "x"}), "schema"),
        (msgpack.packb({"schema": "cnlu.Nope/9"}), "unknown schema"),
        (msgpack.packb({"schema": "cnlu.RGBD/1", "robot": "x"}), "invalid cnlu.RGBD/1"),
    ],
)
def test_malformed_payloads_give_clear_errors(payload, reason):
    with pytest.raises(DecodeError, match=reason):
        decode(payload)


def test_wrong_schema_for_expected_type():
    with pytest.raises(DecodeError, match="expected schema"):
        decode(encode(_rgbd()), Scan)


def test_pose2d_algebra():
    a, b = Pose2D(1.0, 2.0, 0.5), Pose2D(-0.3, 0.7, -1.2)
    ab = a.compose(b)
    back = a.between(ab)
    assert np.allclose(back.as_tuple(), b.as_tuple())
    assert math.isclose(quaternion_to_yaw(*yaw_to_quaternion(2.0)), 2.0)
    assert np.allclose(a.transform_points([[0, 0]]), [[1.0, 2.0]])
