"""Site files: both shipped sites validate and meet the design's structure; broken files give
a clear error naming the problem."""
import copy
import json
from collections import Counter

import pytest

from corpus.site_stats import INSTRUCTIONS, check_site, parse_instruction
from shared.site import SITES_DIR, SiteError, load_site, site_path
from shared.vocabulary import OBJECT_CLASSES, SCENE_LABELS

SITES = ["site1", "site2"]


@pytest.fixture(scope="module")
def sites():
    return {n: load_site(site_path(n)) for n in SITES}


@pytest.fixture(scope="module")
def raw():
    return json.loads((SITES_DIR / "site1.json").read_text())


def test_both_sites_validate(sites):
    for name, s in sites.items():
        assert s.name == name
        assert 36 <= len(s.objects) <= 40
        assert all(o.cls in OBJECT_CLASSES for o in s.objects)
        assert any(w.doors for w in s.walls), f"{name} has no doors"


def test_eight_scene_labels_over_the_two_sites(sites):
    labels = set(sites["site1"].labels) | set(sites["site2"].labels)
    assert len(labels) == 8 and labels <= set(SCENE_LABELS)
    assert "parking_lot" not in sites["site1"].labels  # site 1 is indoor
    assert {"parking_lot", "office", "laboratory"} <= set(sites["site2"].labels)
    assert {"hallway", "kitchen"} <= set(sites["site1"].labels)


def test_several_instances_per_navigation_class(sites):
    for name, s in sites.items():
        by_cls = Counter(o.cls for o in s.objects)
        for cls in ("cup", "ball", "chair"):
            assert by_cls[cls] >= 2, f"{name}: one {cls} only"
        for cls, n in by_cls.items():
            if n >= 2 and cls in ("cup", "ball", "suitcase", "chair", "cone"):
                objs = [o for o in s.objects if o.cls == cls]
                assert len({s.object_scene(o) for o in objs}) >= 2 or len({o.color for o in objs}) >= 2


def test_paper_instructions_pick_one_object_and_scene_matters(sites):
    entries = json.loads(INSTRUCTIONS.read_text())
    for name, s in sites.items():
        assert len(entries[name]) == 6
        for text, with_scene, without, ok in check_site(s, entries[name]):
            assert len(with_scene) == 1, f"{name}: {text!r} picks {with_scene}"
            assert without != with_scene, f"{name}: {text!r} picks the same without the scene"
            assert ok
            q = parse_instruction(next(e for e in entries[name] if e["text"] == text))
            assert s.object_scene(s.object(with_scene[0])) in q.scenes


def test_route_visits_every_region_and_starts_in_one(sites):
    from simulator.driver import route_trajectory

    for name, s in sites.items():
        poses = route_trajectory(s, 2.0)
        visited = {s.region_at((p.x, p.y)).name for p in poses if s.region_at((p.x, p.y)) is not None}
        assert visited == {r.name for r in s.regions}, f"{name}: route misses {set(r.name for r in s.regions) - visited}"
        assert s.region_at(s.start_pose[:2]) is not None
        assert (poses[0].x, poses[0].y, poses[0].yaw) == tuple(s.start_pose)


def _broken(tmp_path, raw, mutate) -> str:
    d = copy.deepcopy(raw)
    mutate(d)
    p = tmp_path / "broken.json"
    p.write_text(json.dumps(d))
    with pytest.raises(SiteError) as e:
        load_site(p)
    return str(e.value)


def test_unknown_class_is_named(tmp_path, raw):
    msg = _broken(tmp_path, raw, lambda d: d["objects"][3].update(cls="teapot"))
    assert "objects.3.cls" in msg and "teapot" in msg and "cup" in msg


def test_unknown_scene_label_is_named(tmp_path, raw):
    msg = _broken(tmp_path, raw, lambda d: d["regions"][0].update(label="bathroom"))
    assert "regions.0.label" in msg and "bathroom" in msg


def test_unknown_colour_and_bad_size_are_named(tmp_path, raw):
    def mutate(d):
        d["objects"][0]["color"] = "mauve"
        d["objects"][1]["size"] = [0.1, -0.2, 0.3]
    msg = _broken(tmp_path, raw, mutate)
    assert "objects.0.color" in msg and "mauve" in msg
    assert "objects.1.size" in msg and "positive" in msg


def test_missing_field_is_named(tmp_path, raw):
    msg = _broken(tmp_path, raw, lambda d: d.pop("route"))
    assert "route" in msg and "Field required" in msg
    msg = _broken(tmp_path, raw, lambda d: d["objects"][2].pop("pose"))
    assert "objects.2.pose" in msg


def test_misspelt_field_is_named(tmp_path, raw):
    msg = _broken(tmp_path, raw, lambda d: d["objects"][0].update(colour="red"))
    assert "objects.0.colour" in msg


def test_duplicate_id_is_named(tmp_path, raw):
    def mutate(d):
        d["objects"][1]["id"] = d["objects"][0]["id"]
    msg = _broken(tmp_path, raw, mutate)
    assert "duplicate object ids" in msg and raw["objects"][0]["id"] in msg


def test_object_outside_every_region_is_named(tmp_path, raw):
    def mutate(d):
        d["objects"][4]["pose"] = [-50.0, -50.0, 0.0]
    msg = _broken(tmp_path, raw, mutate)
    assert raw["objects"][4]["id"] in msg and "lies in no region" in msg


def test_door_off_its_wall_and_waypoint_outside_are_named(tmp_path, raw):
    wall = next(i for i, w in enumerate(raw["walls"]) if w.get("doors"))
    msg = _broken(tmp_path, raw, lambda d: d["walls"][wall].update(doors=[[1.0, 500.0]]))
    assert f"walls.{wall}" in msg and "door [1.0, 500.0] does not lie on wall" in msg
    msg = _broken(tmp_path, raw, lambda d: d["route"]["waypoints"].append([999.0, 999.0]))
    assert "route waypoint" in msg and "lies in no region" in msg


def test_not_json_and_missing_file(tmp_path):
    p = tmp_path / "bad.json"
    p.write_text('{"name": "x",\n  "walls": [,]}')
    with pytest.raises(SiteError, match=r"not valid JSON.*line 2"):
        load_site(p)
    with pytest.raises(SiteError, match="not found"):
        load_site(tmp_path / "nope.json")


def test_cli_validate_reports_the_problem(tmp_path, raw):
    from typer.testing import CliRunner

    from corpus.site_stats import app

    d = copy.deepcopy(raw)
    d["objects"][0]["cls"] = "teapot"
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(d))
    r = CliRunner().invoke(app, ["validate", str(SITES_DIR / "site1.json"), str(bad)])
    assert r.exit_code == 1
    assert "ok" in r.output and "teapot" in r.output
    r = CliRunner().invoke(app, ["validate", str(SITES_DIR / "site2.json")])
    assert r.exit_code == 0, r.output
