"""Issue 15: object-relative relations, ordinals, places as goals, sequences and stop, and no
silent misreadings. Expected answers are computed here from the geometry (numpy over the site
file or a hand-made world), never by the NLU models."""
from __future__ import annotations

import numpy as np
import pytest

from nlu_server import symbols as sy
from nlu_server.derivation import derive, supports
from nlu_server.features import GroundingSpace
from nlu_server.generator import Meaning, instruction_tree, world_for_construct
from nlu_server.instruction import command_from
from nlu_server.nlu import NLU
from nlu_server.places import SitePlaces, occupancy
from nlu_server.training import evaluate_constructs
from nlu_server.worldview import Constraints, WorldArrays, landmark_pick, ranked, referents
from shared.geometry import Pose2D
from shared.messages import Command, PlanStep, Target, decode, encode
from shared.site import load_site, site_path
from shared.world import WorldModel, true_world
from tests.executor_run import run_command
from tests.nlu_worlds import obj


@pytest.fixture(scope="module")
def nlu():
    return NLU.load()


@pytest.fixture(scope="module")
def site1():
    s = load_site(site_path("site1"))
    return s, true_world(s, s.start)


def _frame_world() -> WorldModel:
    """Robot at the origin facing +x; landmark sink at (5, 0); cups in each sector around it."""
    return WorldModel(objects=[
        obj("sink", "sink", "gray", 5, 0, "kitchen"),
        obj("front", "cup", "red", 4, 0, "kitchen"), obj("behind", "cup", "red", 6.6, 0, "kitchen"),
        obj("left", "cup", "red", 5, 1.2, "kitchen"), obj("right", "cup", "blue", 5, -1.5, "kitchen"),
    ], robot_pose=Pose2D(0.0, 0.0, 0.0))


@pytest.mark.parametrize("rel,want", [("in_front_of", "front"), ("behind", "behind"), ("left_of", "left"),
                                      ("right_of", "right"), ("near", "front"), ("far", "behind")])
def test_landmark_frame_is_the_robots_view(rel, want):
    wa = WorldArrays(_frame_world())
    cups = wa.cls == wa.cls[wa.index["front"]]
    got = landmark_pick(cups, wa, {(rel, "sink")})
    assert [wa.ids[i] for i in np.flatnonzero(got)] == [want]


def test_frame_turns_with_the_robot():
    """Seen from the other side (robot at (10, 0)), front and behind swap, and so do left and right."""
    w = _frame_world()
    w.robot_pose = Pose2D(10.0, 0.0, np.pi)
    wa = WorldArrays(w)
    cups = wa.cls == wa.cls[wa.index["front"]]
    pick = {r: wa.ids[int(np.flatnonzero(landmark_pick(cups, wa, {(r, "sink")}))[0])]
            for r in ("in_front_of", "behind", "left_of", "right_of")}
    assert pick == {"in_front_of": "behind", "behind": "front", "left_of": "right", "right_of": "left"}


def test_ordinal_ranks_and_too_few():
    key = np.array([5.0, 1.0, 3.0, 2.0])
    mask = np.array([True, True, True, False])
    assert np.flatnonzero(ranked(mask, key, 2)).tolist() == [2]
    assert not ranked(mask, key, 4).any()  # three candidates have no fourth
    wa = WorldArrays(_frame_world())
    c = Constraints(types={"cup"}, relatives={("near", "sink")}, ordinals={2})
    assert [wa.ids[i] for i in np.flatnonzero(referents(c, wa))] == ["left"]  # 1.0 m, 1.2 m, 1.5 m, 1.6 m


def test_relational_scores_equal_the_dense_features():
    rng = np.random.default_rng(0)
    space = GroundingSpace(_frame_world())
    w = rng.normal(size=len(space.RELATIONAL))
    for syms in ([sy.object_type("cup"), sy.relative("near", "sink"), sy.ordinal(2)],
                 [sy.object_type("cup"), sy.relation("farthest"), sy.ordinal(3)],
                 [sy.region("kitchen"), sy.goto("kitchen")], [sy.obj("sink"), sy.color("red")]):
        child = space.mask(syms)
        assert np.allclose(space.relational(child) @ w, space.relational_scores(child, w))


