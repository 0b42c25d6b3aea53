"""The NLU's boundary (issue 27): a command only for what was asked, spelling that keeps the
meaning, one policy for "the X" where several fit, egocentric motions, reason codes."""
import math
import queue

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from nlu_server import accountant
from nlu_server import reasons as rs
from nlu_server import symbols as sy
from nlu_server.accountant import MAX_MOVE_M, account
from nlu_server.derivation import compact_world
from nlu_server.instruction import InstructionFailed, InstructionPipeline, command_from
from nlu_server.nlu import NLU
from nlu_server.parser import ParseError
from nlu_server.places import SitePlaces
from shared.geometry import Pose2D
from shared.messages import Command, InstructRequest, PlanStep, decode, encode
from shared.site import load_site, site_path
from shared.world import true_world
from tests.executor_run import run_command


@pytest.fixture(scope="module")
def nlu():
    return NLU.load()


@pytest.fixture(scope="module")
def site1():
    s = load_site(site_path("site1"))
    return s, true_world(s, s.start), SitePlaces(s)


def said(nlu, site, text):
    _, world, places = site
    return nlu.understand(text, world, places)


# --- 1. a command only for what was asked (the failures) ------------------------------
@pytest.mark.parametrize("text, code, word", [
    ("come with me please", rs.UNSUPPORTED_ACTION, "come with"),
    ("move away from the sink", rs.UNSUPPORTED_ACTION, "move away"),
    ("bring me the red mug", rs.UNSUPPORTED_ACTION, "bring"),
    ("stop the tap", rs.UNSUPPORTED_ACTION, "stop the tap"),
    ("check the sink", rs.UNSUPPORTED_ACTION, "check"),
    ("go to the kitchen and grab the plate", rs.UNSUPPORTED_ACTION, "grab"),  # no silent partial execution
    ("follow mark to the office", rs.UNSUPPORTED_ACTION, "follow"),
    ("take the umbrella to the hallway", rs.UNSUPPORTED_ACTION, "take"),
    ("please turn on the microwave", rs.UNSUPPORTED_ACTION, "turn on"),
    ("open the fridge", rs.UNSUPPORTED_ACTION, "open"),
    ("look at the monitor", rs.UNSUPPORTED_ACTION, "look"),
    ("go get the red cup", rs.UNSUPPORTED_ACTION, "get"),
    ("come to me", rs.PERSON_GOAL, "me"),
    ("come here", rs.PERSON_GOAL, "here"),
    ("go to the lobby and then come back", rs.PERSON_GOAL, "back"),
    ("look for daniel", rs.UNKNOWN_WORD, "daniel"),  # 'look for' is finding; 'daniel' is not 'cancel'
    ("the cup is in the kitchen", rs.NOT_A_COMMAND, "statement"),
    ("thank you robot", rs.NOT_A_COMMAND, "not a command"),
    ("is the red cup in the kitchen?", rs.NOT_A_COMMAND, "question"),
    ("go to the bedroom", rs.UNKNOWN_PLACE, "bedroom"),
    ("go to the big cup", rs.UNKNOWN_WORD, "big"),
])
def test_what_the_robot_cannot_do_is_refused_naming_it(nlu, site1, text, code, word):
    r = said(nlu, site1, text)
    assert r["command"] is None and r["code"] == code and word in r["no_match"], r
    if code == rs.UNSUPPORTED_ACTION:
        assert "I can go to places and objects" in r["no_match"]  # and says what it can do


def test_a_refusal_before_grounding_carries_its_code_and_words(nlu):
    with pytest.raises(ParseError) as e:
        nlu.parse("bring me the red mug")
    assert e.value.code == rs.UNSUPPORTED_ACTION and e.value.words == ("bring me the red mug",)
    with pytest.raises(ParseError) as e:
        nlu.parse("don't go to the kitchen")
    assert e.value.code == rs.NEGATION
    with pytest.raises(ParseError) as e:
        nlu.parse("go to the chair above the sink")
    assert e.value.code == rs.UNSUPPORTED_WORD and "above" in e.value.words


