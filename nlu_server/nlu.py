"""The NLU library the service calls: parse → scene semantics → perception → grounding.

    nlu = NLU.load("nlu_server/models")
    parsed = nlu.parse("go to the farthest cup in the kitchen")     # ParseResult (or ParseError)
    nlu.infer_scenes(parsed)          # ["kitchen"]            (empty: no scene constraint)
    nlu.infer_classifiers(parsed)     # ["detector(cup)", "pose", "bbox", "denoise"]
    r = nlu.ground(parsed, world)     # GroundingResult: command (navigate target) or no_match reason

Every step takes a tree (a :class:`ParseResult` or a bare :class:`Phrase`) so the service can
time the stages apart and build Υ* between perception and grounding.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

from nlu_server import symbols as sy
from nlu_server.dcg import DCG
from nlu_server.parser import ParseError, Parser, ParseResult
from nlu_server.tree import Phrase
from nlu_server.worldview import Constraints, WorldArrays, candidates
from shared.vocabulary import OBJECT_CLASSES
from shared.world import WorldModel

MODELS_DIR = Path(__file__).resolve().parent / "models"
MODEL_NAMES = ("scene", "perception", "grounding")


class ModelsMissing(FileNotFoundError):
    """The model files are not there; ``nlu-server train`` writes them."""


@dataclass
class GroundingResult:
    command: dict | None
    no_match: str | None
    symbols: list[str]  # the root's grounding set
    alternatives: list[dict] = field(default_factory=list)
    seconds: float = 0.0
    world_size: int = 0

    def to_json(self) -> dict:
        return {"command": self.command, "no_match": self.no_match, "root_symbols": self.symbols,
                "alternatives": self.alternatives, "world_size": self.world_size,
                "seconds": round(self.seconds, 6)}


def _tree(t: ParseResult | Phrase) -> Phrase:
    return t.tree if isinstance(t, ParseResult) else t


def describe(obj) -> dict:
    return {"id": obj.id, "cls": obj.cls, "color": obj.color,
            "center": [round(float(v), 3) for v in obj.center], "scene": obj.scene}


class NLU:
    def __init__(self, parser: Parser, models: dict[str, DCG]):
        self.parser = parser
        self.models = models
        self.last_timings: dict[str, float] = {}

    @staticmethod
    def load(models_dir: str | Path = MODELS_DIR) -> "NLU":
        d = Path(models_dir)
        missing = [n for n in ("parser", *MODEL_NAMES) if not (d / f"{n}.json").exists()]
        if missing:
            raise ModelsMissing(f"model files missing in {d}: {', '.join(m + '.json' for m in missing)}; "
                                f"run `nlu-server train`")
        return NLU(Parser.load(d / "parser.json"), {n: DCG.load(d / f"{n}.json") for n in MODEL_NAMES})

    # --- the four steps -----------------------------------------------------------------
    def parse(self, text: str) -> ParseResult:
        """Parse an instruction; raises :class:`ParseError` with a readable reason."""
        return self.parser.parse(text)

    def infer_scenes(self, tree: ParseResult | Phrase) -> list[str]:
        """Scene labels the instruction is about (``kitchen``); empty = no constraint (fetch all)."""
        inf = self.models["scene"].infer(_tree(tree))
        self.last_timings["scene"] = inf.seconds
        return [sy.split(s)[1] for s in inf.root_symbols()]

    def infer_classifiers(self, tree: ParseResult | Phrase) -> list[str]:
        """Classifier symbols to run (``detector(cup)``, ``color``, ``pose``, ``bbox``, ``denoise``)."""
        inf = self.models["perception"].infer(_tree(tree))
        self.last_timings["perception"] = inf.seconds
        return inf.root_symbols()

    def ground(self, tree: ParseResult | Phrase, world: WorldModel) -> GroundingResult:
        """Ground the tree in a world model: a ``navigate`` command or a ``no_match`` reason."""
        t0 = time.perf_counter()
        phrase = _tree(tree)
        inf = self.models["grounding"].infer(phrase, world)
        root = inf.root_symbols()
        targets = [sy.split(s)[1] for s in root if s.startswith("navigate(")]
        seconds = time.perf_counter() - t0
        self.last_timings["grounding"] = seconds
        if not targets:
            return GroundingResult(None, self._why_no_match(tree, phrase, inf, world), root, seconds=seconds,
                                   world_size=len(world))
        unknown = self._unknown_modifiers(tree, phrase, inf)
        if unknown:  # "the farthest cup in the zoo": do not drop what the robot cannot understand
            return GroundingResult(None, f"the description of the target has unknown word(s) "
                                         f"{', '.join(map(repr, unknown))} that are not an object class, colour, "
                                         f"place or relation the robot knows", root, seconds=seconds,
                                   world_size=len(world))
        # several targets: the most probable first, the others as alternatives
        p = {s: float(inf.probs[inf.space.index[s]]) for s in root if s.startswith("navigate(")}
        targets.sort(key=lambda t: -p[sy.navigate(t)])
        cmd = {"action": "navigate", "target": describe(world.by_id(targets[0])),
               "confidence": round(p[sy.navigate(targets[0])], 4)}
        alts = [describe(world.by_id(t)) | {"confidence": round(p[sy.navigate(t)], 4)} for t in targets[1:]]
        return GroundingResult(cmd, None, root, alts, seconds, len(world))

    # --- one call for everything (CLI, benchmarks) --------------------------------------
    def understand(self, text: str, world: WorldModel) -> dict:
        t0 = time.perf_counter()
        try:
            parsed = self.parse(text)
        except ParseError as e:
            dt = round(time.perf_counter() - t0, 6)
            return {"instruction": text[:200], "error": str(e), "command": None, "no_match": str(e),
                    "timings": {"parse": dt, "total": dt}}
        t_parse = time.perf_counter() - t0
        scenes = self.infer_scenes(parsed)
        classifiers = self.infer_classifiers(parsed)
        g = self.ground(parsed, world)
        timings = {"parse": t_parse, "scene": self.last_timings["scene"],
                   "perception": self.last_timings["perception"], "grounding": g.seconds}
        timings["total"] = time.perf_counter() - t0
        return {"instruction": text, "tree": parsed.tree.bracket(), "corrections": parsed.corrections,
                "unknown_words": parsed.unknown, "parse_notes": parsed.notes, "scenes": scenes, "classifiers": classifiers,
                **g.to_json(), "timings": {k: round(v, 6) for k, v in timings.items()}}

    # --- explanations -------------------------------------------------------------------
    @staticmethod
    def _unknown_modifiers(parsed, phrase: Phrase, inf) -> list[str]:
        """Unknown words that make up a modifier of the target's description on their own: a phrase
        inside an object-describing phrase that holds an unknown word and grounds nothing
        ("in the zoo", "near the window"). Unknown words beside a known noun ("the big cup") and
        fillers outside the description ("hey robot") are ignored."""
        unknown = set(parsed.unknown) if isinstance(parsed, ParseResult) else set()
        if not unknown:
            return []
        sets = inf.phrase_sets(phrase)
        found: list[str] = []

        def walk(p: Phrase, inside: bool) -> None:
            here = inside or any(s.startswith(("object(", "object_type(")) for s in sets[id(p)])
            if inside and not sets[id(p)]:
                found.extend(w for _, w in p.leaves() if w in unknown and w not in found)
                return
            for c in p.children:
                walk(c, here)

        walk(phrase, False)
        return found

    def _why_no_match(self, parsed, phrase: Phrase, inf, world: WorldModel) -> str:
        sets = inf.phrase_sets(phrase)
        syms = [s for p in phrase.postorder() for s in sets[id(p)]]
        c = Constraints.of(syms)
        unknown = parsed.unknown if isinstance(parsed, ParseResult) else []
        if not c.types:
            if unknown:
                return (f"no known object class in the instruction: unknown word(s) {', '.join(map(repr, unknown))} "
                        f"(known classes: {', '.join(OBJECT_CLASSES)})")
            return "the instruction names no object to go to"
        what = " ".join(filter(None, [" or ".join(sorted(c.colors)), " or ".join(sorted(c.types))]))
        where = f" in the {' or '.join(sorted(c.regions))}" if c.regions else ""
        n = int(candidates(c, WorldArrays(world)).sum())
        if n == 0:
            return f"no {what}{where} in the world model ({len(world)} objects)"
        return f"{n} {what}{where} in the world model, but the instruction does not single one out"
