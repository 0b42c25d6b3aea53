"""The third blind check (corpus/commands/blind3.jsonl) and blind2's unclear refusals: people's idioms
for a trip (nlu_server/idioms.py), a motion said twice, a side corrected, alternatives, pointing,
statements, and nouns known only inside a class's name — each grounded where its meaning is certain,
else refused with the code and the words it cannot account for."""
import pytest

from nlu_server import reasons as rs
from nlu_server.idioms import idioms
from nlu_server.nlu import name_fragments
from tests.test_nlu_blind2 import (
    goals,
    site1,  # noqa: F401 (site 1's world and places, as a fixture)
)
from tests.test_nlu_boundary import nlu  # noqa: F401 (the NLU as a fixture)
from tests.test_nlu_boundary import site1 as site1_full  # noqa: F401 (what site1 is made from)


def refusal(nlu, site, text):
    world, places = site
    r = nlu.understand(text, world, places)
    assert r["command"] is None, f"{text!r} gave {r['command']}"
    return r["code"], r["no_match"]


@pytest.mark.parametrize("text, want", [
    # hedges and wishes are requests (they were refused as a condition or a statement)
    ("it would be great if you could go to the red chair", ["s1_chair_10"]),
    ("i'd appreciate it if you went to the lab", ["laboratory"]),
    ("I need you in the kitchen", ["kitchen"]),
    ("we want you at the office", ["office"]),
    ("i need you to be in the kitchen", ["kitchen"]),
    # jargon
    ("set goal to the office", ["office"]),
    ("set your destination as the lab", ["laboratory"]),
    # texting and transcripts
    ("plz go 2 the office", ["office"]),
    ("u go to da lab k", ["laboratory"]),
    ("go to the kitchen n then the office", ["kitchen", "office"]),
    ("go to the kitchen period", ["kitchen"]),
    ("go to the read cup", ["s1_cup_07"]),
    ("go to the blew chair", ["s1_chair_11"]),
    # politeness at the end
    ("hey buddy, would you mind heading over to the office for me? thanks a lot", ["office"]),
    ("go to the office thank you very much", ["office"]),
    # one of several: the documented policy for 'the X' (the nearest)
    ("go to one of the laptops", ["s1_laptop_34"]),
    # a goal replaced: the excluded one is a place or an object of another class
    ("go to the office, not the lab", ["office"]),
    ("go to the office instead", ["office"]),
    ("go to the kitchen rather than the office", ["kitchen"]),
    ("go to the office instead of going to the lab", ["office"]),
    ("go to the office instead of the kitchen please", ["office"]),  # (was 'cannot leave objects out')
    ("go to the office, not the lab, then the kitchen", ["office", "kitchen"]),
    ("go to the red cup, not the blue chair", ["s1_cup_07"]),
])
def test_an_idiom_is_the_trip_asked(nlu, site1, text, want):
    assert goals(nlu, site1, text) == want


@pytest.mark.parametrize("text, code, word", [
    ("go to the chair, not the red one", rs.UNSUPPORTED_WORD, "not the red one"),  # narrows the goal: no symbol
    ("go to the cup instead of the red cup", rs.UNSUPPORTED_WORD, "instead of the red cup"),
    ("go to the cup left of the laptop", rs.AMBIGUOUS, "laptop"),  # 3 laptops ('left' was 'not a known relation')
    ("go to the office or the lab", rs.AMBIGUOUS, "or"),  # was unknown_word 'or' 'not an object class'
    ("go to the red or blue cup", rs.AMBIGUOUS, "or"),
    ("turn left or right", rs.AMBIGUOUS, "or"),
    ("thanks a lot", rs.NOT_A_COMMAND, "thanks a lot"),  # was unsupported_action 'thanks'
    ("go over there", rs.AMBIGUOUS, "there"),  # was not_a_command without naming 'there'
    ("the meeting starts at noon", rs.NOT_A_COMMAND, "statement"),  # was unknown_word 'starts', 'noon'
    ("the printer needs the paper", rs.NOT_A_COMMAND, "statement"),
    ("spin around twice", rs.UNACCOUNTED, "more than once"),  # half turns or full spins? never a guess
    ("go forward 3 m twice", rs.OUT_OF_BOUNDS, "at most"),  # the repeat counts against the bound
    ("go to the lab twice", rs.UNKNOWN_WORD, "twice"),  # a trip said twice stays refused
    ("go to the office, no kitchen", rs.UNACCOUNTED, "no"),  # what does it replace? (unchanged)
])
def test_a_refusal_names_what_it_cannot_account_for(nlu, site1, text, code, word):
    got, why = refusal(nlu, site1, text)
    assert got == code, why
    assert word in why.lower()


