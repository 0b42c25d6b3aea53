"""The shipped scene classifier with the shipped (trained) detector on a short stretch of
site 1's route: from the hallway into the kitchen."""
import numpy as np
import pytest

from shared.detectors.cnlu import DEFAULT_MODEL as DETECTOR
from robot_agent.scene_classifier import DEFAULT_MODEL as SCENE_MODEL

pytestmark = pytest.mark.skipif(not (DETECTOR.exists() and SCENE_MODEL.exists()),
                                reason="shipped detector / scene model not present")


def test_short_route_hallway_to_kitchen_with_the_trained_detector():
    from perception_worker.training.site_frames import route_frames
    from robot_agent.scene_classifier import SceneClassifier
    from shared.detectors import load_detector

    # camera frames 400..560 of site 1's route, every 8th (1.6 s apart): hallway, then kitchen from frame 462
    frames = list(route_frames("site1", every=8, start=400, stop=560))
    truth = [f.label for f in frames]
    assert truth[0] == "hallway" and truth[-1] == "kitchen"
    clf = SceneClassifier.load(detector=load_detector("cnlu"))
    clf.reset()
    pred = [clf.label_frame(f.image) for f in frames]
    accuracy = np.mean([p == t for p, t in zip(pred, truth)])
    assert accuracy >= 0.8, list(zip(truth, pred))
    assert pred[-1] == "kitchen"
