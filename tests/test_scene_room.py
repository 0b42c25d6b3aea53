"""Scene classifier, room-shape term: rotation-invariant LIDAR statistics, learning and using them."""
import json

import numpy as np
import pytest

from robot_agent.scene_classifier import SceneClassifier, fit_gaussian_term, fit_scene_model, scan_features

BEAMS = 720


def box_scan(width: float, depth: float, x: float, y: float, rng=None, noise: float = 0.01) -> np.ndarray:
    """Ranges of a 360-degree scan from (x, y) inside an empty width x depth room (beam 0 at -pi)."""
    a = -np.pi + 2 * np.pi * np.arange(BEAMS) / BEAMS
    c, s = np.cos(a), np.sin(a)
    with np.errstate(divide="ignore"):
        tx = np.where(c > 0, (width - x) / c, np.where(c < 0, -x / c, np.inf))
        ty = np.where(s > 0, (depth - y) / s, np.where(s < 0, -y / s, np.inf))
    r = np.minimum(tx, ty)
    if rng is not None:
        r = r + rng.normal(0, noise, r.shape)
    r[r > 25.0] = np.inf
    return r.astype(np.float32)


def test_scan_features_do_not_depend_on_the_robots_heading():
    r = box_scan(3.0, 30.0, 1.5, 12.0)
    for k in (1, 90, 233, 360):
        np.testing.assert_allclose(scan_features(np.roll(r, k)), scan_features(r), atol=1e-6)


def test_scan_features_tell_a_corridor_from_a_room_and_a_small_room_from_a_large_one():
    corridor, room, hall = (scan_features(box_scan(*a)) for a in ((3.0, 30.0, 1.5, 12.0), (6.0, 6.0, 3.0, 3.0),
                                                                  (20.0, 16.0, 10.0, 8.0)))
    # principal axes of the outline: long and narrow for the corridor, equal for the square room
    assert corridor[6] - corridor[7] > 1.0 and abs(room[6] - room[7]) < 0.05
    assert corridor[0] < room[0]                    # the nearest returns: the corridor's side walls (1.5 m vs 3 m)
    np.testing.assert_allclose(np.exp(room[5]) - 1, 36.0, rtol=0.01)   # outline area = the room's 6 x 6 m
    np.testing.assert_allclose(np.exp(hall[5]) - 1, 320.0, rtol=0.01)
    assert corridor[8] > 0.1 and room[8] == 0.0     # far returns (> 8 m) along the corridor only
    assert np.isfinite(scan_features(np.full(BEAMS, np.inf, np.float32))).all()  # open space: no return at all


def rooms_model(rng):
    """Frames without any object or image: a hallway (3 m wide corridor) and a storage room (5 x 6 m)."""
    frames, scans = [], []
    for label, (w, d) in (("hallway", (3.0, 30.0)), ("storage", (5.0, 6.0))):
        for _ in range(80):
            x, y = rng.uniform(0.4, w - 0.4), rng.uniform(0.4, d - 0.4)
            frames.append((set(), label))
            scans.append(scan_features(box_scan(w, d, x, y, rng)))
    m = fit_scene_model(frames, ("chair",), switch=0.05, evidence_weight=0.5)
    y = np.array([m.labels.index(lab) for _, lab in frames])
    m.room, m.room_beams = fit_gaussian_term(np.stack(scans), y, len(m.labels)), BEAMS
    return m


def test_the_room_term_labels_frames_from_the_scan_alone(tmp_path):
    rng = np.random.default_rng(0)
    m = rooms_model(rng)
    path = tmp_path / "scene.json"
    path.write_text(json.dumps(m.to_json()))
    clf = SceneClassifier.load(path)            # the term survives saving and loading
    assert clf.model.room is not None and clf.model.room_beams == BEAMS
    assert [clf.update([], scan=box_scan(5.0, 6.0, 2.0, 3.5, rng)) for _ in range(6)][-1] == "storage"
    assert [clf.update([], scan=box_scan(3.0, 30.0, 1.2, 20.0, rng)) for _ in range(10)][-1] == "hallway"
    # a scan of another geometry (a 180-degree, 361-beam LIDAR) is not evidence for this term
    other = SceneClassifier(m)
    other.log_belief = clf.log_belief.copy()
    clf.update([], scan=box_scan(5.0, 6.0, 2.0, 3.5, rng)[:361])
    other.update([], scan=None)
    np.testing.assert_allclose(clf.belief, other.belief)
    only = SceneClassifier(m, labels=["hallway"])
    assert only.model.room.means.shape[0] == 1 and only.update([], scan=box_scan(5.0, 6.0, 2.0, 3.5)) == "hallway"


