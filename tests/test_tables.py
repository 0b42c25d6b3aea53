"""The tables' expected targets: in the site's true world, and among the objects a drive observed; from the
start pose and from poses along the route."""
from __future__ import annotations

import json

import numpy as np

from experiments.pose_causes import CAUSES
from experiments.tables import (
    OF_AP,
    PAPER,
    B,
    print_tables,
    record_site,
    route_poses,
    run_tables,
    table_instructions,
    true_targets,
)
from nlu_server.nlu import NLU
from shared.site import load_site, site_path


def test_expected_targets_among_observed_objects_follow_what_was_seen():
    full, objects = true_targets("site2")
    ids = {o.id for o in objects}
    same, _ = true_targets("site2", only=ids)
    assert same == full  # every object observable: the same answers
    nothing, _ = true_targets("site2", only=set())
    assert set(nothing.values()) == {None}  # nothing observed: nothing to ground to
    # the farthest orange cone in the parking lot, when the farthest was never seen: the next one
    ins = "navigate to the farthest orange cone in the parking lot"
    far = full[ins]
    cones = {o.id for o in objects if o.cls == "cone" and o.color == "orange"}
    rest, _ = true_targets("site2", only=ids - {far})
    assert rest[ins] in cones - {far}


def test_the_instructions_are_judged_from_poses_along_the_route(capsys):
    """``bench tables --poses 3 --poses-only`` on site1 with the oracle detector: B and OF+AP
    through the service from three poses spread along the route, judged against the true target
    from each pose; from the start pose the true targets are the start-pose tables' own."""
    report = run_tables(["site1"], detector="oracle", camera_every=40, repeats=1, poses=3, poses_only=True)
    assert report["rows"] == []  # --poses-only: no start-pose tables
    rows = report["poses"]
    texts = [ins["text"] for ins in table_instructions("site1")]  # the paper's six, then the relation rows
    assert len(texts) > len(json.loads(PAPER.read_text())["site1"])
    assert len(rows) == 3 * len(texts)
    assert [(r["pose_index"], r["instruction"]) for r in rows] == [(i, t) for i in range(3) for t in texts]
    for r in rows:
        assert set(r["target"]) == set(r["command"]) == set(r["correct"]) == set(r["correct_observable"]) == {B, OF_AP}
        assert r["correct"][B] == (r["target"][B] == r["true_target"])
        assert r["correct_observable"][OF_AP] == (r["target"][OF_AP] == r["true_target_observable"])
        assert isinstance(r["same_as_b"], bool)
        assert r["relation"] == (r["instruction"] not in {i["text"] for i in json.loads(PAPER.read_text())["site1"]})
        assert ("miss" in r) == (not r["correct_observable"][B])  # every miss of B carries its cause
        assert "miss" not in r or r["miss"]["cause"] in CAUSES
    by_pose = {i: {r["instruction"]: r for r in rows if r["pose_index"] == i} for i in range(3)}
    # the first pose is the start pose (the map origin); the others lie far along the route
    start = load_site(site_path("site1")).start
    assert by_pose[0][texts[0]]["pose"] == [0.0, 0.0, 0.0]
    assert np.allclose(by_pose[0][texts[0]]["pose_site"], start.as_tuple(), atol=1e-3)
    assert np.hypot(*by_pose[2][texts[0]]["pose"][:2]) > 10.0
    # from the start pose: the start-pose tables' true targets, in the true world and among the observable objects
    _, _, seen = record_site("site1", 40)
    nlu = NLU.load()
    assert {t: r["true_target"] for t, r in by_pose[0].items()} == true_targets("site1", nlu=nlu, relations=True)[0]
    assert ({t: r["true_target_observable"] for t, r in by_pose[0].items()}
            == true_targets("site1", only=seen, nlu=nlu, relations=True)[0])
    # the true target follows the pose ("the nearest X" from far apart), and so does the service's grounding
    assert any(by_pose[0][t]["true_target"] != by_pose[2][t]["true_target"] for t in texts)
    assert any(by_pose[0][t]["target"][B] != by_pose[2][t]["target"][B] for t in texts)
    # the summary's totals
    s = report["poses_summary"]
    site = s["sites"]["site1"]
    assert site["poses"] == 3 and site["all"]["n"] == len(rows) == s["all"]["n"]
    assert site["all"]["ofap_same_as_b"] == sum(r["same_as_b"] for r in rows)
    assert site["all"]["b_right_observable"] == sum(r["correct_observable"][B] for r in rows)
    assert site["all"]["ofap_right_pct"] == round(100.0 * sum(r["correct"][OF_AP] for r in rows) / len(rows), 1)
    assert site["paper"]["n"] == 3 * len(json.loads(PAPER.read_text())["site1"]) == s["paper"]["n"]
    assert sum(v["n"] for v in site["all"]["b_miss_causes"].values()) == len(rows) - site["all"]["b_right_observable"]
    assert set(site["instructions"]) == set(texts) and all(v["n"] == 3 for v in site["instructions"].values())
    assert "result cache" in report["machine"]["sites"]["site1"]["poses"]["perception"]
    print_tables(report)
    out = capsys.readouterr().out
    assert "judged from 3 poses" in out and "OF+AP same as B" in out and "perception runtime" not in out
    assert "misses by cause" in out and "(relation)" in out


def test_route_poses_spread_evenly_from_the_start():
    assert route_poses("site2", 0) == []
    one = route_poses("site2", 1)
    assert len(one) == 1 and np.allclose(one[0].as_tuple(), (0.0, 0.0, 0.0), atol=1e-9)
    five = route_poses("site2", 5)
    assert np.allclose(five[0].as_tuple(), (0.0, 0.0, 0.0), atol=1e-9)
    site = load_site(site_path("site2"))  # the last one: the route's end, back in the site frame
    assert np.allclose(site.start.compose(five[-1]).as_tuple()[:2], site.route.waypoints[-1], atol=1e-6)
