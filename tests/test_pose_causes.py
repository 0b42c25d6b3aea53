"""Why an answer from a pose is wrong (experiments.pose_causes): each cause on a world made from
site 1's true objects, grounded by the real NLU models from a pose along the route."""
from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from experiments.pose_causes import cause_counts, meaning_of, meaning_pick, miss_cause
from experiments.tables import PAPER, RELATIONS, route_poses, table_instructions, true_targets
from nlu_server.nlu import NLU
from shared.geometry import Pose2D
from shared.world import WorldModel

POSE = Pose2D(10.5, 5.4, -np.pi / 2)  # site 1's second route pose: the farthest kitchen cup s1_cup_07 leads s1_cup_18 by 0.35 m
FARTHEST_CUP = "go to the farthest cup in the kitchen"


@pytest.fixture(scope="module")
def nlu():
    return NLU.load()


@pytest.fixture(scope="module")
def truth(nlu):
    return true_targets("site1", pose=POSE, nlu=nlu)[1]


def _b_world(truth, drop=(), relabel=None, move=None, extra=(), recolor=None):
    """A stand-in for B's world model: the true objects under their own (B-style) ids."""
    objs = []
    for t in truth:
        if t.id in drop:
            continue
        o = replace(t, id="b_" + t.id, center=np.array(t.center, float))
        if relabel and t.id in relabel:
            o.scene = relabel[t.id]
        if recolor and t.id in recolor:
            o.color = recolor[t.id]
        if move and t.id in move:
            o.center = o.center + np.array([*move[t.id], 0.0])
        objs.append(o)
    return WorldModel(objects=objs + list(extra), robot_pose=POSE)


def _row(text):
    return next(r for r in json.loads(PAPER.read_text())["site1"] if r["text"] == text)


def test_meanings_of_the_table_rows():
    assert meaning_of(_row(FARTHEST_CUP)) == {"cls": "cup", "color": None, "region": "kitchen",
                                              "relation": "farthest", "landmark": None}
    assert meaning_of(_row("go to the farthest blue cup in the kitchen"))["color"] == "blue"
    rel = json.loads(RELATIONS.read_text())["site2"][0]
    m = meaning_of(dict(rel, relation=True))
    assert m["cls"] == "cone" and m["landmark"] == "car" and m["relation"] is None and m["region"] == "parking_lot"


def test_the_meaning_picks_what_the_grounding_model_picks_in_the_true_world(nlu, truth):
    want = true_targets("site1", pose=POSE, nlu=nlu)[0]
    for ins in json.loads(PAPER.read_text())["site1"]:
        got, _ = meaning_pick(truth, meaning_of(ins), (POSE.x, POSE.y))
        assert got == want[ins["text"]], ins["text"]
    got, margin = meaning_pick(truth, meaning_of(_row(FARTHEST_CUP)), (POSE.x, POSE.y))
    assert got == "s1_cup_07" and margin == pytest.approx(0.35, abs=0.02)
    # a relation's landmark: the candidate nearest to it; two landmarks are ambiguous
    m = {"cls": "chair", "color": None, "region": "kitchen", "relation": None, "landmark": "suitcase"}
    assert meaning_pick(truth, m, (0.0, 0.0))[0] == "ambiguous"
    one = [t for t in truth if t.id != "s1_suitcase_15" and t.id != "s1_suitcase_20"]
    assert meaning_pick(one, m, (0.0, 0.0))[0] == "s1_chair_12"  # the chair nearest to s1_suitcase_14 (10.0, -2.2)


