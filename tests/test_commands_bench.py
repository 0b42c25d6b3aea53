"""``nlu-server bench commands`` (issue 27): people's commands with an expected outcome per site."""
import pytest

from experiments.commands import COMMANDS_DIR, OUTCOMES, judge, load_commands, run_commands
from nlu_server.nlu import NLU
from shared.site import load_site, site_path
from shared.world import true_world


@pytest.fixture(scope="module")
def nlu():
    return NLU.load()


def test_the_sets_are_large_enough_and_apart():
    tune, held = load_commands("tune"), load_commands("heldout")
    assert len(tune) + len(held) >= 300 and len(held) >= 60
    assert not {d["text"] for d in tune} & {d["text"] for d in held}
    blind = {d["text"].lower() for d in load_commands("blind")}  # the blind check's set repeats none of theirs
    assert len(blind) >= 100 and not blind & {d["text"].lower() for d in tune + held}
    kinds = {d["kind"] for d in tune + held}
    assert {"navigation", "relation", "ordinal", "place", "action", "person", "motion", "multi-step",
            "politeness", "question", "statement", "typo", "stop"} <= kinds
    assert (COMMANDS_DIR / "README.md").exists()


def test_the_judge_tells_the_four_outcomes_apart():
    site = load_site(site_path("site1"))
    world = true_world(site, site.start)
    want = {"obj": {"cls": "umbrella", "color": "red", "region": "hallway"}}
    target = {"action": "navigate", "target": {"id": "s1_umbrella_29"}}
    assert judge({"command": target}, want, world) == "right ground"
    assert judge({"command": {"action": "navigate", "target": {"id": "s1_umbrella_19"}}}, want, world) == "wrong command"
    assert judge({"command": None, "code": "ambiguous", "no_match": "?"}, want, world) == "unclear refusal"
    refuse = {"refuse": "unsupported_action", "names": "bring"}
    assert judge({"command": None, "code": "unsupported_action", "no_match": "I cannot bring things"}, refuse,
                 world) == "right refusal"
    assert judge({"command": None, "code": "unsupported_action", "no_match": "I cannot"}, refuse, world) == \
        "unclear refusal"  # the action is not named
    assert judge({"command": target}, refuse, world) == "wrong command"
    # "the X" where several fit: the nearest, by the site file (not the models)
    assert judge({"command": {"action": "navigate", "target": {"id": "s1_refrigerator_03"}}},
                 {"obj": {"cls": "refrigerator"}}, world) == "right ground"


def test_the_held_out_commands_meet_the_issues_numbers(nlu):
    r = run_commands("heldout", nlu=nlu)
    n = r["numbers"]
    assert n["commands_not_asked_for"] == 0, [x for x in r["rows"] if x["outcome"] == "wrong command"]
    assert n["groundable_refused"] <= 1
    named, actions = map(int, n["refused_actions_naming_the_action"].split("/"))
    assert actions >= 10 and named >= 0.9 * actions
    same, trips = map(int, n["same_command_under_of_ap"].split("/"))
    assert trips >= 20 and same == trips  # one policy for "the X", under B and OF+AP alike
    total = r["sets"]["heldout"]["total"]
    assert sum(total[o] for o in OUTCOMES) == 2 * len(load_commands("heldout"))


def test_the_figure_draws_every_kind(tmp_path):
    from experiments.commands import plot_commands

    report = {"sites": ["site1"], "sets": {"heldout": {
        "kinds": {"action": {"right ground": 0, "right refusal": 3, "wrong command": 1, "unclear refusal": 0},
                  "motion": {"right ground": 2, "right refusal": 0, "wrong command": 0, "unclear refusal": 1}},
        "total": {"right ground": 2, "right refusal": 3, "wrong command": 1, "unclear refusal": 1}}}}
    png = plot_commands(report, tmp_path / "c.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


def test_the_open_world_set_gets_no_wrong_command_and_no_unclear_refusal(nlu):
    r = run_commands("open", nlu=nlu)
    bad = [x for x in r["rows"] if x["outcome"] in ("wrong command", "unclear refusal")]
    assert not bad, bad
    assert r["numbers"]["commands_not_asked_for"] == 0
    same, trips = map(int, run_commands("blind2", nlu=nlu)["numbers"]["same_command_under_of_ap"].split("/"))
    assert same == trips  # a plan whose object step names no place fetches every place under OF+AP


def test_the_third_blind_set_gets_no_wrong_command(nlu):
    r = run_commands("blind3", nlu=nlu)
    assert len(load_commands("blind3")) >= 100
    assert r["numbers"]["commands_not_asked_for"] == 0, [x for x in r["rows"] if x["outcome"] == "wrong command"]
    # lines where my expectation and the policy differ: "do a 180", "don't move", "I was wondering if you could …"
    # (held-out refusals), "hold on" (like "wait"), "labb" (4 letters), "okay google …", "go to john" (a WordNet place)
    assert r["sets"]["blind3"]["total"]["unclear refusal"] <= 14
