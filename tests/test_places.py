"""The map of labelled places (shared/places.py): built from labelled scans of a drive, it gives
each object the room it stands in, and each camera view the rooms it covers."""
import math

import numpy as np
import pytest

from shared.places import UNKNOWN, PlaceMap, PlaceMapBuilder, camera_view
from shared.camera import D435, DEFAULT_EXTRINSICS
from shared.site import load_site, site_path
from simulator.driver import DriveConfig, RouteDriver
from simulator.world import SimWorld


def _two_rooms(label_b: str = "kitchen") -> PlaceMapBuilder:
    """Room A (x < 0) and room B (x > 0), 4 m x 4 m each, one wall at x = 0 with a 1 m door
    at |y| < 0.5; the robot scans from the middle of each room, labelled by the room."""
    b = PlaceMapBuilder(resolution=0.1)
    angles = np.linspace(-math.pi, math.pi, 360, endpoint=False)

    def scan(x0, y0):
        out = []
        for a in angles:
            c, s = math.cos(a), math.sin(a)
            ts = []
            for wall_x in (-4.0, 0.0, 4.0):  # vertical walls (the middle one has the door)
                if abs(c) > 1e-9:
                    t = (wall_x - x0) / c
                    y = y0 + t * s
                    if t > 0 and abs(y) <= 2.0 and not (wall_x == 0.0 and abs(y) < 0.5):
                        ts.append(t)
            for wall_y in (-2.0, 2.0):
                if abs(s) > 1e-9:
                    t = (wall_y - y0) / s
                    if t > 0 and -4.0 <= x0 + t * c <= 4.0:
                        ts.append(t)
            out.append(min(ts))
        return np.asarray(out, np.float32)

    for x0, label in ((-2.0, "hallway"), (-2.5, "hallway"), (2.0, label_b), (2.5, label_b)):
        b.observe((x0, 0.2, 0.0), label, scan(x0, 0.2), -math.pi, 2 * math.pi / 360, 20.0)
    return b


def test_space_belongs_to_the_room_it_was_seen_from_inside():
    m = _two_rooms().snapshot()
    assert m.label_at((-3.0, 1.5))[0] == "hallway"
    assert m.label_at((3.0, -1.5))[0] == "kitchen"
    # just behind the door, the robot in room A saw it through the door: still room B's
    assert m.label_at((0.6, 0.0))[0] == "kitchen"
    assert m.label_at((30.0, 30.0)) == (None, 0.0)  # never seen
    assert m.label_at((float("nan"), 0.0)) == (None, 0.0)


def test_a_camera_view_covers_the_rooms_it_sees_through_the_door():
    m = _two_rooms().snapshot()
    yaw_offset, hfov = camera_view(D435.as_list(), DEFAULT_EXTRINSICS)
    assert abs(yaw_offset) < 1e-6 and 0.8 < hfov < 1.7  # forward, 55 degrees at fx 615
    # from room A facing the door: room B beyond it, within the depth range
    seen = m.labels_in_view((-1.0, 0.0, 0.0), yaw_offset, hfov, max_range=3.5)
    assert "kitchen" in seen and "hallway" in seen
    # facing the wall of room A away from the door: room A only
    assert set(m.labels_in_view((-1.0, 0.0, math.pi), yaw_offset, hfov, max_range=3.5)) == {"hallway"}


def test_the_map_travels_as_bytes_and_refuses_garbage():
    m = _two_rooms().snapshot()
    back = PlaceMap.from_bytes(m.to_bytes())
    assert back.labels == m.labels and (back.label == m.label).all() and (back.occupied == m.occupied).all()
    assert back.label_at((3.0, 1.0)) == m.label_at((3.0, 1.0))
    for bad in (b"", b"not a map", m.to_bytes()[:-5]):
        with pytest.raises(ValueError, match="not a place map"):
            PlaceMap.from_bytes(bad)


