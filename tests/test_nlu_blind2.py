"""The second blind check (corpus/commands/blind2.jsonl): clauses that say when a step happens
(nlu_server/clause_order.py) — the plan in the order asked, or a refusal, never the order written."""
import pytest

from nlu_server import reasons as rs
from nlu_server.clause_order import in_order
from nlu_server.parser import ParseError
from tests.test_nlu_boundary import nlu  # noqa: F401 (the NLU as a fixture)
from tests.test_nlu_boundary import site1 as site1_full  # noqa: F401 (site 1, its world and places)


@pytest.fixture(scope="module")
def site1(site1_full):
    _, world, places = site1_full
    return world, places


def goals(nlu, site, text):
    world, places = site
    r = nlu.understand(text, world, places)
    cmd = r["command"]
    if cmd is None:
        return r["code"]
    return [s.get("place") or (s.get("target") or {}).get("id") or s["action"] for s in cmd.get("steps") or [cmd]]


@pytest.mark.parametrize("text, want", [
    ("go to the kitchen after you go to the office", ["office", "kitchen"]),  # was kitchen → office
    ("before going to the lab, go to the office", ["office", "laboratory"]),  # was lab → office
    ("go to the office once you reach the lab", ["laboratory", "office"]),  # was office → lab
    ("go to the kitchen when you get to the office", ["office", "kitchen"]),  # was kitchen → office
    ("go to the kitchen as soon as you reach the office", ["office", "kitchen"]),  # was the office alone
    ("go to the kitchen, first go to the office", ["office", "kitchen"]),  # was kitchen → office
    ("go to the lab but first the office", ["office", "laboratory"]),
    ("after you go to the office, go to the kitchen", ["office", "kitchen"]),
    ("go to the office before going to the lab", ["office", "laboratory"]),
    ("first go to the kitchen, then the office", ["kitchen", "office"]),  # the order written: unchanged
    ("go to the kitchen if you can", ["kitchen"]),  # a hedge, not a condition
    ("if you could, please go to the red chair", ["s1_chair_10"]),
])
def test_the_order_asked(nlu, site1, text, want):
    assert goals(nlu, site1, text) == want


@pytest.mark.parametrize("text, word", [
    ("go to the kitchen if you go to the office", "if"),  # was both trips
    ("go to the kitchen unless you go to the office", "unless"),
    ("go to the kitchen while you go to the office", "while"),
    ("go to the kitchen because you go to the office", "because"),
    ("go to the kitchen until you reach the office", "until"),
    ("go to the kitchen, first go to the office, then the lab", "first"),  # which order?
    ("go to the kitchen after you go to the office and then the lab", "after"),
    ("go to the kitchen and once there turn left", "once"),  # 'there' is the kitchen: never turn first
])
def test_a_condition_or_an_unclear_order_is_refused(nlu, site1, text, word):
    world, places = site1
    r = nlu.understand(text, world, places)
    assert r["command"] is None and r["code"] == rs.UNACCOUNTED and repr(word) in r["no_match"]


def test_a_purpose_is_left_to_the_accountant(nlu, site1):
    world, places = site1
    r = nlu.understand("go to the office to see if there is a laptop", world, places)
    assert r["command"] is None and r["code"] == rs.UNSUPPORTED_ACTION


def test_in_order_words_and_note():
    words, notes = in_order(["go", "to", "the", "kitchen", "after", "you", "go", "to", "the", "office"])
    assert words == ["go", "to", "the", "office", ",", "then", "go", "to", "the", "kitchen"]
    assert notes == ["read 'after you go to the office' as the first step"]
    assert in_order(["go", "to", "the", "kitchen"]) == (["go", "to", "the", "kitchen"], [])
    with pytest.raises(ParseError):
        in_order(["after", "you", "go", "to", "the", "office", "go", "to", "the", "kitchen"])  # where does it end?


# --- corrections mid-sentence and hesitations (nlu_server/self_repair.py) ----------------------
@pytest.mark.parametrize("text, want", [
    ("go to the kitchen, no wait, the office", ["office"]),  # was refused (unknown 'no', 'wait')
    ("go to the red cup sorry i mean the white cup", ["s1_cup_25"]),
    ("go to the lab, actually make that the office", ["office"]),
    ("go to the chair uh no the laptop", ["s1_laptop_34"]),
    ("go to the kitchen, no, to the office", ["office"]),
    ("go to the kitchen, no wait, stop", ["stop"]),  # a whole new clause
    ("uh go to the um kitchen", ["kitchen"]),  # a hesitation says nothing
])
def test_the_correction_stands(nlu, site1, text, want):
    assert goals(nlu, site1, text) == want


@pytest.mark.parametrize("text", [
    "go to the kitchen and then the office, no wait, the lab",  # which goal does it replace?
    "go to the kitchen no wait",  # nothing after it
    "go to the office, no kitchen",  # was office → kitchen
    "turn left and go to the kitchen, I mean right",  # a side after a trip ('turn left, I mean right' is a turn: blind3)
])
def test_a_correction_it_cannot_place_is_refused(nlu, site1, text):
    world, places = site1
    r = nlu.understand(text, world, places)
    assert r["command"] is None and r["code"] == rs.UNACCOUNTED


