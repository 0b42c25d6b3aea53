"""Rooms of free space named by their poses (shared/places.py, ``rooms=True``): a scene classifier
that calls the first metres of a room by another name must not split the room, and an open
boundary with no narrowing is still divided where the labels change."""
import math

import numpy as np

from shared.places import PlaceMapBuilder, room_segments

ANGLES = np.linspace(-math.pi, math.pi, 360, endpoint=False)


def _scan(x0: float, y0: float, walls: list[tuple[float, float, float, float]]) -> np.ndarray:
    """Ranges from (x0, y0) to the nearest of the wall segments (x1, y1, x2, y2)."""
    dx, dy = np.cos(ANGLES), np.sin(ANGLES)
    best = np.full(len(ANGLES), np.inf)
    for x1, y1, x2, y2 in walls:
        ex, ey = x2 - x1, y2 - y1
        den = dx * ey - dy * ex
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((x1 - x0) * ey - (y1 - y0) * ex) / den  # along the beam
            u = ((x1 - x0) * dy - (y1 - y0) * dx) / den  # along the wall
        hit = (np.abs(den) > 1e-12) & (t > 1e-6) & (u >= 0) & (u <= 1)
        best = np.where(hit & (t < best), t, best)
    return best.astype(np.float32)


def _box(x0: float, y0: float, x1: float, y1: float) -> list[tuple[float, float, float, float]]:
    return [(x0, y0, x1, y0), (x1, y0, x1, y1), (x1, y1, x0, y1), (x0, y1, x0, y0)]


# two 6 m x 6 m rooms side by side (x in -6..0 and 0..6, y in -3..3), joined by a 3 m opening at |y| < 1.5
TWO_ROOMS = _box(-6.0, -3.0, 6.0, 3.0) + [(0.0, -3.0, 0.0, -1.5), (0.0, 1.5, 0.0, 3.0)]
ONE_HALL = _box(-6.0, -3.0, 6.0, 3.0)  # the same floor with no wall between: an open boundary


def _drive(walls, labels, **options) -> PlaceMapBuilder:
    """From (-5, 0) to (5, 0) and back to (-5, 0), 0.1 m a step, a scan every 0.5 m;
    ``labels(x, outbound)`` is the robot's place label at x."""
    b = PlaceMapBuilder(resolution=0.1, **options)
    xs = [(x, True) for x in np.arange(-5.0, 5.01, 0.1)] + [(x, False) for x in np.arange(4.9, -5.01, -0.1)]
    for k, (x, out) in enumerate(xs):
        pose = (float(x), 0.0, 0.0 if out else math.pi)
        if k % 5 == 0:
            b.observe(pose, labels(x, out), _scan(x, 0.0, walls), -math.pi, 2 * math.pi / 360, 20.0)
        else:
            b.visit(pose, labels(x, out))
    return b


def _storage_called_conference_first(x: float, outbound: bool) -> str:
    """The kitchen (x < 0) is named right; the room beyond the opening is called conference_room for
    its first 2.5 m on the way in, then storage, and storage all the way back."""
    if x < 0.0:
        return "kitchen"
    return "conference_room" if outbound and x < 2.5 else "storage"


IN_STORAGE = [(0.8, 2.2), (1.5, -2.0), (2.0, 1.0), (4.5, 2.0)]
IN_KITCHEN = [(-0.8, 2.2), (-3.0, -2.0), (-5.0, 1.0)]


def test_a_room_called_by_another_name_for_its_first_metres_keeps_one_name():
    cut = _drive(TWO_ROOMS, _storage_called_conference_first, cuts=True, doors=True).snapshot()
    rooms = _drive(TWO_ROOMS, _storage_called_conference_first, cuts=True, doors=True, rooms=True).snapshot()
    # cut where the labels change, the room's first metres go to another name (the opening is too wide to be a door)
    assert [cut.label_at(p)[0] for p in IN_STORAGE[:2]] != ["storage"] * 2
    assert [rooms.label_at(p)[0] for p in IN_STORAGE] == ["storage"] * len(IN_STORAGE)
    assert [rooms.label_at(p)[0] for p in IN_KITCHEN] == ["kitchen"] * len(IN_KITCHEN)
    assert rooms.label_at((0.3, 2.0))[0] == "storage" and rooms.label_at((-0.3, 2.0))[0] == "kitchen"  # at the opening
    x, y = rooms.free_point("storage")
    assert 0.5 < x < 6.0 and rooms.label_at((x, y))[0] == "storage"
    assert rooms.free_point("conference_room") is None  # no cell is named by the outvoted label


def test_an_open_boundary_is_divided_where_the_labels_change():
    def exact(x: float, outbound: bool) -> str:
        return "lobby" if x < 0.0 else "office"

    rooms_only = _drive(ONE_HALL, exact, rooms=True).snapshot()
    both = _drive(ONE_HALL, exact, cuts=True, doors=True, rooms=True).snapshot()
    # one room (nothing narrows): the labels alone must tell the two places apart
    assert len({rooms_only.label_at(p)[0] for p in [(-4.0, 2.0), (4.0, 2.0)]}) == 1
    for (x, y), want in [((-4.0, 2.0), "lobby"), ((-1.0, -2.0), "lobby"), ((1.0, 2.0), "office"), ((4.0, -2.0), "office")]:
        assert both.label_at((x, y))[0] == want


def test_room_segments_meet_at_the_doorway():
    res = 0.1
    free = np.zeros((62, 122), bool)  # two 6 m x 6 m rooms, a 0.2 m wall at x = 6 m with a 1.2 m door
    free[1:61, 1:121] = True
    free[:, 60:62] = False
    free[25:37, 60:62] = True
    rooms = room_segments(free, res)
    left, right = rooms[5:57, 5:55], rooms[5:57, 67:117]
    assert rooms.max() == 2 and (rooms[~free] == 0).all()
    assert len(np.unique(left)) == 1 and len(np.unique(right)) == 1 and left[0, 0] != right[0, 0]
    door = rooms[25:37, 58:64]  # the rooms meet within the door's depth
    assert set(np.unique(door[:, :2])) == {left[0, 0]} and set(np.unique(door[:, -2:])) == {right[0, 0]}
    # a single room with a pillar in the middle stays one room
    hall = np.zeros((62, 62), bool)
    hall[1:61, 1:61] = True
    hall[28:34, 28:34] = False
    assert room_segments(hall, res).max() == 1
