"""The scene classifier on real frames: with the unknown gate (what ``replay-rgbd`` uses) a real kitchen it
never saw is 'unknown', not a confident wrong label; without it (the default, simulated drives) it answers as
before."""
from pathlib import Path

import cv2
import pytest

from robot_agent.scene_classifier import DEFAULT_MODEL, UNKNOWN, SceneClassifier, UnknownGate, appearance_features
from shared.keyspace import UNLABELLED

SEQ = Path(__file__).resolve().parents[2] / "shared" / "data" / "rgbd" / "7scenes-redkitchen"

pytestmark = pytest.mark.skipif(not SEQ.is_dir() or not DEFAULT_MODEL.exists(),
                                reason=f"real RGB-D frames ({SEQ}) or the scene model absent")


def frames(step: int = 20):
    for k in range(0, 1000, 10 * step):
        yield cv2.cvtColor(cv2.imread(str(SEQ / f"frame-{k:06d}.color.jpg")), cv2.COLOR_BGR2RGB)


def test_real_kitchen_is_unknown_with_the_gate_and_labelled_without():
    assert UNKNOWN == UNLABELLED
    plain, gated = SceneClassifier.load(), SceneClassifier.load()
    gated.gate = UnknownGate()
    ungated, answers = [], []
    for rgb in frames():
        ungated.append(plain.update([], image=rgb))
        answers.append(gated.update([], image=rgb))
        # the frame looks like no learned scene: far beyond the gate for every scene's appearance model
        assert gated.gate.unfamiliar(gated.model, appearance_features(rgb))
    assert set(answers) == {UNKNOWN} and gated.unknown_frames == len(answers)
    assert UNKNOWN not in ungated  # the default is unchanged: it always names a scene (here, wrongly, too)


def test_gate_lets_confident_familiar_evidence_through():
    clf = SceneClassifier.load()
    clf.gate = UnknownGate(max_appearance_d2=None, min_belief=0.0)
    assert clf.update([]) in clf.labels  # no appearance check, no belief floor: a label
    clf.gate = UnknownGate(max_appearance_d2=None, min_belief=1.01)
    assert clf.update([]) == UNKNOWN  # a belief floor nothing reaches: unknown
