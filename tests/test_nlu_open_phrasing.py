"""Phrasings the grammar alone misreads (the boundary's follow-up to issue 27): words that qualify
the going itself are never dropped, place-and-object compounds name the object, places a site
lacks are refused as places, and going near a thing is going to it."""
import pytest

from nlu_server import reasons as rs
from nlu_server.class_lexicon import ClassLexicon
from nlu_server.rewrites import go_near, place_compounds
from tests.test_nlu_boundary import nlu, said, site1  # noqa: F401 (the NLU and site 1 as fixtures)


def target(r):
    return (r["command"] or {}).get("target") or {}


# --- words that change how or where the robot goes: refused, never dropped ----------------------
@pytest.mark.parametrize("text, word", [
    ("go halfway to the kitchen", "halfway"),   # it would go all the way
    ("go almost to the cone", "almost"),
    ("go backwards to the kitchen", "backwards"),
    ("go to the kitchen twice", "twice"),       # it would go once
    ("go to the cone sideways", "sideways"),
    ("go to the kitchen then to the lab twice", "twice"),
])
def test_an_unknown_word_that_qualifies_the_going_is_refused_naming_it(nlu, site1, text, word):
    r = said(nlu, site1, text)
    assert r["command"] is None and r["code"] == rs.UNKNOWN_WORD, r
    assert repr(word) in r["no_match"]


@pytest.mark.parametrize("text, cls", [
    ("go directly to the kitchen", None),
    ("go straight to the cone", "cone"),
    ("go to the fridge pls", "refrigerator"),
    ("drive up to the black monitor", "monitor"),
    ("hey robot, would you mind going to the cone", "cone"),
    ("go to the cup sitting by the white sink", "cup"),  # a participle that goes on into its relation
])
def test_fillers_politeness_and_participles_before_a_relation_change_nothing(nlu, site1, text, cls):
    r = said(nlu, site1, text)
    assert r["command"] is not None, r["no_match"]
    if cls:
        assert target(r)["cls"] == cls
    else:
        assert r["command"]["place"] == "kitchen"


# --- 'the office chair' is a chair, in the office ----------------------------------------------
def test_a_place_and_class_compound_is_read_as_the_object_in_the_place():
    words, notes = place_compounds("go to the kitchen sink".split())
    assert words == "go to the sink in the kitchen".split() and notes == ["read 'kitchen sink' as 'sink in the kitchen'"]
    assert place_compounds("go to the meeting room chairs".split())[0] == "go to the chairs in the meeting room".split()
    assert place_compounds("go to the car park".split())[0] == "go to the car park".split()  # a place holding a class
    assert place_compounds("go to the kitchen".split())[0] == "go to the kitchen".split()


def test_compounds_ground_to_the_object_not_to_the_place(nlu, site1):
    sink = said(nlu, site1, "go to the kitchen sink")
    assert target(sink)["cls"] == "sink" and target(sink)["scene"] == "kitchen"
    chairs = said(nlu, site1, "go to the farthest conference room chair")
    assert target(chairs)["cls"] == "chair" and target(chairs)["scene"] == "conference_room"
    # the office holds no chair: refused as absent (not a drive to the office), naming the reading
    office = said(nlu, site1, "go to the office chair")
    assert office["command"] is None and office["code"] == rs.ABSENT_OBJECT
    assert "chair in the office" in office["no_match"]


# --- a place the site lacks is a place, not an unknown object ----------------------------------
@pytest.mark.parametrize("text, place", [
    ("head to the bedroom", "bedroom"), ("drive into the garage", "garage"),
    ("could you go to the bathroom", "bathroom"), ("go to the break room", "break room"),
    ("go to the cup in the bedroom", "bedroom"), ("go to the farthest cup in the zoo", "zoo"),
])
def test_places_the_site_lacks_are_refused_as_places(nlu, site1, text, place):
    r = said(nlu, site1, text)
    assert r["command"] is None and r["code"] == rs.UNKNOWN_PLACE, r
    assert f"has no {place}" in r["no_match"] and "kitchen" in r["no_match"]  # it names the places it has


def test_the_place_words_are_places_and_not_objects():
    lex = ClassLexicon.load()
    assert {("bedroom",), ("garage",), ("bathroom",), ("living", "room")} <= lex.place_words
    assert not {("desk",), ("door",), ("chair",), ("kitchen",), ("cup",)} & lex.place_words
    assert lex.place_names("go from the living room to the garage".split()) == ["living room", "garage"]


def test_unknown_objects_stay_unknown_words(nlu, site1):
    r = said(nlu, site1, "go to the desk")
    assert r["code"] == rs.UNKNOWN_WORD and "'desk'" in r["no_match"]


# --- going near a thing is going to it --------------------------------------------------------
@pytest.mark.parametrize("text, cls", [
    ("go near the potted plant", "potted_plant"), ("get close to the cone", "cone"),
    ("go right next to the white microwave", "microwave"), ("drive beside the cone", "cone"),
])
def test_going_near_a_thing_is_going_to_it(nlu, site1, text, cls):
    r = said(nlu, site1, text)
    assert target(r).get("cls") == cls, r["no_match"]
    assert any("as '" in n for n in r["notes"])  # says how it read it


def test_going_by_a_thing_is_not_read_as_going_to_it():
    assert go_near("go by the cone".split()) == ("go by the cone".split(), [])
    assert go_near("go to the chair near the cone".split())[0] == "go to the chair near the cone".split()


def test_a_possessive_place_is_a_compound_too(nlu, site1):
    assert place_compounds("go to the kitchen's sink".split())[0] == "go to the sink in the kitchen".split()
    r = said(nlu, site1, "go to the lab's monitor")
    assert target(r)["cls"] == "monitor" and target(r)["scene"] == "laboratory"
    assert said(nlu, site1, "go to bob's office")["command"] is None  # a person's office is not any office