@pytest.mark.parametrize("text, want", [
    ("turn left twice", 180.0), ("turn right twice", -180.0), ("turn left 90 degrees twice", 180.0),
    ("turn left three times", 270.0), ("turn left, I mean right", -90.0), ("turn right, no wait, left", 90.0),
])
def test_a_turn_said_twice_or_corrected(nlu, site1, text, want):
    world, places = site1
    cmd = nlu.understand(text, world, places)["command"]
    assert cmd == {"action": "turn", "angle_deg": want}


def test_a_move_said_twice_goes_twice_as_far(nlu, site1):
    world, places = site1
    assert nlu.understand("go forward 1 m twice", world, places)["command"] == {"action": "move", "distance_m": 2.0}


@pytest.mark.parametrize("text, word", [
    ("go to the kitchen lights", "lights"),  # drove to the kitchen: 'lights' is known only in 'traffic lights'
    ("go to the kitchen sign", "sign"),
    ("go to the office computer", "computer"),
    ("go to the kitchen pot", "pot"),
])
def test_a_noun_known_only_inside_a_class_name_is_never_dropped(nlu, site1, text, word):
    code, why = refusal(nlu, site1, text)
    assert code == rs.UNKNOWN_WORD and word in why


@pytest.mark.parametrize("text, want", [
    ("go to the coffee cup", "cup"), ("go to the computer chair", "chair"), ("go to the computer monitor", "monitor"),
])
def test_a_name_part_before_a_class_still_names_that_class(nlu, site1, text, want):
    world, places = site1
    cmd = nlu.understand(text, world, places)["command"]
    assert cmd["target"]["cls"] == want


def test_name_fragments_of_leaves():
    assert name_fragments([("DT", "the"), ("NN", "kitchen"), ("NNS", "lights")]) == ["lights"]
    assert name_fragments([("DT", "the"), ("NN", "traffic"), ("NN", "light")]) == []
    assert name_fragments([("DT", "the"), ("NN", "dining"), ("NN", "table")]) == []


def test_idioms_words_and_notes():
    words, notes = idioms(["it", "would", "be", "great", "if", "you", "could", "go", "to", "the", "red", "chair"])
    assert words == ["go", "to", "the", "red", "chair"]
    assert notes == ["read 'it would be great if you could' as a request"]
    words, notes = idioms(["go", "to", "the", "office", ",", "not", "the", "lab"])
    assert words == ["go", "to", "the", "office"] and "not the lab" in notes[0]
    assert idioms(["go", "to", "the", "cup"]) == (["go", "to", "the", "cup"], [])
    assert idioms(["read", "the", "book"])[0] == ["read", "the", "book"]  # a verb stays a verb
    assert idioms(["go", "2", "m", "forward"])[0] == ["go", "2", "m", "forward"]  # a count stays a count


def test_a_hedge_keeps_what_it_asks_refused(nlu, site1):
    code, why = refusal(nlu, site1, "it would be great if you could bring me a cup")
    assert code == rs.UNSUPPORTED_ACTION and "bring" in why
    code, _ = refusal(nlu, site1, "it would be great if you could not go to the kitchen")
    assert code == rs.NEGATION


# --- blind3's first run (corpus/commands/blind3.jsonl): its unclear refusals --------------------------
@pytest.mark.parametrize("text, want", [
    ("is it possible for you to go to the lab", ["laboratory"]),  # was 'a question'
    ("do you think you could turn left", ["turn"]),
    ("lab then office", ["laboratory", "office"]),  # was 'could not parse'
    ("kitchen, then storage", ["kitchen", "storage"]),
    ("the cup then the chair", ["s1_cup_09", "s1_chair_10"]),
    ("red cup then blue cup", ["s1_cup_07", "s1_cup_08"]),  # (the blue cup nearest the red one)
    ("the red cup then the kitchen", ["s1_cup_07", "kitchen"]),
    ("find me a chair", ["s1_chair_32"]),  # was 'ambiguous: 7 chair' (the parser read 'a' as 'to')
    ("can you find me a chair", ["s1_chair_32"]),
    ("take two steps back", ["move"]),  # was 'I cannot take or carry things'
    ("scoot forward a little", ["move"]),  # was '4 of 4 words are unknown'
    ("never mind", ["stop"]),  # was 'negated instructions' ('never')
    ("is it possible for you to stop", ["stop"]),
    ("never mind, go to the kitchen", ["kitchen"]),
    ("go to the office... actually, the lab", ["laboratory"]),  # a bare 'actually' before a goal corrects it
    ("don't go to the lab, go to the office", ["office"]),  # was a negation refusal
    ("never go to the lab, but go to the office instead", ["office"]),
])
def test_blind3_groundable(nlu, site1, text, want):
    assert goals(nlu, site1, text) == want


