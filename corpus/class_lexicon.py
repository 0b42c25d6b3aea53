"""Build the NLU's class lexicon (``nlu_server/class_lexicon.json``) from WordNet, at build time.

Every class a detector can report (:data:`shared.vocabulary.KNOWN_CLASSES`) gets the everyday
names people use for it, with their plurals. The names are not guessed per class: each class
is tied below to the WordNet 3.0 senses that mean it (reviewed against their glosses), and its
names are those senses' lemmas. The review is written down next to each class:

* ``senses``: the synsets whose lemmas name the class (``sofa.n.01``: sofa, couch, lounge);
* ``broader``: a hypernym whose words people use for the class itself (a dining table is
  "the table", a cell phone "the phone");
* ``drop``: lemmas left out, each with why (slang, a different thing, a word another class or
  a colour or a place owns);
* ``also``: names WordNet lacks, only from two sources: COCO's own class name (``coco``) and the
  words the project's corpus already uses for its 16 classes (``corpus``).

Plurals come from ``inflect``. A name that would point at two classes, or that is a colour, a
place or a meaning-changing word of the NLU, stops the build until the review says which class
keeps it (``drop`` on the other side). The table is committed; the NLU reads only the table, so
nothing is downloaded or looked up at run time.

    python -m corpus.class_lexicon          # needs Debian's wordnet-base and inflect (the dev extra)
    python -m corpus.class_lexicon --check  # rebuild in memory and compare with the committed table
"""
from __future__ import annotations

import json
import shutil
import tempfile
import warnings
from pathlib import Path

from nlu_server.class_lexicon import LEXICON_PATH
from nlu_server.generator import PLACES
from nlu_server.nlu import MEANING_WORDS, STOP_WORDS
from shared.vocabulary import COLORS, KNOWN_CLASSES

WORDNET_DIR = Path("/usr/share/wordnet")  # Debian's wordnet-base: Princeton WordNet 3.0
MAN_LEXNAMES = Path("/usr/share/man/man5/lexnames.5WN.gz")