def test_a_place_named_with_unknown_words_is_named_whole(nlu, site1):
    r = said(nlu, site1, "go to the charging station")
    assert r["code"] == rs.UNKNOWN_PLACE and "has no charging station" in r["no_match"]


# --- 'and back' is a round trip, not a step backwards ------------------------------------------
@pytest.mark.parametrize("text", ["go to the kitchen and back", "go to the kitchen and then back",
                                  "go to the kitchen and the lab and back"])
def test_a_round_trip_is_refused_not_read_as_backing_up(nlu, site1, text):
    r = said(nlu, site1, text)
    assert r["command"] is None and r["code"] == rs.UNSUPPORTED_ACTION and "where I started" in r["no_match"]


def test_backing_up_after_a_trip_is_still_a_motion(nlu, site1):
    steps = said(nlu, site1, "go to the kitchen and back up")["command"]["steps"]
    assert steps[0]["place"] == "kitchen" and steps[1]["action"] == "move" and steps[1]["distance_m"] < 0


def test_two_goals_listed_with_and_are_a_plan_in_the_order_said(nlu, site1):
    steps = said(nlu, site1, "go to the lab and the kitchen")["command"]["steps"]
    assert [s.get("place") for s in steps] == ["laboratory", "kitchen"]
    steps = said(nlu, site1, "go to the keyboard and the monitor")["command"]["steps"]
    assert [s["target"]["cls"] for s in steps] == ["keyboard", "monitor"]


def test_a_short_slip_is_read_only_as_a_function_word(nlu, site1):
    assert said(nlu, site1, "go to teh office")["command"]["place"] == "office"
    sp = nlu.parser.speller
    assert sp.correct("teh") == "the" and sp.correct("adn") == "and"
    assert sp.correct("cpu") is None  # never 'cup': an object is not a short slip's reading


# --- a stop beside a trip never replaces it; a purpose is an action too --------------------------
@pytest.mark.parametrize("text, place", [("go to the kitchen and stop", "kitchen"),
                                         ("stop and go to the lab", "laboratory"),
                                         ("stop, then go to the lab", "laboratory")])
def test_a_stop_beside_a_trip_is_the_trip(nlu, site1, text, place):
    r = said(nlu, site1, text)
    assert r["command"]["action"] == "navigate" and r["command"]["place"] == place
    assert any("stop" in n for n in r["notes"])


def test_a_trip_to_an_object_and_stop_goes_to_the_object(nlu, site1):
    r = said(nlu, site1, "go to the sink in the kitchen and stop")
    assert target(r)["cls"] == "sink"


@pytest.mark.parametrize("text, action", [("go to the kitchen to get a drink", "get"),
                                          ("go to the kitchen to see if there is a cup", "see"),
                                          ("go to the lab to pick up the cup", "pick")])
def test_a_purpose_the_robot_cannot_do_refuses_the_whole_instruction(nlu, site1, text, action):
    r = said(nlu, site1, text)
    assert r["command"] is None and r["code"] == rs.UNSUPPORTED_ACTION and f"to {action}" in r["no_match"]


@pytest.mark.parametrize("text", ["go to the chair that bob sat on", "go to the cup that you saw earlier",
                                  "go to the monitor that is on"])
def test_a_clause_left_after_the_command_is_never_dropped(nlu, site1, text):
    r = said(nlu, site1, text)
    assert r["command"] is None and r["code"] == rs.UNKNOWN_WORD and "that " in r["no_match"]


def test_a_relative_clause_the_grammar_reads_still_grounds(nlu, site1):
    r = said(nlu, site1, "go to the cup which is near the white sink")
    assert target(r)["cls"] == "cup"


@pytest.mark.parametrize("text, said_", [("go forward -2 m", "-2"), ("turn left +30 degrees", "+30"),
                                         ("go forward 2-3 meters", "2-3")])
def test_a_signed_number_or_a_range_is_never_read_as_its_digits(nlu, site1, text, said_):
    r = said(nlu, site1, text)  # '-2 m' was 2 m forward, '2-3 m' was 3 m
    assert r["command"] is None and r["code"] == rs.AMBIGUOUS and repr(said_) in r["no_match"]
    assert said(nlu, site1, "go forward 2.5m")["command"]["distance_m"] == 2.5


@pytest.mark.parametrize("text", ["first go to the red cup, then the lab", "go to the red cup then go to the lab"])
def test_a_plan_with_a_step_that_names_no_place_fetches_every_place(nlu, text):
    """OF+AP fetches the instruction's places only: a plan whose cup may be anywhere must not fetch the
    lab alone (it did: B and OF+AP then went to different cups, or OF+AP to none)."""
    assert nlu.infer_scenes(nlu.parse(text)) == []
    assert set(nlu.infer_scenes(nlu.parse("go to the cup in the kitchen then go to the lab"))) == {"kitchen", "laboratory"}


@pytest.mark.parametrize("text, place", [("stop by the kitchen", "kitchen"), ("swing by the lab", "laboratory")])
def test_a_visit_is_a_trip_never_a_stop(nlu, site1, text, place):
    r = said(nlu, site1, text)
    assert r["command"]["action"] == "navigate" and r["command"]["place"] == place
    assert said(nlu, site1, "stop at the sink")["command"] is None  # a stop of something else: refused as before
    assert said(nlu, site1, "stop")["command"]["action"] == "stop"


def test_a_learners_go_at_is_going_to(nlu, site1):
    assert target(said(nlu, site1, "go at the red chair"))["color"] == "red"
