"""Annotated examples and their JSONL file format (``corpus/instructions/*.jsonl``).

One example per line::

    {"id": "g0042", "text": "go to the farthest cup in the kitchen",
     "bracket": "(S (VP (VB go) (PP (TO to) (NP ...))))",
     "tree": {"label": "S", "items": [...], "groundings": {"grounding": [...]}},
     "world": {"robot_pose": [x, y, yaw],
               "objects": [{"id": "o1", "cls": "cup", "color": "blue", "center": [x, y, z], "scene": "kitchen"}, ...]},
     "derived": {"scene": [...], "perception": [...]}}

``tree`` carries the per-phrase grounding annotation; the scene and perception annotations
of every phrase are derived from it on load (:mod:`nlu_server.derivation`); ``derived`` shows
the root's for a reader and is checked against the derivation by the tests.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nlu_server.derivation import derive
from nlu_server.tree import Phrase
from shared.geometry import Pose2D
from shared.world import WorldModel, WorldObject

REPO = Path(__file__).resolve().parent.parent
CORPUS_DIR = REPO / "corpus" / "instructions"
HANDWRITTEN = REPO / "corpus" / "handwritten.jsonl"


@dataclass
class Example:
    id: str
    text: str
    tree: Phrase
    world: WorldModel

    def root(self, space: str) -> list[str]:
        return self.tree.groundings.get(space, [])


def world_to_json(w: WorldModel) -> dict:
    return {"robot_pose": [round(v, 3) for v in w.robot_pose.as_tuple()],
            "objects": [{"id": o.id, "cls": o.cls, "color": o.color,
                         "center": [round(float(v), 2) for v in o.center], "scene": o.scene} for o in w.objects]}


def world_from_json(d: dict) -> WorldModel:
    objs = [WorldObject(id=str(o["id"]), cls=str(o["cls"]), center=np.asarray(o["center"], float),
                        color=o.get("color"), scene=o.get("scene")) for o in d["objects"]]
    return WorldModel(objects=objs, robot_pose=Pose2D(*d["robot_pose"]))


def example_to_json(ex: Example) -> dict:
    return {"id": ex.id, "text": ex.text, "bracket": ex.tree.bracket(),
            "tree": _grounding_only(ex.tree).to_json(), "world": world_to_json(ex.world),
            "derived": {"scene": ex.root("scene"), "perception": ex.root("perception")}}


def _grounding_only(t: Phrase) -> Phrase:
    return Phrase(t.label, [_grounding_only(i) if isinstance(i, Phrase) else i for i in t.items],
                  {"grounding": list(t.groundings.get("grounding", []))})


def example_from_json(d: dict) -> Example:
    world = world_from_json(d["world"])
    tree = derive(Phrase.from_json(d["tree"]), world)
    return Example(id=d["id"], text=d["text"], tree=tree, world=world)


def save(examples: list[Example], path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as f:
        for ex in examples:
            f.write(json.dumps(example_to_json(ex), separators=(",", ":")) + "\n")


def load(path: str | Path) -> list[Example]:
    out = []
    with open(path) as f:
        for line in f:
            if line.strip():
                out.append(example_from_json(json.loads(line)))
    return out


def load_split(split: str, corpus_dir: Path = CORPUS_DIR) -> list[Example]:
    return load(Path(corpus_dir) / f"{split}.jsonl")