def test_landmark_derivation_needs_the_landmark_detector():
    rng = __import__("random").Random(4)
    m = Meaning("cup", None, "kitchen", None, None, ("near", "microwave", None))
    world, target, lm = world_for_construct(rng, m)
    tree = derive(instruction_tree(rng, m, target, lm), world)
    per = tree.groundings["perception"]
    assert "detector(microwave)" in per and "detector(cup)" in per
    scenes = tree.groundings["scene"]
    assert supports(tree, world, scenes, per)
    assert not supports(tree, world, scenes, [c for c in per if c != "detector(microwave)"])


def _expected(site, world, cls, key, k=1):
    cands = [o for o in world.objects if o.cls == cls]
    return sorted(cands, key=key)[k - 1].id


def test_issue_examples_reach_the_geometric_answer(nlu, site1):
    site, world = site1
    p = np.array([site.start.x, site.start.y])
    xy = {o.id: np.asarray(o.center[:2]) for o in world.objects}
    fe = next(o for o in world.objects if o.cls == "fire_extinguisher").id
    plant = next(o for o in world.objects if o.cls == "potted_plant").id
    cases = {
        "the chair farthest from the fire extinguisher":
            _expected(site, world, "chair", lambda o: -np.linalg.norm(xy[o.id] - xy[fe])),
        "the suitcase that is nearest to the potted plant":
            _expected(site, world, "suitcase", lambda o: np.linalg.norm(xy[o.id] - xy[plant])),
        "go to the second closest chair": _expected(site, world, "chair", lambda o: np.linalg.norm(xy[o.id] - p), 2),
        "go to the third farthest cup": _expected(site, world, "cup", lambda o: -np.linalg.norm(xy[o.id] - p), 3),
    }
    for text, want in cases.items():
        r = nlu.understand(text, world)
        assert r["command"] is not None, (text, r["no_match"])
        assert r["command"]["target"]["id"] == want, text
        assert "bbox" in r["classifiers"]


@pytest.mark.parametrize("text,word", [
    ("go to the ball near the chair", "ambiguous"),       # seven chairs
    ("go to the cup near the car", "car"),                # no car on site 1
    ("go to the cup above the microwave", "above"),
    ("go to the two chairs", "two"),
    ("go to the 3 cups", "3"),
    ("go to the last chair", "last"),
    ("go to the sixth closest chair", "sixth"),
    ("go to the cup closer to the sink", "closer"),       # not spell-corrected into 'closest'
    ("go to the red blue cup", "contradictory"),
    ("go to the cup in the kitchen in the office", "contradictory"),
])
def test_meaning_changing_words_are_refused_by_name(nlu, site1, text, word):
    r = nlu.understand(text, site1[1])
    assert r["command"] is None
    assert word in r["no_match"]


def test_no_stop_or_relation_on_a_guess(nlu, site1):
    world = site1[1]
    assert nlu.understand("please leave", world)["command"] is None  # an unknown verb is not 'stop'
    assert nlu.understand("stop right now", world)["command"] == {"action": "stop"}  # 'right now' is no relation
    r = nlu.understand("alright, go to the keyboard in the office", world)  # 'alright' is not read as 'right'
    assert r["command"] is not None and r["command"]["target"]["id"] == "s1_keyboard_36", r["no_match"]


def test_spelling_correction_and_synonyms_still_work(nlu, site1):
    r = nlu.understand("go to the seccond clossest chair", site1[1])
    assert r["corrections"] and r["command"] is not None
    assert r["command"]["target"]["id"] == nlu.understand("go to the second nearest chair", site1[1])["command"]["target"]["id"]