# --- a stop of the trip it names (nlu_server/accountant.py) ------------------------------------
@pytest.mark.parametrize("text, want", [
    ("stop going to the kitchen", ["stop"]),  # was refused: 'I cannot stop anything but myself'
    ("please stop driving to the lab", ["stop"]),
    ("cancel the current goal", ["stop"]),
    ("stop going to the kitchen and go to the office", ["office"]),  # the new trip, never the old one
    ("go to the red cup, no i mean the white cup", ["s1_cup_25"]),
])
def test_a_stop_of_the_trip_it_names(nlu, site1, text, want):
    assert goals(nlu, site1, text) == want


# --- a choice among goals is never a plan of them all (nlu_server/accountant.py) ----------------
@pytest.mark.parametrize("text", [
    "go to the closest of the kitchen and the office",  # was kitchen → office
    "go to the farthest of the red cup and the blue chair",  # was the red cup → the blue chair
])
def test_a_choice_among_goals_is_refused(nlu, site1, text):
    world, places = site1
    r = nlu.understand(text, world, places)
    assert r["command"] is None and r["code"] == rs.UNSUPPORTED_WORD


def test_the_closest_of_a_class_then_a_place_is_still_a_plan(nlu, site1):
    assert goals(nlu, site1, "go to the closest of the cups and then the office") == ["s1_cup_09", "office"]


@pytest.mark.parametrize("text", [
    "where is the red cup after you go to the kitchen",  # a question: never a trip
    "please stop once you reach the kitchen",  # a stop where it is going now, never a trip to the kitchen
])
def test_no_trip_from_a_question_or_a_stop_with_a_when(nlu, site1, text):
    world, places = site1
    assert nlu.understand(text, world, places)["command"] is None


def test_a_preamble_stays_in_front(nlu, site1):
    assert goals(nlu, site1, "can you go to the kitchen after you go to the office") == ["office", "kitchen"]


# --- a purpose with 'for' (nlu_server/accountant.py; found by probing) --------------------------
@pytest.mark.parametrize("text", [
    "go in the office for take the laptop",  # was a trip to the laptop (a learner's 'to take')
    "go to the kitchen for a cup",  # was a trip to a cup
    "go to the office for the laptop",  # was a trip to the laptop
])
def test_a_purpose_with_for_is_an_action(nlu, site1, text):
    world, places = site1
    r = nlu.understand(text, world, places)
    assert r["command"] is None and r["code"] == rs.UNSUPPORTED_ACTION


def test_for_me_changes_nothing(nlu, site1):
    assert goals(nlu, site1, "go to the office for me") == ["office"]


# --- an ordinal with nothing to count, 'next closest' (nlu_server/nlu.py; found by probing) ------
@pytest.mark.parametrize("text, code", [
    ("go to the second red chair", rs.ABSENT_OBJECT),  # one red chair: was a trip to it
    ("go to the third cone", rs.ABSENT_OBJECT),  # one cone: was a trip to it
    ("go to the next closest chair", rs.UNSUPPORTED_WORD),  # was the closest chair
])
def test_an_ordinal_is_never_dropped(nlu, site1, text, code):
    world, places = site1
    r = nlu.understand(text, world, places)
    assert r["command"] is None and r["code"] == code


def test_the_second_closest_still_grounds(nlu, site1):
    assert goals(nlu, site1, "go to the second closest chair") == ["s1_chair_12"]


# --- fractions of a turn without a unit (nlu_server/accountant.py; found by probing) ------------
@pytest.mark.parametrize("text", [
    "turn right a quarter",  # was a turn of -0.25 degrees
    "turn half way around",  # was a turn of 0.5 degrees
    "turn right a quarter of a turn",  # was a turn of -360 degrees
])
def test_a_fraction_without_its_unit_is_never_degrees(nlu, site1, text):
    world, places = site1
    r = nlu.understand(text, world, places)
    assert r["command"] is None and r["code"] == rs.AMBIGUOUS


@pytest.mark.parametrize("text, deg", [("turn a quarter turn to the left", 90.0), ("turn left 90", 90.0),
                                       ("turn left half a turn", 180.0)])
def test_turns_with_their_unit_still_turn(nlu, site1, text, deg):
    world, places = site1
    assert nlu.understand(text, world, places)["command"]["angle_deg"] == deg


def test_go_up_to_a_thing_is_going_to_it(nlu, site1):
    assert goals(nlu, site1, "go up to the red cup") == ["s1_cup_07"]  # was 'I cannot go up stairs'
    world, places = site1
    assert nlu.understand("go up the stairs", world, places)["code"] == rs.UNSUPPORTED_ACTION


@pytest.mark.parametrize("text", ["go to the red cup and then inside",  # was the red cup alone (site 2: the car)
                                  "go to the kitchen and then upstairs", "go to the kitchen then home"])
def test_a_later_step_with_no_goal_is_never_dropped(nlu, site1, text):
    world, places = site1
    r = nlu.understand(text, world, places)
    assert r["command"] is None and r["code"] == rs.UNACCOUNTED


@pytest.mark.parametrize("text", ["go to the cone, turn around, and go back",  # was … then 0.5 m backwards
                                  "go to the kitchen and go back", "turn around and go back"])
def test_go_back_after_a_step_is_a_round_trip(nlu, site1, text):
    world, places = site1
    r = nlu.understand(text, world, places)
    assert r["command"] is None and r["code"] == rs.UNSUPPORTED_ACTION


def test_go_back_alone_or_with_a_distance_is_a_motion(nlu, site1):
    assert goals(nlu, site1, "go back") == ["move"]
    assert goals(nlu, site1, "go to the kitchen then go back 1 m") == ["kitchen", "move"]
