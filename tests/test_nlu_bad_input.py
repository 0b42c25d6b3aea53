"""Bad input to the NLU library: every instruction gets a clear answer (a command, a no_match
reason or an error message), never an exception."""
import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from nlu_server.nlu import NLU
from shared.geometry import Pose2D
from shared.world import WorldModel
from tests.nlu_worlds import kitchen_office_world, obj


@pytest.fixture(scope="module")
def nlu():
    return NLU.load()


def answer(nlu, text, world=None):
    r = nlu.understand(text, world if world is not None else kitchen_office_world())
    json.dumps(r)  # the reply is plain JSON
    assert (r["command"] is None) == bool(r["no_match"]), r
    return r


@pytest.mark.parametrize("text, reason", [
    ("", "empty instruction"),
    ("   ", "empty instruction"),
    ("\n\t \r", "empty instruction"),
    ("x" * 10_000, "too long"),
    ("go to the cup " * 800, "too long"),  # 11 200 characters of good words
    ("go to the " + "very " * 60 + "red cup", "too long"),  # short enough in characters, too many words
    ("geh zum nächsten Becher in der Küche", "must be in English"),
    ("va à la tasse la plus proche dans la cuisine", "must be in English"),
    ("иди к ближайшей чашке на кухне", "must be in English"),
    ("去厨房里最远的杯子", "must be in English"),
    ("🙂 🤖 🚀", "no words"),
    ("1234 5678", "not understood"),
    ("!!! ??? ...", "no words"),
    ("don't go to the kitchen", "negated"),
])
def test_bad_text_gets_a_clear_error(nlu, text, reason):
    r = answer(nlu, text)
    assert r["command"] is None and reason in r["error"]
    assert len(r["instruction"]) <= 200  # a 10 000-character input is not echoed back whole


@pytest.mark.parametrize("text, reason", [
    ("go to the farthest walrus", "unknown word(s) 'walrus'"),
    ("the farthest walrus", "unknown word(s) 'walrus'"),
    ("navigate to the nearest unicorn in the kitchen", "unknown word(s) 'unicorn'"),
    ("go to the farthest cup in the zoo", "has no zoo (a place"),  # a place no site here has
    ("go to the cup near the window", "'window'"),
    ("go to the", "names no object"),  # ('go to the kitchen' is a place goal now: tests/test_nlu_constructs.py)
    ("go to the nearest car", "no car"),  # a known class that the world does not hold
    ("go to the yellow cup in the office", "no yellow cup in the office"),
])
def test_unknown_or_missing_objects_get_a_no_match_reason(nlu, text, reason):
    r = answer(nlu, text)
    assert r["command"] is None and r.get("error") is None and reason in r["no_match"], r["no_match"]


def test_unknown_words_beside_known_ones_are_a_fallback_not_a_failure(nlu):
    r = answer(nlu, "kindly go to the closest ball in the corridor")  # 'kindly' is unknown
    assert r["unknown_words"] == ["kindly"] and r["command"]["target"]["id"] == "b2"
    r = answer(nlu, "go to the nearst bluee cupp")  # slips (not English words) read as the nearest known words
    assert r["corrections"] == {"nearst": "nearest", "bluee": "blue"}
    # but 'cupp' is a short word: a one-letter edit of it is as often another word as a slip (issue 27)
    assert r["command"] is None and r["code"] == "unknown_word" and "cupp" in r["no_match"]
    r = answer(nlu, "go to the nearst blue cup in the kitchn")
    assert r["corrections"] == {"nearst": "nearest", "kitchn": "kitchen"} and r["command"]["target"]["id"] == "c2"


def test_empty_world_and_odd_objects(nlu):
    r = answer(nlu, "go to the farthest cup", WorldModel(objects=[], robot_pose=Pose2D(0, 0, 0)))
    assert r["command"] is None and "no cup" in r["no_match"] and "0 objects" in r["no_match"]
    odd = WorldModel(objects=[obj("u1", "teapot", None, 1, 1, None), obj("c9", "cup", None, 5, 5, None)],
                     robot_pose=Pose2D(0, 0, 0))
    r = answer(nlu, "go to the farthest cup", odd)
    assert r["command"]["target"]["id"] == "c9"
    r = answer(nlu, "go to the red cup", odd)  # colour unknown for every object
    assert r["command"] is None


VOCAB = ["go", "to", "the", "nearest", "farthest", "closest", "cup", "ball", "chair", "in", "kitchen", "office", "lab", "red", "blue", "that", "is", "away", "please", "robot", ",", "me", "take", "of", "could", "you", "walrus", "the", "most", "distant", "from", "and"]


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(st.text(max_size=80), st.lists(st.sampled_from(VOCAB), max_size=18).map(" ".join)))
def test_random_text_never_crashes(nlu, text):
    answer(nlu, text)


def test_nan_robot_pose_does_not_crash(nlu):
    w = kitchen_office_world()
    w.robot_pose = Pose2D(float("nan"), 0.0, 0.0)
    r = answer(nlu, "go to the nearest cup", w)
    assert r["command"] is None or r["command"]["target"]["cls"] == "cup"
    assert np.isfinite(r["timings"]["total"])