def test_place_goal_is_free_reachable_and_inside(nlu, site1):
    site, world = site1
    places = SitePlaces(site)
    r = nlu.understand("drive to the kitchen", world, places)
    cmd = r["command"]
    assert cmd is not None and cmd["place"] == "kitchen", r
    gx, gy = cmd["goal"]
    assert site.label_at([gx, gy]) == "kitchen"
    free, xs, ys = occupancy(site)
    assert free[int(np.argmin(abs(ys - gy))), int(np.argmin(abs(xs - gx)))]
    r = nlu.understand("go to the lobby", world, places)  # site 1 has no lobby
    assert r["command"] is None and "lobby" in r["no_match"]


def test_sequence_is_an_ordered_plan_and_stop(nlu, site1):
    site, world = site1
    r = nlu.understand("go to the red umbrella in the hallway and then to the kitchen", world, SitePlaces(site))
    cmd = r["command"]
    assert cmd is not None and cmd["action"] == "plan", r
    assert [s.get("place") or s["target"]["id"] for s in cmd["steps"]] == ["s1_umbrella_29", "kitchen"]
    r = nlu.understand("drive to the office, then go to the black monitor", world, SitePlaces(site))
    assert [s.get("place") or s["target"]["id"] for s in r["command"]["steps"]] == ["office", "s1_monitor_33"]
    r = nlu.understand("go to the red umbrella and then to the kitchen", world, SitePlaces(site))  # two red umbrellas
    # issue 27's policy for "the X" where several fit, in a plan too: the nearest (6.5 m, not 28 m), named
    assert [s.get("place") or s["target"]["id"] for s in r["command"]["steps"]] == ["s1_umbrella_19", "kitchen"]
    assert "step 1: 2 objects fit" in r["notes"][0]
    r = nlu.understand("go to the kitchen and then to the lobby", world, SitePlaces(site))
    assert r["command"] is None and "step 2" in r["no_match"] and "lobby" in r["no_match"]
    for text in ("stop", "cancel that", "please stop the robot"):
        assert nlu.understand(text, world)["command"] == {"action": "stop"}, text


def test_plan_command_roundtrips():
    c = command_from({"action": "plan", "steps": [
        {"action": "navigate", "target": {"id": "o1", "cls": "cup", "color": "red", "center": [1, 2, 0.5],
                                          "scene": "kitchen"}},
        {"action": "navigate", "place": "office", "goal": [3.0, 4.0]}]}, "husky1")
    back = decode(encode(c), Command)
    assert back.action == "plan" and back.steps[1].place == "office" and back.steps[0].target.id == "o1"


def test_executor_runs_a_plan_step_by_step():
    t = Target(id="o1", cls="cup", color="red", center=[3.0, 0.0, 0.5], scene="kitchen")
    cmd = Command(id="p1", robot="husky1", action="plan",
                  steps=[PlanStep(target=t), PlanStep(place="office", goal=[3.0, 4.0])])
    sts, pose = run_command(cmd, bounds=(-10, -10, 10, 10))
    assert sts[-1].state == "arrived" and "2 steps" in sts[-1].message
    steps_seen = [s.message.split(":")[0] for s in sts if s.message.startswith("step")]
    assert steps_seen.index("step 1/2") < steps_seen.index("step 2/2")
    assert abs(pose.x - 3.0) < 1e-6 and abs(pose.y - 4.0) < 1e-6  # the place goal itself (no standoff)


def test_executor_stops_a_plan_at_an_impossible_step():
    t = Target(id="o1", cls="cup", color="red", center=[3.0, 0.0, 0.5], scene="kitchen")
    cmd = Command(id="p2", robot="husky1", action="plan",
                  steps=[PlanStep(target=t), PlanStep(place="lobby"), PlanStep(target=t)])
    sts, _ = run_command(cmd, bounds=(-10, -10, 10, 10))
    assert sts[-1].state == "failed" and "step 2/3" in sts[-1].message and "lobby" in sts[-1].message
    assert not any(s.message.startswith("step 3/3") for s in sts)


def test_heldapart_phrasings_per_construct(nlu):
    r = evaluate_constructs(nlu)
    bad = [x for x in r["rows"] if not x["correct"]]
    for c, e in r["constructs"].items():
        assert e["accuracy"] >= 0.95 or e["n"] - e["correct"] <= 0, (c, bad)