def test_blind3_motions_have_their_amount(nlu, site1):
    world, places = site1
    assert nlu.understand("take two steps back", world, places)["command"]["distance_m"] == -1.0
    assert nlu.understand("scoot forward a little", world, places)["command"]["distance_m"] == 0.5


@pytest.mark.parametrize("text, code, word", [
    ("don't go to the kitchen, go to the kitchen", rs.NEGATION, "don't"),  # the same goal: never a trip
    ("go to the kitchen, not the kitchen", rs.UNSUPPORTED_WORD, "not the kitchen"),
    ("go to the laboratory, not the lab", rs.UNSUPPORTED_WORD, "not the lab"),
    ("go anywhere but the kitchen", rs.AMBIGUOUS, "anywhere"),  # was unknown_word 'anywhere', 'but'
    ("hold on", rs.UNSUPPORTED_ACTION, "wait"),  # was 'I cannot hold things'
    ("do a 180", rs.UNSUPPORTED_ACTION, "do"),  # was 'a question' (held out: refused)
    ("do not go to the lab", rs.NEGATION, "not"),  # was 'a question'
    ("is it possible for you to bring me a cup", rs.UNSUPPORTED_ACTION, "bring"),
    ("where would i find a laptop", rs.NOT_A_COMMAND, "laptop"),  # still a question, answered
    ("don't move", rs.NEGATION, "don't"),  # held out as a refusal: unchanged
    ("take two steps to the left", rs.UNSUPPORTED_ACTION, "sideways"),  # was 'I cannot take or carry things'
    ("move 2 m right", rs.UNSUPPORTED_ACTION, "sideways"),  # was 'I cannot move things'
    ("go to the red cup or the blue cup", rs.AMBIGUOUS, "'the red cup' and 'the blue cup'"),
])
def test_blind3_refusals(nlu, site1, text, code, word):
    got, why = refusal(nlu, site1, text)
    assert got == code, why
    assert word in why.lower()


# --- a refusal that said '1 red chair … does not single one out' (probing after blind3) ------------------
@pytest.mark.parametrize("text, words", [
    ("go behind the red chair", "behind"), ("go in front of the red chair", "front"),
    ("go to the side of the red chair", "side"), ("go to the place with the red chair", "place with"),
    ("go to the room with the fridge", "room with"), ("go to the kitchen avoiding the chairs", "avoiding"),
])
def test_more_than_going_to_the_thing_is_named(nlu, site1, text, words):
    code, why = refusal(nlu, site1, text)
    assert code == rs.UNACCOUNTED and f"cannot account for {words!r}" in why
    assert "does not single one out" not in why


@pytest.mark.parametrize("text, code, word", [
    ("keep going", rs.UNSUPPORTED_ACTION, "carry on"),  # was 'I cannot keep things'
    ("carry on", rs.UNSUPPORTED_ACTION, "carry on"),  # was 'I cannot carry things'
    ("continue", rs.UNSUPPORTED_ACTION, "carry on"),  # was '1 of 1 words are unknown'
    ("go on", rs.UNSUPPORTED_ACTION, "carry on"),
    ("drive 3 meters then turn left", rs.AMBIGUOUS, "which way"),  # was "cannot account for '3' (a count)"
    ("go 50 cm", rs.AMBIGUOUS, "which way"),
])
def test_going_on_and_a_distance_without_a_way(nlu, site1, text, code, word):
    got, why = refusal(nlu, site1, text)
    assert got == code and word in why, why


def test_keep_going_to_a_place_is_going_there(nlu, site1):
    assert goals(nlu, site1, "keep going to the lab") == ["laboratory"]


@pytest.mark.parametrize("text, want", [
    ("go to the kitchen, that would be great", ["kitchen"]),  # was "cannot account for 'that would be great'"
    ("go to the kitchen if you would", ["kitchen"]),  # was "cannot account for 'if'"
    ("if you could go to the kitchen that would be great", ["kitchen"]),  # was a condition
    ("if you could please stop", ["stop"]),
    ("the lab then the office please", ["laboratory", "office"]),
])
def test_politeness_around_a_request(nlu, site1, text, want):
    assert goals(nlu, site1, text) == want


