"""The H2SL XML reader on our own fixture files."""
from pathlib import Path

import pytest

from nlu_server import symbols as sy
from nlu_server.h2sl import H2SLError, read_dir, read_file, to_xml
from nlu_server.training import cross_validate

FIX = Path(__file__).parent / "fixtures" / "h2sl"


def test_handmade_file_reads_into_an_annotated_example():
    ex = read_file(FIX / "handmade_farthest_cup.xml")
    assert ex.text == "go to the farthest cup in the kitchen"
    assert ex.tree.text() == ex.text  # words put in sentence order by their order attribute
    assert ex.tree.bracket() == ("(S (VP (VB go) (PP (TO to) (NP (NP (DT the) (JJS farthest) (NN cup)) "
                                 "(PP (IN in) (NP (DT the) (NN kitchen)))))))")
    assert ex.root("grounding") == [sy.navigate("c2")]
    assert ex.root("scene") == ["scene(kitchen)"]  # derived on reading
    assert ex.root("perception") == ["detector(cup)", "pose", "bbox", "denoise"]
    assert [o.id for o in ex.world.objects] == ["c1", "c2", "c3", "b1"]


def test_directory_and_writer_round_trip(tmp_path):
    exs = read_dir(FIX)
    assert len(exs) == 41
    (tmp_path / "a.xml").write_text(to_xml(exs[3]))
    back = read_file(tmp_path / "a.xml")
    assert back.tree.bracket() == exs[3].tree.bracket()
    assert [p.groundings for p in back.tree.postorder()] == [p.groundings for p in exs[3].tree.postorder()]


def test_bad_files_give_errors_naming_the_file(tmp_path):
    with pytest.raises(H2SLError, match="unknown_object.xml.*not in the world"):
        read_file(FIX / "bad" / "unknown_object.xml")
    (tmp_path / "broken.xml").write_text("<root><world>")
    with pytest.raises(H2SLError, match="broken.xml: not readable XML"):
        read_file(tmp_path / "broken.xml")
    (tmp_path / "empty").mkdir()
    with pytest.raises(H2SLError, match="no \\*.xml"):
        read_dir(tmp_path / "empty")


def test_cross_validation_on_the_fixture_corpus():
    r = cross_validate(read_dir(FIX), k=3, max_iter=150)
    assert r["k"] == 3 and r["examples"] == 41 and len(r["folds"]) == 3
    # ~27 training examples a fold (two classes, two regions, two colours): it must generalise
    assert r["root"] >= 0.6