def test_each_cause(nlu, truth):
    ids = {t.id for t in truth}
    m = meaning_of(_row(FARTHEST_CUP))

    def cause(world, pick=None, want="s1_cup_07", nlu=nlu, meaning=m, text=FARTHEST_CUP):
        return miss_cause(nlu, text, meaning, world, pick, truth, ids, want, POSE)

    c = cause(_b_world(truth, drop={"s1_cup_07"}), "b_s1_cup_18")
    assert c["cause"] == "missing" and c["object"] == "s1_cup_07" and c["b_target"] == "s1_cup_18"
    assert c["margin_m"] == pytest.approx(0.35, abs=0.02)
    c = cause(_b_world(truth, relabel={"s1_cup_07": "storage"}), "b_s1_cup_18")
    assert c["cause"] == "scene" and "labelled storage" in c["detail"]
    # a conference-room cup labelled kitchen, picked instead
    c = cause(_b_world(truth, relabel={"s1_cup_27": "kitchen"}), "b_s1_cup_27")
    assert c["cause"] == "scene" and c["object"] == "s1_cup_27"
    # placed 0.45 m nearer the robot: s1_cup_18 becomes the farthest
    moved = _b_world(truth, move={"s1_cup_07": (0.0, 0.45)})
    assert nlu.understand(FARTHEST_CUP, moved)["command"]["target"]["id"] == "b_s1_cup_18"
    assert cause(moved, "b_s1_cup_18")["cause"] == "position"
    blue = meaning_of(_row("go to the farthest blue cup in the kitchen"))
    c = cause(_b_world(truth, recolor={"s1_cup_08": "red"}), None, want="s1_cup_08", meaning=blue,
              text="go to the farthest blue cup in the kitchen")
    assert c["cause"] == "color" and "has colour red" in c["detail"]
    ghost = replace(next(t for t in truth if t.id == "s1_cup_07"), id="cup_99", center=np.array([10.0, -12.0, 0.8]))
    c = cause(_b_world(truth, extra=[ghost]), "cup_99")
    assert c["cause"] == "false_positive" and c["b_target"] is None
    # the bench's own truth disagrees with the meaning: a judging error, whatever B did
    assert cause(_b_world(truth), "b_s1_cup_18", want="s1_cup_18")["cause"] == "judging"
    assert cause(_b_world(truth), "b_s1_cup_27", want=None,
                 meaning=dict(m, color="purple"))["cause"] == "no_target"

    class Wrong:  # a grounding model that always picks the red kitchen cup s1_cup_18
        @staticmethod
        def understand(text, world):
            return {"command": {"target": {"id": "b_s1_cup_18"}}}

    c = cause(_b_world(truth), "b_s1_cup_18", nlu=Wrong())
    assert c["cause"] == "grounding" and "s1_cup_18" in c["detail"]
    # a relation row whose landmark B lacks
    rel = {"cls": "chair", "color": None, "region": "kitchen", "relation": None, "landmark": "potted_plant"}
    plant = next(t.id for t in truth if t.cls == "potted_plant")
    c = cause(_b_world(truth, drop={plant}), None, meaning=rel, want=meaning_pick(truth, rel, (0, 0))[0],
              text="go to the chair in the kitchen closest to the potted plant")
    assert c["cause"] == "missing" and c["object"] == plant and "landmark" in c["detail"]


def test_cause_counts():
    rows = [{"miss": {"cause": "missing", "object": "a"}}, {"miss": {"cause": "missing", "object": "a"}},
            {"miss": {"cause": "scene", "object": "b"}}, {"miss": None}, {}]
    c = cause_counts(rows)
    assert list(c) == ["missing", "scene"] and c["missing"] == {"n": 2, "objects": {"a": 2}}


@pytest.mark.parametrize("site", ["site1", "site2"])
def test_the_benchs_true_targets_are_what_the_meanings_pick_from_every_route_pose(nlu, site):
    """The judge of ``bench tables --poses 10``: from each of the ten poses, the grounding model's
    pick in the true world (paper and relation rows) is the object the instruction's meaning picks
    from the site file alone, with the same planar distance to the pose."""
    rows = table_instructions(site)
    for pose in route_poses(site, 10):
        want, objs = true_targets(site, pose=pose, nlu=nlu, relations=True)
        for ins in rows:
            assert meaning_pick(objs, meaning_of(ins), (pose.x, pose.y))[0] == want[ins["text"]], (pose, ins["text"])
