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
from nlu_server.worldview import Constraints, WorldArrays, candidates, referents
from shared.vocabulary import OBJECT_CLASSES
from shared.world import WorldModel

MODELS_DIR = Path(__file__).resolve().parent / "models"
MODEL_NAMES = ("scene", "perception", "grounding")


# --- words that change the meaning (issue 15, "no silent misreadings") ------------------------
# A word listed here must be accounted for by a symbol of its kind in the grounding set of the
# phrase it stands in (in the best derivation); otherwise the answer is a refusal that names it.
ORDINAL_WORDS = {"first": 1, "second": 2, "third": 3, "fourth": 4, "fifth": 5, "sixth": 6, "seventh": 7,
                 "eighth": 8, "ninth": 9, "tenth": 10, "last": -1, "penultimate": -2}
_NEAR = ("relative", "near", "spatial_relation", "nearest")
_FAR = ("relative", "far", "spatial_relation", "farthest")
RELATION_WORDS: dict[str, tuple[str, ...]] = {
    "near": _NEAR, "nearest": _NEAR, "closest": _NEAR, "next": _NEAR, "beside": _NEAR, "by": _NEAR,
    "nearer": (), "closer": (), "farther": (), "further": (),
    "farthest": _FAR, "furthest": _FAR, "distant": _FAR,
    "left": ("relative", "left_of"), "right": ("relative", "right_of"), "front": ("relative", "in_front_of"),
    "behind": ("relative", "behind"),
    # relations the models have no symbol for: always refused
    "above": (), "below": (), "under": (), "underneath": (), "beneath": (), "between": (), "among": (),
    "opposite": (), "across": (), "beyond": (), "past": (), "around": (), "against": (), "along": (),
    "outside": (), "north": (), "south": (), "east": (), "west": (),
}
COUNT_WORDS = {"two", "three", "four", "five", "six", "seven", "eight", "nine", "ten", "both", "all", "every",
               "each", "several", "many", "few", "some", "any", "other", "another", "except", "only", "none",
               "either", "couple", "dozen", "pair"}
RELATION_WORDS["most"] = _FAR  # 'the most distant'
STOP_WORDS = frozenset({"stop", "cancel", "halt", "abort"})
IDIOMS = {("right", "now"), ("right", "away"), ("right", "here"), ("right", "there")}  # not a relation
MEANING_WORDS = frozenset(ORDINAL_WORDS) | frozenset(RELATION_WORDS) | frozenset(COUNT_WORDS)


def _kind_of_word(w: str) -> str | None:
    if w in ORDINAL_WORDS:
        return "ordinal"
    if w in RELATION_WORDS:
        return "relation"
    if w in COUNT_WORDS or w.isdigit() or w.replace(".", "", 1).isdigit():
        return "count"
    return None


def _idiomatic(words: list[str]) -> set[int]:
    """Positions of words that are part of an idiom ('right now'), not a relation."""
    return {i for i in range(len(words) - 1) if (words[i], words[i + 1]) in IDIOMS}


def _accounts(word: str, syms: list[str]) -> bool:
    """Does a phrase's grounding set account for the meaning-changing ``word`` it holds?"""
    kind = _kind_of_word(word)
    if kind == "ordinal":
        if word == "first" and sum(s.startswith(("navigate(", "goto(")) for s in syms) >= 2:
            return True  # 'first go to X, then Y': the first step of a plan
        return sy.ordinal(ORDINAL_WORDS[word]) in syms
    if kind == "relation":
        pairs = RELATION_WORDS[word]
        wanted = {(pairs[i], pairs[i + 1]) for i in range(0, len(pairs), 2)}
        for s in syms:
            k, a = sy.split(s)
            if k == "relative" and ("relative", sy.split_relative(s)[0]) in wanted:
                return True
            if k == "spatial_relation" and ("spatial_relation", a) in wanted:
                return True
        return False
    return kind is None