SLANG = "slang or jocular"
OTHER_THING = "mostly names something else"
LATIN = "a scientific name"
# class: senses, broader senses, dropped lemmas {lemma: why}, names WordNet lacks {name: source}
REVIEW: dict[str, dict] = {
    "cup": {"senses": ["cup.n.01", "mug.n.04"], "also": {"coffee mug": "corpus"}},
    "ball": {"senses": ["ball.n.01"], "also": {"sports ball": "coco"}},
    "umbrella": {"senses": ["umbrella.n.01"]},
    "suitcase": {"senses": ["bag.n.06"], "drop": {"bag": "the handbag's and the backpack's word too",
                                                  "grip": OTHER_THING}},
    "keyboard": {"senses": ["keyboard.n.01"]},
    "chair": {"senses": ["chair.n.01"]},
    "cone": {"senses": ["cone.n.01"], "also": {"traffic cone": "corpus"}},
    "microwave": {"senses": ["microwave.n.02"]},
    "refrigerator": {"senses": ["refrigerator.n.01", "electric_refrigerator.n.01"]},
    "sink": {"senses": ["sink.n.01"]},
    "laptop": {"senses": ["laptop.n.01"]},
    "monitor": {"senses": ["monitor.n.04", "television_receiver.n.01", "screen.n.03"],
                "drop": {"monitoring_device": "any monitoring equipment", "idiot_box": SLANG, "boob_tube": SLANG,
                         "goggle_box": SLANG, "CRT_screen": "a display technology, not what people call it"},
                "also": {"computer monitor": "corpus"}},
    "car": {"senses": ["car.n.01"], "drop": {"machine": OTHER_THING}, "also": {"vehicle": "corpus"}},
    "bench": {"senses": ["bench.n.01"]},
    "potted_plant": {"senses": ["pot_plant.n.01", "houseplant.n.01"], "broader": ["plant.n.02"],
                     "drop": {"flora": OTHER_THING, "plant_life": OTHER_THING},
                     "also": {"potted plant": "coco"}},
    "fire_extinguisher": {"senses": ["fire_extinguisher.n.01"], "drop": {"asphyxiator": "rare"}},
    "person": {"senses": ["person.n.01"], "drop": {"someone": "a pronoun", "somebody": "a pronoun",
                                                   "individual": "mostly an adjective",
                                                   "mortal": OTHER_THING, "soul": OTHER_THING}},
    "bicycle": {"senses": ["bicycle.n.01"], "drop": {"wheel": OTHER_THING, "cycle": OTHER_THING}},
    "motorcycle": {"senses": ["motorcycle.n.01"], "drop": {"bike": "the bicycle's everyday name"}},
    "airplane": {"senses": ["airplane.n.01"]},
    "bus": {"senses": ["bus.n.01"], "drop": {"coach": "also a person", "charabanc": "rare", "jitney": "rare",
                                             "passenger_vehicle": "any passenger vehicle",
                                             "double-decker": "one kind of bus"}},
    "train": {"senses": ["train.n.01"]},
    "truck": {"senses": ["truck.n.01"]},
    "boat": {"senses": ["boat.n.01"]},
    "traffic_light": {"senses": ["traffic_light.n.01"]},
    "fire_hydrant": {"senses": ["fireplug.n.01", "hydrant.n.02"], "drop": {"plug": OTHER_THING}},
    "stop_sign": {"senses": [], "also": {"stop sign": "coco"}},
    "parking_meter": {"senses": ["parking_meter.n.01"]},
    "bird": {"senses": ["bird.n.01"]},
    "cat": {"senses": ["cat.n.01"], "drop": {"true_cat": "a zoologist's term"}},
    "dog": {"senses": ["dog.n.01"], "drop": {"Canis_familiaris": LATIN}},
    "horse": {"senses": ["horse.n.01"], "drop": {"Equus_caballus": LATIN}},
    "sheep": {"senses": ["sheep.n.01"]},
    "cow": {"senses": ["cow.n.01"], "drop": {"moo-cow": "baby talk"}},
    "elephant": {"senses": ["elephant.n.01"]},
    "bear": {"senses": ["bear.n.01"]},
    "zebra": {"senses": ["zebra.n.01"]},
    "giraffe": {"senses": ["giraffe.n.01"], "drop": {"camelopard": "archaic", "Giraffa_camelopardalis": LATIN}},
    "backpack": {"senses": ["backpack.n.01"]},
    "handbag": {"senses": ["bag.n.04"], "drop": {"bag": "the suitcase's and the backpack's word too"}},
    "tie": {"senses": ["necktie.n.01"]},
    "frisbee": {"senses": ["frisbee.n.01"]},
    "skis": {"senses": ["ski.n.01"]},
    "snowboard": {"senses": ["snowboard.n.01"]},
    "kite": {"senses": ["kite.n.03"]},
    "baseball_bat": {"senses": ["baseball_bat.n.01"], "drop": {"lumber": OTHER_THING}},
    "baseball_glove": {"senses": ["baseball_glove.n.01"]},
    "skateboard": {"senses": ["skateboard.n.01"]},
    "surfboard": {"senses": ["surfboard.n.01"]},
    "tennis_racket": {"senses": ["tennis_racket.n.01"]},
    "bottle": {"senses": ["bottle.n.01"]},
    "wine_glass": {"senses": [], "broader": ["glass.n.02"], "also": {"wine glass": "coco"}},
    "fork": {"senses": ["fork.n.01"]},
    "knife": {"senses": ["knife.n.01"]},
    "spoon": {"senses": ["spoon.n.01"]},
    "bowl": {"senses": ["bowl.n.01"]},
    "banana": {"senses": ["banana.n.02"]},
    "apple": {"senses": ["apple.n.01"]},
    "sandwich": {"senses": ["sandwich.n.01"]},
    # the fruit: "orange" alone is the colour ("the orange cone"); the plural names the fruit
    "orange": {"senses": ["orange.n.01"], "drop": {"orange": "the colour word"}},
    "broccoli": {"senses": ["broccoli.n.02"]},
    "carrot": {"senses": ["carrot.n.03"]},
    "hot_dog": {"senses": ["hotdog.n.02"], "drop": {"red_hot": "regional"}},
    "pizza": {"senses": ["pizza.n.01"]},
    "donut": {"senses": ["doughnut.n.02"], "drop": {"sinker": OTHER_THING}},
    "cake": {"senses": ["cake.n.03"]},
    "couch": {"senses": ["sofa.n.01"], "drop": {"lounge": "also a room"}},
    "bed": {"senses": ["bed.n.01"]},
    "dining_table": {"senses": ["dining_table.n.01"], "broader": ["table.n.02"], "drop": {"board": OTHER_THING}},
    "toilet": {"senses": ["toilet.n.02"], "drop": {"can": OTHER_THING, "crapper": SLANG, "pot": OTHER_THING,
                                                   "potty": "a child's toilet", "stool": "a seat too",
                                                   "throne": SLANG}},
    "mouse": {"senses": ["mouse.n.04"]},
    "remote": {"senses": ["remote_control.n.01"]},
    "cell_phone": {"senses": ["cellular_telephone.n.01"], "broader": ["telephone.n.01"],
                   "drop": {"cell": OTHER_THING, "telephone_set": "a landline set"}, "also": {"cell phone": "coco"}},
    "oven": {"senses": ["oven.n.01"]},
    "toaster": {"senses": ["toaster.n.02"]},
    "book": {"senses": ["book.n.02"], "drop": {"volume": "also loudness"}},
    "clock": {"senses": ["clock.n.01"]},
    "vase": {"senses": ["vase.n.01"]},
    "scissors": {"senses": ["scissors.n.01"], "drop": {"pair_of_scissors": "'pair' is a count word"}},
    "teddy_bear": {"senses": ["teddy.n.01"]},
    "hair_drier": {"senses": ["hand_blower.n.01"]},
    "toothbrush": {"senses": ["toothbrush.n.01"]},
}


