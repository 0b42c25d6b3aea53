"""Hand-made worlds and tiny corpora shared by the NLU tests."""
from __future__ import annotations

import numpy as np

from shared.geometry import Pose2D
from shared.world import WorldModel, WorldObject


def obj(oid, cls, color, x, y, scene):
    return WorldObject(id=oid, cls=cls, center=np.array([x, y, 0.5]), color=color, scene=scene)


def kitchen_office_world() -> WorldModel:
    """Robot at the origin. Cups: c1 (kitchen, 2 m, red), c2 (kitchen, 6 m, blue), c3 (office, 9 m, blue),
    c4 (office, 1 m, green). Balls: b1 (kitchen, 3 m, blue), b2 (hallway, 7 m, red)."""
    return WorldModel(objects=[
        obj("c1", "cup", "red", 2, 0, "kitchen"), obj("c2", "cup", "blue", 0, 6, "kitchen"),
        obj("c3", "cup", "blue", 9, 0, "office"), obj("c4", "cup", "green", 0, -1, "office"),
        obj("b1", "ball", "blue", 3, 0, "kitchen"), obj("b2", "ball", "red", -7, 0, "hallway"),
        obj("k1", "keyboard", "black", 4, 4, "office"),
    ], robot_pose=Pose2D(0.0, 0.0, 0.0))