def unsupported_words(parsed: ParseResult) -> list[str]:
    """Meaning-changing words no grounding can account for: counts, numbers, relations and
    ordinals without a symbol, and any such word the parser had to skip."""
    out: list[str] = []
    leaves = [w for _, w in parsed.tree.leaves()]
    tree_words = set(leaves)
    idioms = _idiomatic(leaves)
    for i, word in enumerate(leaves):
        if i in idioms:
            continue
        k = _kind_of_word(word)
        if k == "count" or (k == "relation" and not RELATION_WORDS[word]) \
                or (k == "ordinal" and word != "first" and sy.ordinal(ORDINAL_WORDS[word]) not in sy.ORDINAL_SPACE):
            out.append(word)
    for word in parsed.skipped:
        if _kind_of_word(word) and word not in tree_words:
            out.append(word)
    return list(dict.fromkeys(out))


def _refusal(words: list[str]) -> str:
    kinds = {"ordinal": "an ordinal", "relation": "a spatial relation", "count": "a count or quantity"}
    parts = [f"{w!r} ({kinds.get(_kind_of_word(w), 'a meaning-changing word')})" for w in words]
    return (f"cannot account for the word(s) {', '.join(parts)}: the robot will not guess a different target; "
            f"known relations: near / next to / beside / by / closest to X, farthest from X, left of, right of, "
            f"in front of, behind X (as the robot sees them); ordinals second to fifth")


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
    def load(models_dir: str | Path = MODELS_DIR) -> NLU:
        d = Path(models_dir)
        missing = [n for n in ("parser", *MODEL_NAMES) if not (d / f"{n}.json").exists()]
        if missing:
            raise ModelsMissing(f"model files missing in {d}: {', '.join(m + '.json' for m in missing)}; "
                                f"run `nlu-server train`")
        parser = Parser.load(d / "parser.json")
        parser.protected = set(MEANING_WORDS)  # never 'correct' a meaning-changing word into another word
        return NLU(parser, {n: DCG.load(d / f"{n}.json") for n in MODEL_NAMES})

    # --- the four steps -----------------------------------------------------------------
    def parse(self, text: str) -> ParseResult:
        """Parse an instruction; raises :class:`ParseError` with a readable reason, also for a
        meaning-changing word no model can account for (a count, an unknown relation)."""
        parsed = self.parser.parse(text)
        bad = unsupported_words(parsed)
        if bad:
            raise ParseError(_refusal(bad))
        return parsed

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

    def ground(self, tree: ParseResult | Phrase, world: WorldModel, places=None) -> GroundingResult:
        """Ground the tree in a world model: a ``navigate`` command (to an object, or to a place),
        a ``plan`` of such steps in order, ``stop``, or a ``no_match`` reason.

        ``places`` (e.g. :class:`nlu_server.places.SitePlaces`) knows the site's places and a
        reachable free point in each; without it a place goal is sent without a point and the
        robot finds one on its own map."""
        t0 = time.perf_counter()
        phrase = _tree(tree)
        inf = self.models["grounding"].infer(phrase, world)
        root = inf.root_symbols()
        targets = [sy.split(s)[1] for s in root if s.startswith("navigate(")]
        seconds = time.perf_counter() - t0
        self.last_timings["grounding"] = seconds
        problem = self._unaccounted(phrase, inf, world,
                                    any(s.startswith(("navigate(", "goto(")) or s == sy.STOP for s in root),
                                    frozenset(tree.unknown) if isinstance(tree, ParseResult) else frozenset())
        if problem:
            return GroundingResult(None, problem, root, seconds=seconds, world_size=len(world))
        if sy.STOP in root:
            said = {w for _, w in phrase.leaves()}
            if not said & STOP_WORDS:  # 'please leave': never stop (or go) on a guess
                return GroundingResult(None, f"no command the robot knows in {phrase.text()!r} (to stop it, say "
                                             f"{' / '.join(sorted(STOP_WORDS))})", root, seconds=seconds,
                                       world_size=len(world))
            return GroundingResult({"action": "stop"}, None, root, seconds=seconds, world_size=len(world))
        steps = [s for s in root if s.startswith(("navigate(", "goto("))]
        sequence = len(steps) >= 2 and self._ordered_steps(phrase, inf) is not None
        if sequence or any(s.startswith("goto(") for s in steps):
            cmd, why = self._steps_command(phrase, inf, world, places, steps)
            seconds = time.perf_counter() - t0
            return GroundingResult(cmd, why, root, seconds=seconds, world_size=len(world))
        if not targets:
            return GroundingResult(None, self._why_no_match(tree, phrase, inf, world), root, seconds=seconds,
                                   world_size=len(world))
        sets = inf.phrase_sets(phrase)
        own: list[str] = []

        def target_words(p: Phrase) -> None:  # the target's own description, not its landmark's
            if any(x.startswith("relative(") for x in sets[id(p)]):
                return
            own.extend(sets[id(p)])
            for c in p.children:
                target_words(c)

        target_words(phrase)
        said = Constraints.of(own)
        clash = [" and ".join(sorted(v)) for v in (said.colors, said.regions, said.relations) if len(v) > 1]
        if clash:  # "the red blue cup", "the cup in the kitchen in the office": one target cannot be both
            return GroundingResult(None, f"contradictory description of one target: {'; '.join(clash)}", root,
                                   seconds=seconds, world_size=len(world))
        if len(targets) > 1 and any(x.startswith(("relative(", "ordinal(", "spatial_relation(")) for v in sets.values()
                                    for x in v):
            # a superlative, relation or ordinal singles out one object: several answers mean a misreading
            return GroundingResult(None, f"{len(targets)} objects fit {phrase.text()!r} and the relation or ordinal "
                                         f"in it does not single one out", root, seconds=seconds, world_size=len(world))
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

    # --- places and plans ---------------------------------------------------------------
    @staticmethod
    def _ordered_steps(phrase: Phrase, inf) -> list[str] | str | None:
        """The step symbols in the order the sentence gives them: the first phrase (from the root
        down) whose children each ground one step, or None when the order cannot be told."""
        sets = inf.phrase_sets(phrase)
        p = phrase
        while True:
            kids = [c for c in p.children if any(x.startswith(("navigate(", "goto(")) for x in sets[id(c)])]
            if len(kids) >= 2:
                out = []
                for i, c in enumerate(kids):
                    own = [x for x in sets[id(c)] if x.startswith(("navigate(", "goto("))]
                    if len(own) != 1:
                        return (f"step {i + 1} of {len(kids)} ({c.text()!r}) does not single out one goal: "
                                f"{len(own)} fit it")
                    out.append(own[0])
                return out
            if len(kids) == 1:
                p = kids[0]
                continue
            return None  # no phrase joins two steps: one goal (possibly ambiguous), not a plan

    @staticmethod
    def _step(sym: str, world: WorldModel, places) -> dict | str:
        kind, arg = sy.split(sym)
        if kind == "navigate":
            return {"action": "navigate", "target": describe(world.by_id(arg))}
        if places is None:  # the robot finds a point on its own map of places
            return {"action": "navigate", "place": arg, "goal": None}
        where = getattr(places, "where", "this site")
        if arg not in places.labels:
            return f"{where} has no {arg.replace('_', ' ')} (its places: {', '.join(places.labels)})"
        goal = places.goal(arg)
        if goal is None:
            return f"no reachable free point in the {arg.replace('_', ' ')} on {where}"
        return {"action": "navigate", "place": arg, "goal": [round(goal[0], 3), round(goal[1], 3)]}

    def _steps_command(self, phrase: Phrase, inf, world: WorldModel, places, steps: list[str]
                       ) -> tuple[dict | None, str | None]:
        order = (self._ordered_steps(phrase, inf) or None) if len(steps) >= 2 else steps
        if isinstance(order, str):
            return None, order
        if order is None or sorted(order) != sorted(steps):
            return None, "the instruction names several goals but their order cannot be told"
        out = []
        for i, s in enumerate(order):
            st = self._step(s, world, places)
            if isinstance(st, str):
                return None, (st if len(order) == 1 else f"step {i + 1} of {len(order)} is impossible: {st}")
            out.append(st)
        if len(out) == 1:
            return out[0], None
        return {"action": "plan", "steps": out}, None

    # --- one call for everything (CLI, benchmarks) --------------------------------------
    def understand(self, text: str, world: WorldModel, places=None) -> dict:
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
        g = self.ground(parsed, world, places)
        timings = {"parse": t_parse, "scene": self.last_timings["scene"],
                   "perception": self.last_timings["perception"], "grounding": g.seconds}
        timings["total"] = time.perf_counter() - t0
        return {"instruction": text, "tree": parsed.tree.bracket(), "corrections": parsed.corrections,
                "unknown_words": parsed.unknown, "parse_notes": parsed.notes, "scenes": scenes, "classifiers": classifiers,
                **g.to_json(), "timings": {k: round(v, 6) for k, v in timings.items()}}

    # --- explanations -------------------------------------------------------------------
    @staticmethod
    def _unaccounted(phrase: Phrase, inf, world: WorldModel, has_goal: bool = True,
                     unknown: frozenset[str] = frozenset()) -> str | None:
        """A refusal naming the first meaning-changing word of the tree that its phrase's grounding
        set does not account for (with why: no landmark, an ambiguous landmark), or an ambiguous
        landmark; None when every such word is accounted for."""
        sets = inf.phrase_sets(phrase)
        wa = None
        leaves = phrase.leaves()
        idiom_words = {id(leaves[i]) for i in _idiomatic([w for _, w in leaves])}
        for p in phrase.postorder():
            syms = sets[id(p)]
            lms = {sy.split_relative(s)[1] for s in syms if s.startswith("relative(")}
            if len(lms) > 1:
                kinds = sorted({world.by_id(i).cls for i in lms})
                return (f"the landmark of {p.text()!r} is ambiguous: {len(lms)} {' or '.join(kinds)} in the world "
                        f"model fit it; say which one (a colour, a place, 'the nearest …')")
            for item in p.words:
                w = item[1]
                if _kind_of_word(w) is None or id(item) in idiom_words or _accounts(w, syms):
                    continue
                if _kind_of_word(w) == "relation":
                    strange = [u for _, u in p.leaves() if u in unknown]
                    if strange:  # 'near the window': not an object the robot knows
                        return (f"cannot account for {p.text()!r}: unknown word(s) {', '.join(map(repr, strange))} "
                                f"(not an object class the robot knows), so the relation {w!r} has no landmark")
                    for c in p.children:  # the landmark's description: absent or ambiguous?
                        cc = Constraints.of(sets[id(c)])
                        if not cc.describes_objects:
                            continue
                        wa = wa or WorldArrays(world)
                        n = int(referents(cc, wa).sum())
                        what = " ".join(filter(None, [" or ".join(sorted(cc.colors)), " or ".join(sorted(cc.types))]))
                        if n == 0:
                            return (f"no {what} in the world model ({len(world)} objects) to be {w!r} of: "
                                    f"the landmark of {p.text()!r} is absent")
                        if n > 1:
                            return (f"the landmark of {p.text()!r} is ambiguous: {n} {what} in the world model; "
                                    f"say which one (a colour, a place, 'the nearest …')")
                return _refusal([w])
            if has_goal and p is not phrase and not syms and any(
                    x.startswith(("object(", "object_type(", "relative(")) for c in p.children for x in sets[id(c)]):
                # a description of objects whose phrase grounds nothing: 'from the sink' left over
                return (f"cannot account for {p.text()!r}: it names objects but does not fit the command as the "
                        f"robot reads it; the robot will not guess a different target")
        return None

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