def test_trips_that_sound_like_actions_still_go(nlu, site1):
    for text, place in [("take me to the kitchen please", "kitchen"), ("bring me to the lab", "laboratory"),
                        ("could you get me to the hallway", "hallway"), ("return to the office", "office")]:
        r = said(nlu, site1, text)
        assert r["command"] == {"action": "navigate", "place": place, "goal": r["command"]["goal"]}, (text, r)
    r = said(nlu, site1, "look for the red umbrella in the hallway")
    assert r["command"]["target"]["id"] == "s1_umbrella_29"


def test_a_where_question_is_answered_and_nothing_moves(nlu, site1):
    r = said(nlu, site1, "where is the red umbrella in the hallway")
    assert r["command"] is None and r["code"] == rs.NOT_A_COMMAND
    assert "s1_umbrella_29" in r["answer"] and "hallway" in r["answer"] and "m from me" in r["answer"]
    r = said(nlu, site1, "do you know where the keyboard is")
    assert r["command"] is None and "s1_keyboard" in r["answer"]
    r = said(nlu, site1, "where's the car")  # none on site 1: said so, still no command
    assert r["command"] is None and r["code"] == rs.ABSENT_OBJECT and "no car" in r["answer"]


# --- 2. spelling that never changes the meaning ----------------------------------------------
def test_english_words_are_never_corrected_into_known_ones(nlu):
    for word in ("come", "mark", "daniel", "tap", "cap", "bedroom"):
        assert nlu.parser.correct(word) is None, word
    assert nlu.parser.correct("kichen", "the") == "kitchen"
    assert nlu.parser.correct("naviagte") == "navigate"  # a swap of two letters is one slip
    assert nlu.parser.correct("umbrela", "the") == "umbrella"
    assert nlu.parser.correct("cupp", "the") is None  # a short word: never a one-letter edit
    assert "mugs" in nlu.parser.lexicon  # a plural of a known object is a word (the class lexicon, issue 27)
    for slip in ("stopp", "cancl", "cancell", "haltt", "abortt"):  # never into a word that stops the robot
        assert nlu.parser.correct(slip) not in ("stop", "cancel", "halt", "abort"), slip


def test_a_correction_keeps_the_role_of_the_word(nlu):
    # after a determiner a slip is a noun or an adjective, never a verb
    assert nlu.parser.correct("navigatte", "the") is None
    assert nlu.parser.correct("navigatte") == "navigate"


# --- 3. one policy for "the X" where several fit -----------------------------------------------
def test_several_fit_the_nearest_with_the_others_named(nlu, site1):
    world = site1[1]
    r = said(nlu, site1, "go to the chair")
    pose = world.robot_pose
    chairs = sorted((o for o in world.objects if o.cls == "chair"),
                    key=lambda o: math.hypot(o.center[0] - pose.x, o.center[1] - pose.y))
    assert r["command"]["target"]["id"] == chairs[0].id and r["command"]["policy"] == "nearest of 7"
    assert r["command"]["confidence"] <= 1 / 7 + 1e-6  # shared among the seven, never 0.9999
    assert [a["id"] for a in r["alternatives"]] == [o.id for o in chairs[1:]]
    assert all(o.id in r["notes"][0] for o in chairs)
    fridges = said(nlu, site1, "go to the fridge")
    assert fridges["command"]["target"]["id"] == "s1_refrigerator_03"  # 10.6 m, not the one 23 m away
    assert said(nlu, site1, "go to the fridges")["command"]["target"]["id"] == "s1_refrigerator_03"  # plurals too


def test_the_policy_is_the_same_under_b_and_of_ap(nlu, site1):
    _, world, _ = site1
    for text in ("go to the fridge", "go to the red cup", "go to the chairs in the kitchen"):
        parsed = nlu.parse(text)
        scenes, cls = nlu.infer_scenes(parsed), nlu.infer_classifiers(parsed)
        small = compact_world(world, [sy.scene(s) for s in scenes], cls)
        assert nlu.ground(parsed, world).command["target"]["id"] == nlu.ground(parsed, small).command["target"]["id"]


