"""Helpers for the perception tests (no tests here): a rendered scene of known objects, served
by ``python -m experiments.route store DIR ROBOT ENDPOINT`` (:func:`experiments.route.write_store`
lays it out). The frames are rendered with the simulator's ray caster and boxes come from its
ground-truth id image (oracle detector).
"""
from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from perception_worker.frame import Frame, encode_rgbd  # noqa: E402
from simulator.oracle import OracleDetector, TestObject, render_views  # noqa: E402
from shared.camera import D435, DEFAULT_EXTRINSICS  # noqa: E402
from shared.geometry import Pose2D  # noqa: E402
from shared.keyspace import obs_key  # noqa: E402
from shared.messages import encode  # noqa: E402

# two rooms' worth of objects seen from a short drive: the "kitchen" frames look at the first
# group (x > 0), the "hallway" frames at the second (x < 0, robot turned around)
OBJECTS = [
    TestObject("cup", "blue", 2.0, 0.3), TestObject("cup", "red", 2.4, -0.7), TestObject("ball", "red", 2.6, 0.8),
    TestObject("chair", "green", 3.0, -0.1, 0.7), TestObject("suitcase", "black", 2.2, 1.3, 0.3),
    TestObject("cone", "orange", -2.5, 0.4), TestObject("umbrella", "yellow", -2.8, -0.6),
    TestObject("cup", "white", -2.2, -0.1), TestObject("ball", "blue", -2.0, 0.9),
]
POSES = {"kitchen": [Pose2D(0.0, 0.0, 0.0), Pose2D(0.3, 0.15, 0.08), Pose2D(0.6, -0.1, -0.06), Pose2D(0.2, -0.3, 0.15)],
         "hallway": [Pose2D(0.0, 0.0, 3.1416), Pose2D(-0.3, 0.1, 3.05), Pose2D(-0.5, -0.15, -3.08)]}


def true_objects(scene: str) -> list[TestObject]:
    return [o for o in OBJECTS if (o.x > 0) == (scene == "kitchen")]


def render_store(robot: str = "husky1", room: float = 8.0):
    """``[(key, payload)]`` for every frame and an oracle detector that knows them."""
    oracle = OracleDetector()
    items, seq = [], 0
    for scene, poses in POSES.items():
        for v in render_views(OBJECTS, poses, room=room, seed=seq):
            msg = encode_rgbd(robot, seq, scene, v.pose, v.rgb, v.depth, D435, DEFAULT_EXTRINSICS, stamp=float(seq))
            payload = encode(msg)
            oracle.register(Frame.from_payload(payload).rgb, v.labels)
            items.append((obs_key(robot, scene, "rgbd", seq), payload))
            seq += 1
    return items, oracle