@pytest.mark.parametrize("where,likely", [((10.0, 9.5, 0.0), {"hallway"}), ((30.0, 9.0, 2.0), {"hallway"}),
                                          ((12.0, 4.0, 0.0), {"kitchen"}), ((20.0, 2.0, 1.5), {"kitchen"}),
                                          ((2.0, 4.0, 0.0), {"storage", "conference_room"}),
                                          ((30.0, 4.0, 0.0), {"storage", "conference_room"}),
                                          ((24.0, 15.0, 2.0), {"office", "laboratory"})])
def test_the_shipped_room_term_favours_rooms_of_the_true_shape_on_the_simulated_lidar(where, likely):
    """Site 1, the simulator's LIDAR (ray casting against the site's walls and objects): the
    hallway (3 m wide) and the kitchen (20 x 8 m) by their shape; the storage (6 x 8 m) and the
    conference room (8 x 8 m), like the office and the laboratory (17 x 9 m each), share one."""
    from simulator.lidar import Lidar
    from simulator.world import SimWorld
    from shared.geometry import Pose2D
    from shared.site import load_site, site_path

    site = load_site(site_path("site1"))
    model = SceneClassifier.load(labels=site.labels).model
    assert model.room is not None
    ranges = Lidar().scan(SimWorld.from_site(site), Pose2D(*where), np.random.default_rng(0)).ranges
    ll = model.room.loglik(model.scan_evidence(ranges))
    top = {model.labels[i] for i in np.argsort(-ll)[:len(likely)]}
    assert top == likely


def test_add_room_term_and_tune_its_weight_on_a_validation_drive():
    """``add_room_term`` learns the term from labelled frames and their scans; ``tune_filter``
    picks its weight with the switch and look-ahead by the drive's per-frame accuracy."""
    from training.scene import add_room_term, run_route, tune_filter
    from training.site_frames import SiteFrame
    from shared.geometry import Pose2D

    rng = np.random.default_rng(2)
    blank = np.zeros((4, 4, 3), np.uint8)
    rooms = {"hallway": (3.0, 30.0), "storage": (5.0, 6.0)}

    def frame(label, x, y):
        return SiteFrame(blank, label, [], [], Pose2D(x, y, 0.0))

    train = [frame(lab, rng.uniform(0.4, w - 0.4), rng.uniform(0.4, d - 0.4)) for lab, (w, d) in rooms.items()
             for _ in range(60)]
    scans = [box_scan(*rooms[f.label], f.pose.x, f.pose.y, rng) for f in train]
    base = fit_scene_model([(set(), f.label) for f in train], ("chair",), switch=0.05)
    assert base.room is None
    m = add_room_term(base, train, scans, weight=1.0)
    assert m.room is not None and m.room_beams == BEAMS and base.room is None  # a new model, the old one unchanged
    drive = [frame("hallway", 1.5, y) for y in np.linspace(2, 28, 15)] + \
            [frame("storage", x, 3.0) for x in np.linspace(1, 4, 15)]
    dscans = [box_scan(*rooms[f.label], f.pose.x, f.pose.y, rng) for f in drive]
    no_evidence = run_route(base, [[]] * len(drive))
    assert len(set(no_evidence)) == 1                         # objects alone: one label all along
    best = tune_filter(m, [(drive, [[]] * len(drive), None, dscans)], (0.01, 0.1), (0.0,), room_weights=(0.25, 1.0))
    assert best["accuracy"] >= 0.9 and best["room_weight"] in (0.25, 1.0)
    assert tune_filter(base, [(drive, [[]] * len(drive), None, None)], (0.01,), (0.0,))["accuracy"] == 0.5


def test_the_robots_labeller_passes_its_scans_and_says_when_they_do_not_fit_the_term(caplog):
    """``ClassifierLabeller`` (the agent's scene sensor) gives the classifier each camera frame's
    scan; a LIDAR of another geometry than the term was learned from is named once in the log."""
    import logging

    from robot_agent.agent import ClassifierLabeller
    from robot_agent.sources import RGBDImage, SensorFrame
    from shared.geometry import Pose2D

    image = RGBDImage(np.full((240, 320, 3), 120, np.uint8), np.zeros((240, 320), np.uint16),
                      [320, 240, 300.0, 300.0, 160.0, 120.0], np.eye(4))
    hallway = box_scan(3.0, 30.0, 1.5, 12.0)
    for ranges, warned in ((hallway, False), (hallway[::2], True)):
        lab = ClassifierLabeller(labels=["hallway", "kitchen", "storage"])
        seen = []
        lab.clf.update = lambda dets, image=None, odom=None, scan=None: seen.append(scan) or "hallway"
        with caplog.at_level(logging.WARNING, logger="cnlu.agent"):
            caplog.clear()
            for k in range(3):
                assert lab.label(SensorFrame(stamp=k * 0.1, odom=Pose2D(0.0, 0.0, 0.0), ranges=ranges), image) == "hallway"
        assert len(seen) == 3 and all(s is ranges for s in seen)
        assert ["room-shape term is not used" in r.message for r in caplog.records] == ([True] if warned else [])
