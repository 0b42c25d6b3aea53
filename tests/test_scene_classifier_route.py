"""The shipped scene classifier with the shipped (trained) detector on a short stretch of
site 1's route, from the hallway into the kitchen, as the robot would run it: camera frames
odometry and the LIDAR scan taken with each frame in, one label per frame out."""
import numpy as np

from robot_agent.scene_classifier import DEFAULT_MODEL as SCENE_MODEL
from detectors.cnlu import DEFAULT_MODEL as DETECTOR


def test_the_models_ship_in_the_repository():
    assert DETECTOR.exists() and SCENE_MODEL.exists()


def test_short_route_hallway_to_kitchen_with_the_trained_detector():
    from training.scene import simulate_scans
    from training.site_frames import route_frames
    from robot_agent.scene_classifier import SceneClassifier
    from detectors import load_detector
    from shared.site import load_site, site_path

    # camera frames 400..560 of site 1's route, every 4th (0.8 s apart): hallway, then kitchen from frame 462
    frames = list(route_frames("site1", every=4, start=400, stop=560))
    truth = [f.label for f in frames]
    assert truth[0] == "hallway" and truth[-1] == "kitchen"
    clf = SceneClassifier.load(detector=load_detector("cnlu"), labels=load_site(site_path("site1")).labels)
    clf.reset()
    assert clf.model.room is not None
    scans = simulate_scans("site1", frames)
    pred = [clf.label_frame(f.image, odom=f.pose, scan=r) for f, r in zip(frames, scans)]
    accuracy = np.mean([p == t for p, t in zip(pred, truth)])
    assert accuracy >= 0.85, list(zip(truth, pred))
    # a cold start in mid-route has no history: the first few labels may be wrong (with the
    # fine-tuned detector the first four say storage, the hallway's neighbour), then it settles
    hall = [p for p, t in zip(pred, truth) if t == "hallway"]
    assert np.mean([p == "hallway" for p in hall[5:]]) >= 0.9, list(zip(truth, pred))
    assert pred[-1] == "kitchen"
