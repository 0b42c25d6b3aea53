"""Cuts at the doorway (shared/places.py, ``doors=True``): a scene classifier that names the next
room only some way past the door would hand that stretch to the room behind; the cut moves to
the narrow passage the robot went through on its way to the label change, and stays at the
change where there is no such passage (an open boundary)."""
import math

import numpy as np

from shared.places import PlaceMapBuilder

ANGLES = np.linspace(-math.pi, math.pi, 360, endpoint=False)


def _scan(x0: float, y0: float, wall: bool) -> np.ndarray:
    """Ranges from (x0, y0) in two 4 m x 4 m rooms side by side (x in -4..0 and 0..4, y in -2..2);
    with ``wall``, a wall at x = 0 with a 1 m door at |y| < 0.5."""
    out = []
    for a in ANGLES:
        c, s = math.cos(a), math.sin(a)
        ts = []
        for wall_x in (-4.0, 0.0, 4.0) if wall else (-4.0, 4.0):
            if abs(c) > 1e-9:
                t = (wall_x - x0) / c
                if t > 1e-6 and abs(y0 + t * s) <= 2.0 and not (wall_x == 0.0 and abs(y0 + t * s) < 0.5):
                    ts.append(t)
        for wall_y in (-2.0, 2.0):
            if abs(s) > 1e-9:
                t = (wall_y - y0) / s
                if t > 1e-6 and -4.0 <= x0 + t * c <= 4.0:
                    ts.append(t)
        out.append(min(ts))
    return np.asarray(out, np.float32)


def _drive(wall: bool, doors: bool, late: float = 1.5) -> PlaceMapBuilder:
    """From (-3, 0) to (3, 0) through the door; the label turns to kitchen only at x = ``late``."""
    b = PlaceMapBuilder(resolution=0.1, cuts=True, doors=doors)
    for k, x in enumerate(np.arange(-3.0, 3.01, 0.1)):
        label = "hallway" if x < late else "kitchen"
        if k % 5 == 0:
            b.observe((x, 0.0, 0.0), label, _scan(x, 0.0, wall), -math.pi, 2 * math.pi / 360, 20.0)
        else:
            b.visit((x, 0.0, 0.0), label)
    return b


def test_a_late_label_change_is_moved_back_to_the_door():
    late = _drive(wall=True, doors=False).snapshot()
    at_door = _drive(wall=True, doors=True).snapshot()
    inside_b = (0.8, 1.5)  # in the kitchen, between its door and where the classifier named it
    assert late.label_at(inside_b)[0] == "hallway"  # the cut at the late change hands it to the hallway
    assert at_door.label_at(inside_b)[0] == "kitchen"
    for m in (late, at_door):
        assert m.label_at((-2.0, 1.5))[0] == "hallway" and m.label_at((3.0, -1.5))[0] == "kitchen"


def test_without_a_narrow_passage_the_cut_stays_at_the_label_change():
    b = _drive(wall=False, doors=True)
    walls = np.zeros_like(b.snapshot().occupied)  # nothing narrows the path either
    assert b._doorway(0, b.snapshot().occupied) is None and b._doorway(0, walls) is None
    same = _drive(wall=False, doors=False).snapshot()
    m = b.snapshot()
    assert (m.label == same.label).all()
    assert m.label_at((0.8, 1.5))[0] == "hallway"  # the labels are all it has to go on