@pytest.mark.parametrize("text", [
    "if you can go to the kitchen, go to the lab",  # a condition: still refused
    "if you could go to the kitchen, then the lab",
    "if you see a cup go to it",
])
def test_a_condition_is_still_refused(nlu, site1, text):
    assert refusal(nlu, site1, text)[0] == rs.UNACCOUNTED


def test_get_out_is_leaving(nlu, site1):
    code, why = refusal(nlu, site1, "get out of the office")
    assert code == rs.UNSUPPORTED_ACTION and "leave places" in why  # was 'I cannot get (fetch) things'


# --- blind3 batch 2's first run ---------------------------------------------------------------------------
@pytest.mark.parametrize("text, want", [
    ("abort abort", ["stop"]),  # was 'I cannot stop anything but myself'
    ("stop stop stop", ["stop"]),
    ("go to the kitchen... no, the lab", ["laboratory"]),  # the dots are no word: 'no ,' before a goal corrects it
    ("send the robot to the lab", ["laboratory"]),  # was "I do not know how to 'send'"
    ("send yourself to the kitchen", ["kitchen"]),
])
def test_blind3_batch2_groundable(nlu, site1, text, want):
    assert goals(nlu, site1, text) == want


def test_sending_a_thing_stays_refused(nlu, site1):
    assert refusal(nlu, site1, "send the cup to the lab")[0] == rs.UNSUPPORTED_ACTION


@pytest.mark.parametrize("text, want", [
    ("go to the lab after the kitchen", ["kitchen", "laboratory"]),  # was 'could not parse'
    ("go to the office before the lab", ["office", "laboratory"]),  # was unknown_word 'before'
    ("after the office go to the kitchen", ["office", "kitchen"]),
    ("before the lab, go to the office", ["office", "laboratory"]),  # was "I do not know how to 'before'"
    ("go to the lab after the kitchen please", ["kitchen", "laboratory"]),
])
def test_a_place_after_after_or_before_is_a_step_in_order(nlu, site1, text, want):
    assert goals(nlu, site1, text) == want


@pytest.mark.parametrize("text", ["go to the chair after the red cup", "go to the room after the kitchen"])
def test_an_object_after_after_is_never_read_as_a_step(nlu, site1, text):
    world, places = site1
    assert nlu.understand(text, world, places)["command"] is None  # 'the chair after the cup' may be spatial


@pytest.mark.parametrize("text, want", [
    ("go to the kitchen, no wait, the lab, sorry i mean the office", ["office"]),  # was refused (blind2's note)
    ("go to the kitchen, no the lab, no the office", ["office"]),
    ("turn left, I mean right, I mean left", ["turn"]),
    ("never mind, stop", ["stop"]),  # was a negation refusal ('never')
])
def test_corrections_in_a_row(nlu, site1, text, want):
    assert goals(nlu, site1, text) == want


def test_a_correction_after_a_plan_in_a_row_is_still_refused(nlu, site1):
    text = "go to the kitchen and then the office, no wait, the lab, sorry i mean the lobby"
    assert refusal(nlu, site1, text)[0] == rs.UNACCOUNTED


# --- found by saying every command of every set again with politeness around it (none may change its goal) ----
def test_a_vocative_never_lets_an_ordinal_drop(nlu, site1):
    for text in ("hey robot, go to the first chair", "robot, go to the first chair"):
        code, why = refusal(nlu, site1, text)  # was the nearest chair: 'first' read as a plan's first step
        assert code == rs.UNSUPPORTED_WORD and "'first'" in why
    assert goals(nlu, site1, "first go to the red cup then the lab") == ["s1_cup_07", "laboratory"]


@pytest.mark.parametrize("text", ["go to the fire extinguisher and stop now", "go to the kitchen and stop there please"])
def test_a_stop_after_the_trip_never_replaces_it(nlu, site1, text):
    world, places = site1
    cmd = nlu.understand(text, world, places)["command"]
    assert cmd is not None and cmd["action"] == "navigate"  # 'and stop now' was a stop instead of the trip


@pytest.mark.parametrize("text, want", [
    ("turn left right now", 90.0),  # was a turn to the RIGHT ('right' of 'right now')
    ("turn left twice right now", 180.0), ("turn back right now", 180.0), ("turn right right now", -90.0),
])
def test_right_now_is_no_side(nlu, site1, text, want):
    world, places = site1
    assert nlu.understand(text, world, places)["command"] == {"action": "turn", "angle_deg": want}