# --- 4. egocentric motions -------------------------------------------------------------------
@pytest.mark.parametrize("text, command", [
    ("go forward two meters", {"action": "move", "distance_m": 2.0}),
    ("please move forward", {"action": "move", "distance_m": 1.0}),
    ("back up", {"action": "move", "distance_m": -0.5}),
    ("go back 1.5 m", {"action": "move", "distance_m": -1.5}),
    ("turn left", {"action": "turn", "angle_deg": 90.0}),
    ("turn right 45 degrees", {"action": "turn", "angle_deg": -45.0}),
    ("turn 30 degrees to the left", {"action": "turn", "angle_deg": 30.0}),
    ("turn around", {"action": "turn", "angle_deg": 180.0}),
    ("turn a quarter turn to the right", {"action": "turn", "angle_deg": -90.0}),
    ("turn a half turn", {"action": "turn", "angle_deg": 180.0}),
    ("turn left slowly", {"action": "turn", "angle_deg": 90.0, "speed": 0.5}),
    ("turn left and go forward 2 m", {"action": "plan", "steps": [{"action": "turn", "angle_deg": 90.0},
                                                                 {"action": "move", "distance_m": 2.0}]}),
])
def test_motions_people_say(nlu, site1, text, command):
    r = said(nlu, site1, text)
    assert r["command"] == command, r


@pytest.mark.parametrize("text, code", [
    (f"go forward {int(MAX_MOVE_M * 4)} meters", rs.OUT_OF_BOUNDS),
    ("turn left 720 degrees", rs.OUT_OF_BOUNDS),
    ("turn", rs.AMBIGUOUS),
    ("go forward 3", rs.AMBIGUOUS),  # 3 what?
    ("go left", rs.UNSUPPORTED_ACTION),  # the base does not move sideways
    ("turn left at the sink", rs.UNACCOUNTED),
    ("go to the kitchen, turn left and go to the office", rs.UNSUPPORTED_ACTION),  # a motion between trips
])
def test_motions_past_their_bounds_or_unclear_are_refused(nlu, site1, text, code):
    r = said(nlu, site1, text)
    assert r["command"] is None and r["code"] == code, r


def test_a_motion_before_or_after_a_trip_makes_a_plan(nlu, site1):
    r = said(nlu, site1, "turn left and go to the kitchen")
    assert r["command"]["action"] == "plan" and r["command"]["steps"][0] == {"action": "turn", "angle_deg": 90.0}
    assert r["command"]["steps"][1]["place"] == "kitchen" and len(r["command"]["steps"]) == 2
    r = said(nlu, site1, "go to the red umbrella in the hallway and then turn around")
    assert [s.get("target", {}).get("id") or s["action"] for s in r["command"]["steps"]] == ["s1_umbrella_29", "turn"]


def test_a_plan_of_three_goals_is_one_trip_per_goal(nlu, site1):
    r = said(nlu, site1, "go to the office, then the kitchen, then the red umbrella")
    steps = r["command"]["steps"]
    assert [s.get("place") or s["target"]["id"] for s in steps] == ["office", "kitchen", "s1_umbrella_19"]
    # (the nearest red umbrella to the kitchen, where the robot is by then: the one in the storage)
    r = said(nlu, site1, "go to the office, then the kitchen, then the lobby")  # site 1 has no lobby
    assert r["command"] is None and r["code"] == rs.UNKNOWN_PLACE and "step 3" in r["no_match"]
    parsed = nlu.parse("go to the office, then to the laptop, then to the fridge")
    assert {"detector(laptop)", "detector(refrigerator)"} <= set(nlu.infer_classifiers(parsed))


def test_stop_stays_stop_and_speed_words_are_honoured_or_named(nlu, site1):
    for text in ("stop", "stop right now", "robot, stop", "cancel that please", "halt"):
        assert said(nlu, site1, text)["command"] == {"action": "stop"}, text
    r = said(nlu, site1, "slowly go to the red umbrella in the hallway")
    assert r["command"]["speed"] == 0.5 and r["command"]["target"]["id"] == "s1_umbrella_29"
    r = said(nlu, site1, "quickly go to the red umbrella in the hallway")
    assert "speed" not in r["command"] and any("ignored 'quickly'" in n for n in r["notes"])


