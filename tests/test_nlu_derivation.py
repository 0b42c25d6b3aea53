"""Derivation of the scene and perception annotations from the grounding annotation."""
import itertools

import pytest

from nlu_server import symbols as sy
from nlu_server.derivation import derive, supports
from nlu_server.generator import Meaning, generate, instruction_tree, world_for
from nlu_server.tree import Phrase
from tests.nlu_worlds import kitchen_office_world

FARTHEST_CUP_KITCHEN = ("(S (VP (VB go) (PP (TO to) (NP (NP (DT the) (JJS farthest) (NN cup)) "
                        "(PP (IN in) (NP (DT the) (NN kitchen)))))))")


def annotate(tree: Phrase, target: str, props: list[str], region: str | None) -> Phrase:
    """Grounding annotation by hand for the trees used here."""
    for p in tree.postorder():
        words = [w for _, w in p.words]
        g: list[str] = []
        if p.label == "NP" and not p.children and "kitchen" not in words and "office" not in words:
            g = props
        elif p.label in ("NP", "PP") and region and any(w in ("kitchen", "office", "in") for w in words) and not (
                p.label == "PP" and "to" in words):
            g = [sy.region(region)]
        elif p.label in ("NP", "PP"):
            g = [sy.obj(target)]
        elif p.label in ("VP", "S"):
            g = [sy.navigate(target)]
        p.groundings["grounding"] = g
    return tree


def test_farthest_cup_in_kitchen_needs_kitchen_cup_detector_and_pose():
    world = kitchen_office_world()
    tree = annotate(Phrase.from_bracket(FARTHEST_CUP_KITCHEN), "c2",
                    [sy.object_type("cup"), sy.relation("farthest")], "kitchen")
    derive(tree, world)
    assert tree.groundings["scene"] == ["scene(kitchen)"]
    assert tree.groundings["perception"] == ["detector(cup)", "pose", "bbox", "denoise"]
    # the leaf "the farthest cup" needs no scene yet; "the kitchen" needs the kitchen only
    leaf, kitchen = [p for p in tree.postorder() if not p.children][:2]
    assert leaf.groundings["scene"] == [] and kitchen.groundings["scene"] == ["scene(kitchen)"]
    assert kitchen.groundings["perception"] == []


def test_colour_adds_color_classifier_and_no_region_means_all_scenes():
    world = kitchen_office_world()
    tree = annotate(Phrase.from_bracket("(S (VP (VB go) (PP (TO to) (NP (DT the) (JJS farthest) (JJ blue) (NN cup)))))"),
                    "c3", [sy.object_type("cup"), sy.color("blue"), sy.relation("farthest")], None)
    derive(tree, world)
    assert tree.groundings["scene"] == []  # blue cups anywhere: no scene constraint
    assert tree.groundings["perception"] == ["detector(cup)", "color", "pose", "bbox", "denoise"]


def test_no_superlative_no_colour_needs_detector_and_pose_only():
    world = kitchen_office_world()
    tree = annotate(Phrase.from_bracket("(S (VP (VB approach) (NP (NP (DT the) (NN keyboard)) "
                                        "(PP (IN in) (NP (DT the) (NN office))))))"), "k1",
                    [sy.object_type("keyboard")], "office")
    derive(tree, world)
    assert tree.groundings["scene"] == ["scene(office)"]
    assert tree.groundings["perception"] == ["detector(keyboard)", "pose"]


@pytest.mark.parametrize("seed", range(12))
def test_derived_sets_are_minimal_and_sufficient(seed):
    ex = generate(1, seed)[0]
    scenes, classifiers = ex.root("scene"), ex.root("perception")
    assert supports(ex.tree, ex.world, scenes, classifiers)
    for c in classifiers:  # dropping any classifier loses a symbol or a decision
        assert not supports(ex.tree, ex.world, scenes, [x for x in classifiers if x != c]), (ex.text, c)
    for s in scenes:  # dropping any label too (an empty list would mean "all scenes")
        rest = [x for x in scenes if x != s]
        if rest:
            assert not supports(ex.tree, ex.world, rest, classifiers), (ex.text, s)
    if scenes:  # a single wrong label instead of the right ones fails
        others = [sy.scene(l) for l in ("hallway", "storage") if sy.scene(l) not in scenes]
        assert not supports(ex.tree, ex.world, others[:1], classifiers)


def test_region_constraint_is_needed_when_ignoring_it_changes_the_answer():
    import random

    rng = random.Random(4)
    world, target = world_for(rng, Meaning("cup", None, "kitchen", "farthest"))
    tree = derive(instruction_tree(rng, Meaning("cup", None, "kitchen", "farthest"), target), world)
    assert tree.groundings["scene"] == ["scene(kitchen)"]
    assert tree.groundings["grounding"] == [sy.navigate(target)]
    assert world.by_id(target).scene == "kitchen"


def test_corpus_files_match_the_derivation():
    import json

    from nlu_server.examples import CORPUS_DIR, example_from_json

    with open(CORPUS_DIR / "test.jsonl") as f:
        for line in itertools.islice(f, 40):
            d = json.loads(line)
            ex = example_from_json(d)
            assert ex.root("scene") == d["derived"]["scene"]
            assert ex.root("perception") == d["derived"]["perception"]


def test_corpus_files_are_the_generators_output():
    """The committed corpus is exactly what ``python -m nlu_server.generator`` (its defaults) writes."""
    import json

    from nlu_server.examples import CORPUS_DIR, example_to_json
    from nlu_server.generator import corpus_splits

    train, test = corpus_splits()
    for name, exs in (("train", train), ("test", test)):
        lines = (CORPUS_DIR / f"{name}.jsonl").read_text().splitlines()
        assert len(lines) == len(exs)
        assert all(json.loads(l) == json.loads(json.dumps(example_to_json(e))) for l, e in zip(lines, exs))
