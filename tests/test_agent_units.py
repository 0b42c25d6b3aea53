"""The agent's parts without Zenoh: selector checks, the command executor, the pipeline's store/publish decisions."""
from __future__ import annotations

import math
import queue

import numpy as np
import pytest

from robot_agent.executor import Executor
from robot_agent.service import SelectorError, check_selector
from shared.geometry import Pose2D
from shared.messages import Command, Target


@pytest.mark.parametrize("ke", ["robots/husky1/obs/**", "robots/husky1/obs/kitchen/rgbd/**", "robots/*/obs/*/scan/*",
                                "robots/husky1/obs/*/rgbd/$*07", "robots/husky1/obs/unknown/odom/000012",
                                "robots/husky1/**", "**/rgbd/**", "robots/husky1/obs/kitchen/**"])
def test_good_selectors(ke):
    assert check_selector(ke, {}) is None


@pytest.mark.parametrize("ke, params, why", [
    ("robots/husky1/obs/kitchenette/rgbd/**", {}, "unknown scene label"),
    ("robots/husky1/obs/kitchen/camera/*", {}, "unknown sensor"),
    ("robots/husky1/obs/kitchen/rgbd/abc", {}, "not a number"),
    ("robots/husky1/obs/kitchen", {}, "cannot match"),
    ("robots/husky1/obs/**", {"_time": "[3..1]"}, "start after end"),
    ("robots/husky1/obs/**", {"_time": "yesterday"}, "_time"),
    ("robots/husky1/obs/**", {"limit": "3"}, "unknown selector parameter"),
    ("robots/husky1/obs/**", {"_parts": "rgb"}, "_parts=rgb: expected one of all, color, depth"),
])
def test_bad_selectors(ke, params, why):
    with pytest.raises(SelectorError, match=why):
        check_selector(ke, params)


def test_rgbd_parts_keep_one_image_and_leave_other_payloads_alone():
    from perception_worker.frame import encode_rgbd
    from shared.camera import D435, DEFAULT_EXTRINSICS
    from shared.messages import RGBD, decode, encode, observation_digest, rgbd_part

    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (D435.height, D435.width, 3), np.uint8)
    depth = rng.uniform(0.5, 5.0, (D435.height, D435.width)).astype(np.float32)
    full = encode(encode_rgbd("husky1", 7, "kitchen", Pose2D(1, 2, 0.5), rgb, depth, D435, DEFAULT_EXTRINSICS))
    colour, only_depth = decode(rgbd_part(full, "color"), RGBD), decode(rgbd_part(full, "depth"), RGBD)
    whole = decode(full, RGBD)
    assert colour.color_jpeg == whole.color_jpeg and colour.depth_png == b""
    assert only_depth.depth_png == whole.depth_png and only_depth.color_jpeg == b""
    assert (colour.seq, colour.pose, only_depth.intrinsics) == (7, whole.pose, whole.intrinsics)
    assert len(rgbd_part(full, "color")) < 0.5 * len(full)  # the depth image is most of the bytes
    assert rgbd_part(full, "all") is full and rgbd_part(b"\x00garbage", "color") == b"\x00garbage"
    assert observation_digest(full) != observation_digest(rgbd_part(full, "color"))


def test_time_range_is_parsed():
    assert check_selector("robots/husky1/obs/**", {"_time": "[1.5..2.5]"}) == (1.5, 2.5)


class Robot:
    def __init__(self, pose: Pose2D):
        self.pose = pose
        self.statuses: queue.Queue = queue.Queue()


def run_executor(cmds, start=Pose2D(0.0, 0.0, 0.0), rate=50.0, **kw):
    r = Robot(start)

    def set_pose(p):
        r.pose = p

    ex = Executor("husky1", lambda: r.pose, set_pose, r.statuses.put, speed=0.5, yaw_rate=0.8, rate=rate, **kw)
    try:
        for c in cmds:
            ex.submit(c)
        out = []
        while True:
            st = r.statuses.get(timeout=20)
            out.append(st)
            if st.command_id == cmds[-1].id and st.state in ("arrived", "failed", "cancelled"):
                return r, out
    finally:
        ex.close()


def nav(cid, x, y, robot="husky1"):
    return Command(id=cid, robot=robot, target=Target(id="o1", cls="cup", center=[x, y, 0.4]))


def test_navigate_reports_progress_and_stops_short_of_the_target():
    r, out = run_executor([nav("c1", 3.0, 4.0)])
    states = [s.state for s in out]
    assert states[0] == "accepted" and states[-1] == "arrived" and "moving" in states
    prog = [s.progress for s in out]
    assert prog == sorted(prog) and prog[-1] == 1.0
    assert math.hypot(3.0 - r.pose.x, 4.0 - r.pose.y) == pytest.approx(0.6, abs=1e-6)
    assert r.pose.yaw == pytest.approx(math.atan2(4.0, 3.0))


def test_new_command_cancels_the_running_one_and_bad_ones_fail():
    r, out = run_executor([nav("c1", 30.0, 0.0), nav("c2", 0.0, 2.0)], rate=5.0)
    by = {}
    for s in out:
        by.setdefault(s.command_id, []).append(s.state)
    assert by["c1"][-1] == "cancelled" and by["c2"][-1] == "arrived"
    _, out = run_executor([nav("c3", 0.0, 1.0, robot="other")])
    assert out[-1].state == "failed" and "other" in out[-1].message
    _, out = run_executor([Command(id="c4", robot="husky1", target=None)])
    assert out[-1].state == "failed" and "without a target" in out[-1].message
    _, out = run_executor([nav("c5", 500.0, 0.0)], bounds=(-1, -1, 30, 20))
    assert out[-1].state == "failed" and "outside the site" in out[-1].message


def test_payload_cache_evicts_least_recently_used():
    from robot_agent.service import PayloadCache

    c = PayloadCache(10)
    c.put("a", b"1234")
    c.put("b", b"1234")
    assert c.get("a") == b"1234"  # a is now the most recent
    c.put("c", b"1234")  # 12 bytes > 10: b goes
    assert c.get("b") is None and c.get("a") == b"1234" and c.get("c") == b"1234"
    c.put("big", b"x" * 11)  # larger than the cache: not kept
    assert c.get("big") is None
    off = PayloadCache(0)
    off.put("a", b"1")
    assert off.get("a") is None