@pytest.mark.parametrize("text, code", [
    ("turn right now", rs.AMBIGUOUS),  # 'turn right, now' or 'turn, right now'? which way
    ("go to the lab and back right now", rs.UNSUPPORTED_ACTION),  # was the lab, then 0.5 m backwards
    ("go to the lobby and then come back now", rs.PERSON_GOAL),  # was the lobby alone ('come back now' dropped)
    ("come back soon", rs.PERSON_GOAL),
])
def test_a_round_trip_or_a_return_to_the_speaker_with_a_time_word(nlu, site1, text, code):
    assert refusal(nlu, site1, text)[0] == code


def test_wrapping_a_command_never_changes_what_it_commands(nlu):
    """Every command of two sets said again with a vocative, 'right now', 'please' or 'go ahead and' (the
    wrappings that found wrong commands): never another command (a refusal is allowed: 'turn right now'
    may be 'turn, right now'). The whole check: ``nlu-server bench command-variants``."""
    from experiments.command_variants import VARIANTS, run_variants

    some = {k: VARIANTS[k] for k in ("robot, …", "… right now", "… please", "go ahead and …", "… for me please", "you …")}
    r = run_variants(("tune", "blind3"), ("site1",), some, nlu)
    assert r["said"] >= 6 * 300
    assert r["changed"] == 0, {k: v[:3] for k, v in r["per_variant"].items() if v}


@pytest.mark.parametrize("text, want", [
    ("go ahead and turn left", ["turn"]),  # was a move of 1 m forward, then the turn
    ("robot, go ahead and go to the lab", ["laboratory"]),
    ("go ahead and then turn left", ["move", "turn"]),  # 'go ahead, then …' is a move first
])
def test_go_ahead_and_is_a_preamble(nlu, site1, text, want):
    assert goals(nlu, site1, text) == want


@pytest.mark.parametrize("text", ["go to the laptop and rotate it", "rotate the chair", "spin it around"])
def test_turning_a_thing_is_refused(nlu, site1, text):
    code, why = refusal(nlu, site1, text)  # 'go to the laptop and rotate it' went to the laptop (the rest dropped)
    assert code == rs.UNSUPPORTED_ACTION and "turn things" in why


def test_an_unknown_word_read_as_its_own_phrase_is_never_dropped(nlu, site1):
    code, why = refusal(nlu, site1, "go almost to the cone for me please")  # went to the cone ('almost' an NP)
    assert code == rs.UNKNOWN_WORD and "'almost'" in why
    assert goals(nlu, site1, "make your way to the office") == ["office"]  # an idiom, not a stray word


def test_an_ampersand_is_and(nlu, site1):
    assert goals(nlu, site1, "turn around & back up") == ["turn", "move"]  # 'back up' was dropped


@pytest.mark.parametrize("text, code", [
    ("you bring me the laptop", rs.UNSUPPORTED_ACTION),  # drove to the laptop: 'you' hid the verb
    ("you clean the kitchen", rs.UNSUPPORTED_ACTION),  # drove to the kitchen
    ("you please bring me the cup", rs.UNSUPPORTED_ACTION),
    ("you escort the visitor to the lobby", rs.UNSUPPORTED_ACTION),
    ("you got to the kitchen", rs.UNSUPPORTED_ACTION),  # as 'got to the kitchen' (tune)
    ("you know where the cup is", rs.NOT_A_COMMAND),
])
def test_you_before_an_action_is_the_action(nlu, site1, text, code):
    assert refusal(nlu, site1, text)[0] == code


@pytest.mark.parametrize("text, want", [("you go to the kitchen", ["kitchen"]), ("you stop and go to the lab", ["laboratory"]),
                                        ("you please stop and go to the lab", ["laboratory"]),
                                        ("go to the fire extinguisher and stop straight away", ["s1_fire_extinguisher_31"])])
def test_you_before_a_trip_and_a_stop_after_it(nlu, site1, text, want):
    assert goals(nlu, site1, text) == want


# --- blind3 batch 3's first run -----------------------------------------------------------------------------
def test_sorry_between_commas_corrects_the_goal(nlu, site1):
    assert goals(nlu, site1, "go to the red chair, sorry, the blue chair") == ["s1_chair_11"]  # was red → blue