class LexiconConflict(ValueError):
    """A name the review has not settled: it points at two classes, or a colour/place/meaning word owns it."""


def open_wordnet():
    """NLTK's WordNet reader over Debian's wordnet-base (copied to a scratch folder with the
    ``lexnames`` file the package keeps only in its man page, as NLTK needs it)."""
    import gzip

    import nltk
    from nltk.corpus.reader.wordnet import WordNetCorpusReader

    if not (WORDNET_DIR / "data.noun").exists():
        raise FileNotFoundError(f"no WordNet in {WORDNET_DIR}: apt-get install wordnet-base")

    class Reader(WordNetCorpusReader):
        def map_wn(self, version="wordnet"):  # no mapping to another WordNet (it would look for NLTK's data)
            return None

    root = Path(tempfile.mkdtemp(prefix="cnlu-wordnet-"))
    for f in WORDNET_DIR.iterdir():
        if f.is_file():
            shutil.copyfile(f, root / f.name)
    rows = []
    with gzip.open(MAN_LEXNAMES, "rt") as fh:
        man = fh.read()
    for line in man.splitlines():
        parts = line.split("\t")
        if len(parts) >= 2 and parts[0].isdigit() and len(parts[0]) == 2:
            name = parts[1].strip()
            pos = {"adj": 3, "adv": 4, "noun": 1, "verb": 2}[name.split(".")[0]]
            rows.append(f"{parts[0]}\t{name}\t{pos}")
    (root / "lexnames").write_text("\n".join(rows) + "\n")
    nltk.data.path.append(str(root))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "multilingual functions not available": not used
        return Reader(str(root), None), root


# place words: a noun whose first (most frequent) WordNet sense is a kind of room, building, passage,
# part of a structure, facility or tract of land ('bedroom', 'garage', 'corridor', 'patio', 'gym', 'garden')
PLACE_ROOTS = ("room.n.01", "building.n.01", "outbuilding.n.01", "passageway.n.01", "area.n.05", "facility.n.01",
               "geographical_area.n.01", "floor.n.02")
PLACES_ALSO = {"home": "where a robot is kept: WordNet's first sense is a residence, not a room",
               "porch": "a structure's part WordNet files under structure only",
               "balcony": "a structure's part WordNet files under structure only",
               "stairs": "a way WordNet files under stairway", "staircase": "a way WordNet files under stairway",
               "elevator": "a place to go to, though WordNet's first sense is the device",
               "entrance": "a way WordNet files under access", "exit": "a way WordNet files under access"}