def test_a_map_of_nothing_answers_nothing():
    m = PlaceMapBuilder().snapshot()  # a robot that has stored no scan yet
    assert m.label_at((1.0, 2.0)) == (None, 0.0)
    assert m.labels_in_view((0.0, 0.0, 0.0), 0.0, 1.0) == {}
    assert PlaceMap.from_bytes(m.to_bytes()).labels == []


def test_objects_take_the_place_they_stand_in_or_keep_their_frames_label_without_a_map():
    from perception_worker.coordinator import attribute_places
    from shared.geometry import Pose2D
    from shared.world import WorldModel, WorldObject

    def world():
        return WorldModel(objects=[WorldObject("cup_1", "cup", np.array([3.0, 1.0, 0.1]), scene="hallway"),
                                   WorldObject("cup_2", "cup", np.array([30.0, 30.0, 0.1]), scene="kitchen")],
                          robot_pose=Pose2D(0.0, 0.0, 0.0))

    placed = attribute_places(world(), _two_rooms().snapshot())
    assert [o.scene for o in placed.objects] == ["kitchen", None]  # where it stands; unknown off the map
    assert placed.objects[0].scene_confidence > 0.3
    for no_map in (None, PlaceMapBuilder().snapshot()):
        kept = attribute_places(world(), no_map)
        assert [o.scene for o in kept.objects] == ["hallway", "kitchen"]


def test_scans_without_a_label_or_a_pose_name_nothing():
    b = PlaceMapBuilder()
    b.observe((float("nan"), 0.0, 0.0), "kitchen", np.ones(360, np.float32), -math.pi, math.pi / 180, 10.0)
    assert b.scans == 0
    for _ in range(2):  # a cell is occupied once two beams ended there
        b.observe((0.0, 0.0, 0.0), "unknown", np.full(360, 3.0, np.float32), -math.pi, math.pi / 180, 10.0)
    m = b.snapshot()
    assert (m.label == UNKNOWN).all() and m.occupied.any()


@pytest.mark.slow
@pytest.mark.parametrize("name", ["site1", "site2"])
def test_objects_of_a_simulated_drive_get_the_room_they_stand_in(name):
    """The route's scans (every 8th, as the robot's keyframes are spaced) with the true labels
    of the robot's position: each site object's place against the region it stands in, also
    at an open boundary between two regions (site 1's storage room opens onto the kitchen
    without a wall; site 2's lobby onto the office through a 12 m opening)."""
    site = load_site(site_path(name))
    drv = RouteDriver(SimWorld.from_site(site), config=DriveConfig(camera_every=10**9, render_color=False))
    b = PlaceMapBuilder(cuts=True)  # the true labels change exactly where the robot crosses
    for k, step in enumerate(drv):
        if k % 8 == 0:
            s = step.scan
            b.observe(step.pose.as_tuple(), step.label, s.ranges, s.angle_min, s.angle_increment, s.range_max)
        else:
            b.visit(step.pose.as_tuple(), step.label)  # where it crosses into the next room
    m = b.snapshot()
    got = {o.id: m.label_at(o.pose[:2])[0] for o in site.objects}
    wrong = {i: g for i, g in got.items() if g != site.object_scene(site.object(i))}
    assert not wrong, wrong
    # without the cuts at the crossings, the nearest poses name an open boundary's objects wrongly
    b.cuts = False
    m = b.snapshot()
    assert any(m.label_at(o.pose[:2])[0] != site.object_scene(o) for o in site.objects)


def test_a_place_goal_is_the_most_open_free_point_of_that_place():
    m = _two_rooms().snapshot()
    x, y = m.free_point("kitchen")
    assert m.label_at((x, y))[0] == "kitchen" and not m.occupied[m.cell((x, y))]
    assert 1.0 < x < 3.0 and abs(y) < 1.0  # the middle of room B (x in 0..4, y in -2..2), clear of its walls
    x, y = m.free_point("hallway")
    assert -3.0 < x < -1.0 and abs(y) < 1.0
    assert m.free_point("office") is None  # a place the robot has not mapped: no goal, never a guess