@pytest.mark.parametrize("text, want", [
    ("okay so what i need is for you to go over to the lab", ["laboratory"]),
    ("hmm let me think, ok, go to the office", ["office"]),  # was "I do not know how to 'let'"
    ("robot, be a dear and go to the office", ["office"]),
    ("proceed to waypoint lab", ["laboratory"]),
    ("move forward three and a half meters", ["move"]),  # was ambiguous ('and' split the amount)
    ("whoa whoa stop", ["stop"]),
    ("stop, you're going the wrong way", ["stop"]),  # a statement beside a stop: the stop stands
    ("not the kitchen, the lab", ["laboratory"]),
    ("cn u go 2 the lab plz", ["laboratory"]),
])
def test_blind3_batch3_groundable(nlu, site1, text, want):
    assert goals(nlu, site1, text) == want


def test_three_and_a_half_meters(nlu, site1):
    world, places = site1
    assert nlu.understand("move forward three and a half meters", world, places)["command"]["distance_m"] == 3.5


def test_with_me_is_accompanying_and_a_place_is_named_as_said(nlu, site1_full):
    from nlu_server.places import SitePlaces
    from shared.site import load_site, site_path
    from shared.world import true_world

    _, world, places = site1_full
    r = nlu.understand("come to the kitchen with me", world, places)
    assert r["code"] == rs.UNSUPPORTED_ACTION and "with me" in r["no_match"]  # was unknown_word
    s2 = load_site(site_path("site2"))
    r = nlu.understand("go to the corridor", true_world(s2, s2.start), SitePlaces(s2))
    assert r["code"] == rs.UNKNOWN_PLACE and "corridor" in r["no_match"]  # said 'hallway' only


@pytest.mark.parametrize("text, want", [
    ("stop and go to the lab and that's it", rs.NOT_A_COMMAND),  # was a stop: only a statement beside a stop keeps it
    ("go to the lobby and then come back over", rs.PERSON_GOAL),  # was the lobby ('come back over' dropped)
    ("i'd appreciate it if you would got to the kitchen", rs.UNSUPPORTED_ACTION),  # as 'got to the kitchen'
])
def test_more_wrappings_never_command_something_else(nlu, site1, text, want):
    assert refusal(nlu, site1, text)[0] == want


def test_a_vocative_you_before_a_stop_and_a_trip(nlu, site1):
    assert goals(nlu, site1, "hey you, stop and go to the lab") == ["laboratory"]  # was a stop


# --- blind3 batch 4's first run -----------------------------------------------------------------------------
@pytest.mark.parametrize("text, want", [
    ("when you get a chance could you head over to the office", ["office"]),  # was a condition ('when')
    ("mind going to the office?", ["office"]),  # was a question (the '?')
    ("turn left 90 then right 90", ["turn", "turn"]),  # was "cannot account for '90'"
    ("that's enough, stop", ["stop"]),  # a statement beside a stop, before it
    ("first the lab, then the office", ["laboratory", "office"]),
    ("go to the lab - no - the office", ["office"]),  # the dashes are no word
])
def test_blind3_batch4_groundable(nlu, site1, text, want):
    assert goals(nlu, site1, text) == want


def test_a_held_out_refusal_stays(nlu, site1):
    # heldout.jsonl expects a refusal for it (politeness, 11:02): not read as a request
    assert refusal(nlu, site1, "I was wondering if you could go to the lab")[0] == rs.UNACCOUNTED
    assert refusal(nlu, site1, "mind the step")[0] == rs.UNSUPPORTED_ACTION


@pytest.mark.parametrize("text", ["go to the red cup, then lab", "go to red cup then lab", "first go to red cup, then lab"])
def test_then_a_bare_place_is_a_second_step(nlu, site1, text):
    assert goals(nlu, site1, text) == ["s1_cup_07", "laboratory"]  # was the lab alone (the cup step dropped)


def test_said_to_another_assistant(nlu, site1):
    assert refusal(nlu, site1, "robot, okay google go to the kitchen")[0] == rs.NOT_A_COMMAND  # was the kitchen


def test_after_that_between_clauses_is_then(nlu, site1):
    code, _ = refusal(nlu, site1, "go to the office after that come back here")  # was the office ('come back' dropped)
    assert code == rs.PERSON_GOAL
    assert goals(nlu, site1, "go to the office afterwards go to the lab") == ["office", "laboratory"]


@pytest.mark.parametrize("text, want", [("can you go ahead and go to the lab", ["laboratory"]),  # was 1 m forward first
                                        ("you go ahead and turn left", ["turn"])])
def test_go_ahead_and_after_a_request(nlu, site1, text, want):
    assert goals(nlu, site1, text) == want