def test_account_reads_the_sentence_before_the_dcgs():
    a = account(["please", "go", "forward", "two", "meters", "slowly"])
    assert a.kind == "motion" and a.motions[0].amount == 2.0 and a.speed == 0.5
    assert account(["where", "is", "the", "cup"]).kind == "question"
    assert account(["go", "to", "the", "cup", "and", "then", "to", "the", "lab"]).kind == "trip"


# --- the executor performs them (simulator) ---------------------------------------------------
def _execute(cmd, start=None, **kw):
    return run_command(cmd, start or Pose2D(1.0, 1.0, 0.0), **kw)


def test_the_executor_moves_and_turns_within_bounds():
    sts, p = _execute(Command(id="m1", robot="husky1", action="move", distance_m=2.0))
    assert sts[-1].state == "arrived" and p.x == pytest.approx(3.0) and p.y == pytest.approx(1.0)
    sts, p = _execute(Command(id="m2", robot="husky1", action="move", distance_m=-0.5), Pose2D(1, 1, math.pi / 2))
    assert sts[-1].state == "arrived" and p.x == pytest.approx(1.0) and p.y == pytest.approx(0.5)
    sts, p = _execute(Command(id="t1", robot="husky1", action="turn", angle_deg=-90.0))
    assert sts[-1].state == "arrived" and p.yaw == pytest.approx(-math.pi / 2) and (p.x, p.y) == (1.0, 1.0)
    sts, p = _execute(Command(id="p1", robot="husky1", action="plan", steps=[
        PlanStep(action="turn", angle_deg=90.0), PlanStep(action="move", distance_m=1.0)]))
    assert sts[-1].state == "arrived" and p.x == pytest.approx(1.0) and p.y == pytest.approx(2.0)
    for bad, why in [(Command(id="b1", robot="husky1", action="move", distance_m=40.0), "beyond"),
                     (Command(id="b2", robot="husky1", action="turn", angle_deg=float("nan")), "finite"),
                     (Command(id="b3", robot="husky1", action="move", distance_m=3.0), "leave the site")]:
        sts, p = _execute(bad, bounds=(0.0, 0.0, 2.0, 2.0))
        assert sts[-1].state == "failed" and why in sts[-1].message and (p.x, p.y) == (1.0, 1.0), sts[-1]


def test_slowly_takes_longer():
    def steps(speed):
        sts, _ = _execute(Command(id="s", robot="husky1", action="move", distance_m=2.0, speed=speed), report_every=0.001)
        return sum(s.state == "moving" for s in sts)

    assert steps(0.5) > 1.5 * steps(None)


def test_motion_commands_go_over_the_wire():
    c = command_from({"action": "move", "distance_m": -0.5, "speed": 0.5}, "husky1")
    back = decode(encode(c), Command)
    assert back.action == "move" and back.distance_m == -0.5 and back.speed == 0.5
    c = command_from({"action": "plan", "steps": [{"action": "turn", "angle_deg": 180.0}]}, "husky1")
    assert decode(encode(c), Command).steps[0].angle_deg == 180.0


# --- 6. machine-readable reasons through the service's pipeline ------------------------------
def test_the_pipeline_replies_with_codes(nlu, site1):
    s = site1[0]
    pipe = InstructionPipeline(nlu)
    perceive = lambda z, p, left: true_world(s, s.start)
    with pytest.raises(InstructionFailed) as e:
        pipe.run(InstructRequest(text="bring me the red mug", robot="husky1"), perceive)
    assert e.value.code == rs.UNSUPPORTED_ACTION and "bring" in str(e.value)
    res, _ = pipe.run(InstructRequest(text="go to the microwave in the hallway", robot="husky1"), perceive)
    assert not res.ok and res.code == rs.ABSENT_OBJECT and "no microwave" in res.no_match
    res, _ = pipe.run(InstructRequest(text="where is the red umbrella in the hallway", robot="husky1"), perceive)
    assert res.command is None and res.code == rs.NOT_A_COMMAND and "s1_umbrella_29" in res.answer
    res, _ = pipe.run(InstructRequest(text="turn around", robot="husky1"), perceive)
    assert res.ok and res.command.action == "turn" and res.command.angle_deg == 180.0
    res, _ = pipe.run(InstructRequest(text="go to the fridge", robot="husky1"), perceive, robot_pose=s.start)
    assert res.ok and res.command.target.id == "s1_refrigerator_03" and "nearest" in res.notes[0]