@pytest.mark.parametrize("site_name", ["site1", "site2"])
def test_compact_world_keeps_the_landmark(nlu, site_name):
    """The bench tables' relation rows: the inferred z* and P* name the landmark's detector, and
    grounding in the compact world Υ*(z*, P*) gives the same command as in the whole world (B)."""
    import json

    from experiments.tables import RELATIONS
    from nlu_server.derivation import compact_world

    site = load_site(site_path(site_name))
    world = true_world(site, site.start)
    rows = json.loads(RELATIONS.read_text())[site_name]
    assert len(rows) >= 2
    for ins in rows:
        parsed = nlu.parse(ins["text"])
        scenes, cls = nlu.infer_scenes(parsed), nlu.infer_classifiers(parsed)
        assert sorted(scenes) == sorted(ins["scenes"]), ins["text"]
        assert sorted(c[len("detector("):-1] for c in cls if c.startswith("detector(")) == sorted(ins["classes"])
        full = nlu.ground(parsed, world).command
        small = nlu.ground(parsed, compact_world(world, [sy.scene(s) for s in scenes], cls)).command
        assert full is not None and small is not None, ins["text"]
        assert small["target"]["id"] == full["target"]["id"], ins["text"]


def test_pipeline_stop_and_place_need_no_perception(nlu):
    """'stop' and 'go to the kitchen' go out without asking perception; an object step does ask."""
    from nlu_server.instruction import InstructionPipeline
    from shared.messages import InstructRequest

    asked = []

    def perceive(z, p, left):
        asked.append((z, p))
        return WorldModel(objects=[obj("c1", "cup", "red", 2, 0, "kitchen")], robot_pose=Pose2D(0.0, 0.0, 0.0))

    pipe = InstructionPipeline(nlu)
    res, _ = pipe.run(InstructRequest(text="stop", robot="husky1", dry_run=True), perceive)
    assert res.ok and res.command.action == "stop" and not asked
    res, _ = pipe.run(InstructRequest(text="drive to the kitchen", robot="husky1", dry_run=True), perceive)
    assert res.ok and res.command.place == "kitchen" and res.command.goal is None and not asked
    res, _ = pipe.run(InstructRequest(text="go to the red cup and then to the kitchen", robot="husky1",
                                      dry_run=True), perceive)
    assert asked and res.ok and res.command.action == "plan", res.no_match
    assert [s.target.id if s.target else s.place for s in res.command.steps] == ["c1", "kitchen"]


def _two_room_map():
    """A 4 m × 2 m map (0.1 m cells): kitchen on the left half, office on the right, walls around."""
    from shared.places import PlaceMap

    label = np.zeros((20, 40), np.uint8)
    label[:, 20:] = 1
    occupied = np.zeros((20, 40), bool)
    occupied[[0, -1], :] = occupied[:, [0, -1]] = True
    return PlaceMap(0.1, (0.0, 0.0), ["kitchen", "office"], label, np.full((20, 40), 255, np.uint8), occupied)