def place_words(wn, reserved: set[str]) -> list[str]:
    """Names of places a site may lack: the robot answers 'no bedroom here', not 'unknown word'."""
    roots = {wn.synset(r) for r in PLACE_ROOTS}
    out = set(PLACES_ALSO)
    for ss in wn.all_synsets("n"):
        for lem in ss.lemmas():
            first = wn.synsets(lem.name(), "n")
            if first and first[0] == ss and (set(ss.closure(lambda x: x.hypernyms())) | {ss}) & roots:
                out.add(_name(lem.name()))
    return sorted(n for n in out if n not in reserved and n.replace(" ", "").isalpha())


def _name(lemma: str) -> str:
    return lemma.replace("_", " ").replace("-", " ").lower()


def build(wn=None) -> dict:
    """The lexicon table: per class its names and plurals, each with where it came from."""
    import inflect

    plural = inflect.engine().plural_noun
    own = None
    if wn is None:
        wn, own = open_wordnet()
    try:
        classes: dict[str, dict] = {}
        for cls in KNOWN_CLASSES:
            r = REVIEW[cls]
            drop = r.get("drop", {})
            names: dict[str, str] = {}
            for kind in ("senses", "broader"):
                for sense in r.get(kind, []):
                    ss = wn.synset(sense)
                    lemmas = [l.name() for l in ss.lemmas()]
                    for lem in lemmas:
                        if lem not in drop and _name(lem) not in names:
                            names[_name(lem)] = f"wordnet:{sense}"
            for n, src in r.get("also", {}).items():
                names.setdefault(n, src)
            forms = []
            for n, src in names.items():
                pl = n if cls in ("skis", "scissors") and n == cls else plural(n)
                forms.append({"name": n, "plural": pl, "source": src})
            if cls in drop:  # a dropped singular keeps its plural ("oranges")
                forms.append({"name": None, "plural": plural(cls), "source": f"wordnet:{r['senses'][0]}"})
            classes[cls] = {"forms": forms, "dropped": drop}
        _check(classes)
        names = {tuple(f[k].split()) for e in classes.values() for f in e["forms"] for k in ("name", "plural") if f[k]}
        places = sorted({" ".join(w) for v in PLACES.values() for w in v
                         if any(tuple(w[i:j]) in names for i in range(len(w)) for j in range(i + 1, len(w) + 1))})
        reserved = names_of(classes) | set(COLORS) | set(MEANING_WORDS) | {
            " ".join(w) for v in PLACES.values() for w in v}
        return {"source": "Princeton WordNet 3.0 (Debian wordnet-base), reviewed in corpus/class_lexicon.py; "
                          "plurals by inflect", "classes": classes, "places": places,
                "place_words": place_words(wn, reserved)}
    finally:
        if own is not None:
            shutil.rmtree(own, ignore_errors=True)


def names_of(classes: dict[str, dict]) -> set[str]:
    return {f[k] for e in classes.values() for f in e["forms"] for k in ("name", "plural") if f[k]}


def _check(classes: dict[str, dict]) -> None:
    owner: dict[str, str] = {}
    reserved = set(COLORS) | set(MEANING_WORDS) | set(STOP_WORDS) | {" ".join(w) for v in PLACES.values() for w in v}
    problems = []
    for cls, e in classes.items():
        for f in e["forms"]:
            for n in filter(None, (f["name"], f["plural"])):
                if n in owner and owner[n] != cls:
                    problems.append(f"{n!r} names both {owner[n]} and {cls}")
                owner[n] = cls
                if n in reserved:
                    problems.append(f"{n!r} ({cls}) is a colour, place or meaning-changing word")
                inside = [w for w in n.split() if w in MEANING_WORDS]
                if inside:
                    problems.append(f"{n!r} ({cls}) holds the meaning-changing word(s) {', '.join(inside)}")
    if problems:
        raise LexiconConflict("; ".join(problems) + " — settle it in REVIEW ('drop' on one side)")


def main(check: bool = False, out: Path = LEXICON_PATH) -> None:
    table = build()
    text = json.dumps(table, indent=1, sort_keys=False) + "\n"
    if check:
        same = Path(out).read_text() == text
        print("the committed class lexicon is what the generator builds" if same else
              f"{out} differs from what the generator builds: run python -m corpus.class_lexicon")
        raise SystemExit(0 if same else 1)
    Path(out).write_text(text)
    n = sum(len(e["forms"]) for e in table["classes"].values())
    print(f"wrote {n} names of {len(table['classes'])} classes to {out}")


if __name__ == "__main__":
    import typer

    typer.run(main)