_POOL = sorted(set(accountant.VOCABULARY) | set(accountant.NUMBERS) | set(accountant.LENGTH_UNITS)
               | set(accountant.ANGLE_UNITS) | {"the", "to", "and", "then", ",", "me", "you", "is", "where", "cup",
                                                 "kitchen", "chair", "red", "nearest", "2", "1.5", "please", "?"})


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.sampled_from(_POOL), min_size=1, max_size=9))
def test_any_mix_of_the_boundarys_words_gets_a_command_or_a_coded_refusal(nlu, site1, words):
    r = said(nlu, site1, " ".join(words))
    assert (r["command"] is None) == bool(r["no_match"]) and (r["command"] is not None or r["code"] in rs.CODES), r
    if r["command"] is not None and r["command"]["action"] in ("move", "turn"):
        amount = r["command"].get("distance_m") or r["command"].get("angle_deg")
        assert 0 < abs(amount) <= (MAX_MOVE_M if r["command"]["action"] == "move" else 360)


def test_a_real_bases_motion_is_a_nav2_goal_at_its_end_pose():
    """robot_agent.ros.nav.Nav2Executor: a turn or move is the end pose sent to nav2, arrived only when
    the robot's own pose gets there (here a stand-in base that drives to each goal it is sent)."""
    from robot_agent.ros.nav import Goal, Nav2Executor

    pose = [Pose2D(1.0, 1.0, 0.0)]

    class Base:  # what nav2 does with a goal: the robot ends up there
        def __init__(self):
            self.sent = []

        def send(self, p, frame):
            self.sent.append(p)
            pose[0] = p
            return Goal(p, frame, "topic", sent_at=0.0)

        def cancel(self, goal, here=None):
            return "cancelled"

    base, out = Base(), queue.Queue()
    ex = Nav2Executor("husky1", base, "map", lambda: pose[0], out.put, period=0.01)
    try:
        ex.submit(Command(id="t", robot="husky1", action="turn", angle_deg=90.0))
        while (st := out.get(timeout=10)).state not in ("arrived", "failed"):
            pass
        assert st.state == "arrived" and base.sent[-1].yaw == pytest.approx(math.pi / 2)
        assert (base.sent[-1].x, base.sent[-1].y) == (1.0, 1.0)
        ex.submit(Command(id="m", robot="husky1", action="move", distance_m=2.0))
        while (st := out.get(timeout=10)).state not in ("arrived", "failed") or st.command_id != "m":
            pass
        assert st.state == "arrived" and base.sent[-1].y == pytest.approx(3.0) and base.sent[-1].x == pytest.approx(1.0)
    finally:
        ex.close()


# --- the blind check's first run (corpus/commands/blind.jsonl) ---------------------------------
@pytest.mark.parametrize("digits, words", [("go to the 3rd closest chair", "go to the third closest chair"),
                                           ("go to the 2nd farthest laptop", "go to the second farthest laptop")])
def test_an_ordinal_in_digits_is_the_spelled_ordinal(nlu, site1, digits, words):
    a, b = said(nlu, site1, digits), said(nlu, site1, words)
    assert b["command"] is not None and a["command"] == b["command"]


def test_a_digit_ordinal_past_the_known_ones_is_still_refused(nlu, site1):
    r = said(nlu, site1, "go to the 11th chair")
    assert r["command"] is None and r["code"] == rs.UNSUPPORTED_WORD


def test_an_object_in_a_place_the_site_lacks_is_refused_naming_the_place(nlu, site1):
    r = said(nlu, site1, "go to the chair in the lobby")  # site 1 has chairs, but no lobby
    assert r["command"] is None and r["code"] == rs.UNKNOWN_PLACE and "lobby" in r["no_match"]


def test_an_ordinal_past_the_objects_there_are_is_absent_not_ambiguous(nlu, site1):
    r = said(nlu, site1, "go to the fourth nearest fridge")  # site 1 has two fridges
    assert r["command"] is None and r["code"] == rs.ABSENT_OBJECT and "fourth" in r["no_match"]