def test_the_service_pipeline_sends_the_place_point_of_the_robots_map(nlu):
    """A place goal carries the free point of the robot's own place map when the service can get
    it; without the map the command goes without a point (the robot resolves it); a place the map
    lacks is a no_match naming it; instructions without a place never fetch the map."""
    from nlu_server.instruction import InstructionPipeline
    from nlu_server.places import MapPlaces
    from shared.messages import InstructRequest

    m = _two_room_map()
    fetched = []

    def places_of(left):
        fetched.append(left)
        return MapPlaces.of(m, "husky1")

    def perceive(z, p, left):
        return WorldModel(objects=[obj("c1", "cup", "red", 3.5, 1.0, "office")], robot_pose=Pose2D(0.5, 1.0, 0.0))

    pipe = InstructionPipeline(nlu)
    res, _ = pipe.run(InstructRequest(text="go to the kitchen", robot="husky1", dry_run=True), perceive,
                      places_of=places_of)
    x, y = res.command.goal
    assert res.ok and res.command.place == "kitchen" and (x, y) == pytest.approx(m.free_point("kitchen"), abs=1e-3)
    assert 0.1 < x < 2.0 and 0.1 < y < 1.9 and len(fetched) == 1 and 0 < fetched[0] <= 30
    res, _ = pipe.run(InstructRequest(text="go to the red cup and then to the office", robot="husky1",
                                      dry_run=True), perceive, places_of=places_of)
    assert res.ok and [s.place for s in res.command.steps] == [None, "office"]
    assert res.command.steps[1].goal == pytest.approx(m.free_point("office"), abs=1e-3)
    assert res.command.steps[1].goal[0] > 2.0
    res, _ = pipe.run(InstructRequest(text="drive to the lobby", robot="husky1", dry_run=True), perceive,
                      places_of=places_of)
    assert not res.ok and "map of places of husky1 has no lobby" in res.no_match and "kitchen" in res.no_match
    n = len(fetched)
    for text in ("stop", "go to the red cup"):
        res, _ = pipe.run(InstructRequest(text=text, robot="husky1", dry_run=True), perceive, places_of=places_of)
        assert res.ok
    assert len(fetched) == n  # no place goal: no fetch
    res, _ = pipe.run(InstructRequest(text="go to the kitchen", robot="husky1", dry_run=True), perceive,
                      places_of=lambda left: None)
    assert res.ok and res.command.place == "kitchen" and res.command.goal is None  # fall-back: the robot's map
    empty = _two_room_map()
    empty.labels = []
    assert MapPlaces.of(None) is None and MapPlaces.of(empty) is None


class _Reply:
    def __init__(self, data: bytes, key: str):
        self.ok = type("Ok", (), {"payload": type("P", (), {"to_bytes": lambda _s: data})(), "key_expr": key})()


class _FakeSession:
    """Just enough of a zenoh session for NLUService.handle: a store answering the place map."""

    def __init__(self, place_map_bytes: bytes | None):
        self.data, self.puts, self.gets = place_map_bytes, [], []

    def get(self, key, timeout=None):
        from shared.zenoh_config import ROUTER_PING_SELECTOR

        if str(key) == ROUTER_PING_SELECTOR:  # the service's router check (no cnlu-router here)
            return []
        self.gets.append(str(key))
        return [] if self.data is None else [_Reply(self.data, str(key))]

    def put(self, key, payload, **kw):
        self.puts.append((str(key), payload))


@pytest.mark.parametrize("served", [True, False])
def test_the_nlu_service_fetches_the_robots_place_map_for_a_place_goal(nlu, served):
    from nlu_server.service import NLUService, ServiceSettings
    from shared.keyspace import places_key
    from shared.messages import InstructRequest

    m = _two_room_map()
    session = _FakeSession(m.to_bytes() if served else None)
    svc = NLUService(session, ServiceSettings(), nlu)
    svc.robot_alive = lambda robot: True
    res = svc.handle(InstructRequest(text="head for the office", robot="husky1"))
    assert session.gets == [places_key("husky1")]
    sent = decode(next(p for k, p in session.puts if k.endswith("/cmd")), Command)
    assert sent == res.command and sent.place == "office"
    assert (sent.goal == pytest.approx(m.free_point("office"), abs=1e-3)) if served else sent.goal is None


def test_head_for_is_a_goal_like_head_to(nlu):
    """'head for X' (learned from the corpus, as 'head to X'): the farthest ball, not a refusal."""
    world = WorldModel(objects=[obj("b1", "ball", "red", 2, 0, "kitchen"), obj("b2", "ball", "blue", 6, 1, "office"),
                                obj("b3", "ball", "red", 4, 0, "office")], robot_pose=Pose2D(0.0, 0.0, 0.0))
    far = max(world.objects, key=lambda o: float(np.hypot(*o.center[:2]))).id
    for text in ("head for the farthest ball", "head to the farthest ball"):
        r = nlu.understand(text, world)
        assert r["command"] is not None and r["command"]["target"]["id"] == far == "b2", (text, r["no_match"])
    r = nlu.understand("head for the nearest ball in the office", world)
    assert r["command"]["target"]["id"] == "b3"
