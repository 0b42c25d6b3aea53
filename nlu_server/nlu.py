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

import functools
import math
import time
from dataclasses import dataclass, field
from itertools import pairwise
from pathlib import Path

from nlu_server import accountant, clause_order, self_repair
from nlu_server import reasons as rs
from nlu_server import symbols as sy
from nlu_server.class_lexicon import ClassLexicon
from nlu_server.dcg import DCG
from nlu_server.generator import COLOR_WORDS, PLACES
from nlu_server.idioms import idioms
from nlu_server.parser import ORDINAL_NAMES, ParseError, Parser, ParseResult, numeral_ordinals
from nlu_server.rewrites import PLACE_NAMES, go_near, place_at, place_compounds, visits
from nlu_server.spelling import DETERMINERS, Speller, english_words, is_english, lexicon_roles
from nlu_server.tree import Phrase
from nlu_server.worldview import Constraints, WorldArrays, candidates, referents
from shared.geometry import Pose2D
from shared.messages import motion_words
from shared.vocabulary import SCENE_LABELS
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
RELATIVIZERS = frozenset({"that", "which", "who", "whom", "whose", "where", "when", "while", "whichever"})
# unknown words that change nothing about where the robot goes or how: fillers, politeness, vocatives,
# "right away" (anything else in the verb phrase, or after the goal's noun, may: 'halfway', 'twice')
HARMLESS = frozenset({"directly", "straight", "just", "simply", "right", "now", "immediately", "asap", "promptly", "again",
                      "too", "also", "already", "ahead", "on", "over", "please", "pls", "plz", "kindly", "thanks", "thx",
                      "ty", "buddy", "sir", "madam", "maam", "mate", "pal", "dude", "friend", "man", "guys", "robot",
                      "bot", "thing", "things", "stuff", "one", "okay", "ok", "then", "quick", "quickly", "real", "really",
                      "um", "umm", "uh", "uhh", "er", "erm", "hmm", "like", "yo", "hey", "hi", "hello", "oh", "well",
                      "go", "going", "heading", "moving", "driving", "walking", "up", "there"})


_PLAIN = frozenset({"to", "towards", "toward", "into", "in", "at", "inside", "of", "and", "then", ","}) | \
    frozenset(w for names in COLOR_WORDS.values() for w in names)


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


def _steps(p: Phrase) -> int:
    """How many verb phrases (steps) a phrase holds."""
    return sum(x.label == "VP" for x in p.postorder())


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
        if word == "next" and leaves[i + 1:i + 2] and leaves[i + 1] in ("closest", "nearest", "farthest", "furthest"):
            out.append(word)  # 'the next closest chair': the second closest (after which?), never the closest
            continue
        if k == "count" or (k == "relation" and not RELATION_WORDS[word]) \
                or (k == "ordinal" and word != "first" and sy.ordinal(ORDINAL_WORDS[word]) not in sy.ORDINAL_SPACE):
            out.append(word)
    for word in parsed.skipped:
        if _kind_of_word(word) and word not in tree_words:
            out.append(word)
    return list(dict.fromkeys(out))


def _any_step_unplaced(per_step: list[list[str]]) -> list[str]:
    """The scene labels of a plan: every step's, or none (fetch everything) when a step names no place
    ('the red cup, then the lab': the cup may be anywhere, so OF+AP must not fetch the lab alone)."""
    if any(not s for s in per_step):
        return []
    return list(dict.fromkeys(s for step in per_step for s in step))


def _refusal(words: list[str]) -> str:
    kinds = {"ordinal": "an ordinal", "relation": "a spatial relation", "count": "a count or quantity"}
    parts = [f"{w!r} ({kinds.get(_kind_of_word(w), 'a meaning-changing word')})" for w in words]
    return (f"cannot account for the word(s) {', '.join(parts)}: the robot will not guess a different target; "
            f"known relations: near / next to / beside / by / closest to X, farthest from X, left of, right of, "
            f"in front of, behind X (as the robot sees them); ordinals second to fifth")


@functools.cache
def _name_parts() -> frozenset[str]:
    """Words that are only part of a class's name ('lights' of 'traffic lights', 'dining' of 'dining table'):
    not a name of a class or a place on their own."""
    lex = ClassLexicon.load()
    names = {*lex._index, *lex.places, *lex.place_words}
    single = {n[0] for n in names if len(n) == 1} | {w for p in PLACE_NAMES for w in p}
    return frozenset(w for n in names if len(n) > 1 for w in n) - single


def name_fragments(leaves: list[tuple[str, str]]) -> list[str]:
    """The nouns of a parse's leaves (tag, word) that are only part of a class's name and stand outside
    any whole name of a class in the sentence: the robot does not know what they name."""
    words = [w for _, w in leaves]
    names = ClassLexicon.load().find(words)
    inside = {i for s, e, _, _ in names for i in range(s, e)}
    starts = {s for s, _, _, _ in names}  # ('the coffee cup', 'the computer chair': a cup, a chair, as before)
    return [w for i, (t, w) in enumerate(leaves)
            if t.startswith("NN") and w in _name_parts() and i not in inside and i + 1 not in starts]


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
    code: str | None = None  # the reason code of a refusal (nlu_server.reasons)
    notes: list[str] = field(default_factory=list)  # how the sentence was read (policy, speed, ignored words)
    answer: str | None = None  # a where-question's answer (and no command)

    def to_json(self) -> dict:
        return {"command": self.command, "no_match": self.no_match, "code": self.code, "answer": self.answer,
                "notes": self.notes, "root_symbols": self.symbols, "alternatives": self.alternatives,
                "world_size": self.world_size, "seconds": round(self.seconds, 6)}


def describe_motion(step: dict) -> str:
    """A motion command (or plan step) in words: 'move forward 2.00 m', 'turn left 90 degrees'."""
    return motion_words(step["action"], step.get("distance_m"), step.get("angle_deg"))


def inventory(world: WorldModel, most: int = 8) -> str:
    """What the world model holds, for a refusal: '37 objects: 7 chair, 6 cup, 4 ball, …'."""
    from collections import Counter

    n = Counter(o.cls for o in world.objects)
    if not n:
        return "0 objects"
    top = ", ".join(f"{k} {c.replace('_', ' ')}" for c, k in n.most_common(most))
    return f"{len(world)} objects: {top}{', …' if len(n) > most else ''}"


def _distance(obj, at: tuple[float, float]) -> float:
    return math.hypot(float(obj.center[0]) - at[0], float(obj.center[1]) - at[1])


def _motion(t: ParseResult | Phrase) -> bool:
    return isinstance(t, ParseResult) and t.account is not None and t.account.kind == "motion"


def _answer(g: GroundingResult, world: WorldModel, what: str) -> GroundingResult:
    """A where-question's grounding as an answer: where the object (or place) is, and no command."""
    if g.command is None:
        g.answer = f"I cannot tell where {what} is: {g.no_match}"
        return g
    rp = world.robot_pose

    def where(step: dict) -> str:
        if step.get("place"):
            at = f" around ({step['goal'][0]:.1f}, {step['goal'][1]:.1f})" if step.get("goal") else ""
            return f"the {step['place'].replace('_', ' ')} is{at}"
        t = step["target"]
        d = math.hypot(t["center"][0] - rp.x, t["center"][1] - rp.y)
        scene = f" in the {t['scene'].replace('_', ' ')}" if t.get("scene") else ""
        return (f"the {' '.join(filter(None, [t['color'], t['cls'].replace('_', ' ')]))} ({t['id']}) is{scene} at "
                f"({t['center'][0]:.1f}, {t['center'][1]:.1f}), {d:.1f} m from me")

    said = [where(s) for s in (g.command.get("steps") or [g.command])]
    said += [where({"target": a}) for a in g.alternatives]
    g.answer = "; ".join(said)
    g.no_match = f"a question, not a command: I do not move. {g.answer[0].upper()}{g.answer[1:]}"
    g.code, g.command, g.alternatives = rs.NOT_A_COMMAND, None, []
    return g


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
        lex = ClassLexicon.load()  # every class's names are words, also of classes the corpus never shows
        parser.add_class_names([n for c in lex.classes for n in lex.names(c)],
                               [n for c in lex.classes for n in lex.plurals(c)])
        parser.speller = Speller(lexicon_roles(parser.lexicon, accountant.VOCABULARY),
                                 {w: len(v) for w, v in parser.lexicon.items()},
                                 never_into=STOP_WORDS | accountant.STOP_VERBS, careful=MEANING_WORDS)
        english_words()  # the word list is read once, here, not on the first instruction
        return NLU(parser, {n: DCG.load(d / f"{n}.json") for n in MODEL_NAMES})

    # --- the four steps -----------------------------------------------------------------
    def parse(self, text: str) -> ParseResult:
        """Parse an instruction; raises :class:`ParseError` with a readable reason, also for a
        meaning-changing word no model can account for (a count, an unknown relation)."""
        tokens = self.parser.tokens(text)
        words, corrections = self._spell(tokens)
        corrections = numeral_ordinals(text) | corrections  # '3rd' is read as 'third'
        words, said = idioms(words)  # 'it would be great if you could go to …', 'go 2 the office'
        words, repairs = self_repair.repaired(words)  # 'go to the kitchen, no wait, the office'
        repairs[:0] = said
        words, compounds = place_compounds(words)  # 'the office chair': the chair in the office
        compounds[:0] = repairs
        words, nearby = go_near(words)  # 'go near the plant': go to it
        words, visit = visits(words)  # 'stop by the kitchen': a trip, never a stop
        compounds += nearby + visit
        words, ordered = clause_order.in_order(words)  # 'go to X after you go to Y': Y first
        compounds += ordered
        asked = text.rstrip().rstrip("?") if any(n.endswith("as a request") for n in said) else text  # 'mind going …?'
        acc = accountant.account(words, asked, self.parser.lexicon)  # questions, statements, motions, actions
        acc.notes[:0] = compounds
        parsed = self._read(acc, tokens, corrections)
        parsed.notes[:0] = compounds
        return parsed

    def _read(self, acc, tokens: list[str], corrections: dict[str, str]) -> ParseResult:
        """The parse of what the accountant found: a motion as it was said, one trip per goal, or one trip."""
        if acc.kind == "motion":
            return ParseResult(Phrase("S", [("VB", w) for w in acc.words]), tokens, corrections, account=acc)
        if acc.parts:  # 'go to the office, then the lab, then the lobby': one trip per goal
            parts = [self._parse_body(" ".join(p), corrections) for p in acc.parts]
            parsed = parts[0]
            parsed = ParseResult(parsed.tree, tokens, corrections, [u for p in parts for u in p.unknown],
                                 sum(p.logprob for p in parts), [w for p in parts for w in p.skipped],
                                 [n for p in parts for n in p.notes], account=acc, parts=parts)
            return parsed
        body = " ".join(acc.words) if acc.kind == "trip" else "go to " + " ".join(acc.words)
        parsed = self._parse_body(body, corrections)
        parsed.tokens, parsed.corrections, parsed.account = tokens, corrections | parsed.corrections, acc
        return parsed

    def _parse_body(self, body: str, corrections: dict[str, str]) -> ParseResult:
        """The parser's reading of the accountant's words, refusing words no model accounts for."""
        try:
            parsed = self.parser.parse(body)
        except ParseError as e:
            if e.code == rs.UNKNOWN_WORD:  # named unknown only when the word as it was typed is English
                typed = {v: k for k, v in corrections.items()}
                if not any(is_english(typed.get(w, w)) for w in e.words):
                    e.code = rs.PARSE_ERROR
            raise
        bad = unsupported_words(parsed)
        if bad:
            raise ParseError(_refusal(bad), rs.UNSUPPORTED_WORD, bad)
        parts = name_fragments([(t, w) for t, w in parsed.tree.leaves()])
        if parts:  # 'the kitchen lights': 'lights' is known only inside 'traffic lights', so it is an unknown noun here
            parsed.unknown = list(dict.fromkeys([*parsed.unknown, *parts]))
        return parsed

    def _spell(self, tokens: list[str]) -> tuple[list[str], dict[str, str]]:
        """The tokens with slips of the keyboard corrected (:mod:`nlu_server.spelling`)."""
        words, corrections = [], {}
        for t in tokens:
            c = None if t in self.parser.lexicon else self.parser.correct(t, words[-1] if words else None)
            if c is not None:
                corrections[t] = c
            words.append(c or t)
        return words, corrections

    def infer_scenes(self, tree: ParseResult | Phrase) -> list[str]:
        """Scene labels the instruction is about (``kitchen``); empty = no constraint (fetch all)."""
        if _motion(tree):
            self.last_timings["scene"] = 0.0
            return []
        if isinstance(tree, ParseResult) and tree.parts:
            return _any_step_unplaced([self.infer_scenes(p) for p in tree.parts])
        phrase = _tree(tree)
        steps = [c for c in phrase.children if c.label == "VP"] if phrase.label == "S" else []
        if len(steps) >= 2:  # 'go to the red cup, then go to the lab': each step's places, not the lab's alone
            t0, per = time.perf_counter(), [self._scenes(Phrase("S", [vp])) for vp in steps]
            self.last_timings["scene"] = time.perf_counter() - t0
            return _any_step_unplaced(per)
        inf = self.models["scene"].infer(phrase)
        self.last_timings["scene"] = inf.seconds
        return [sy.split(s)[1] for s in inf.root_symbols()]

    def _scenes(self, phrase: Phrase) -> list[str]:
        return [sy.split(s)[1] for s in self.models["scene"].infer(phrase).root_symbols()]

    def infer_classifiers(self, tree: ParseResult | Phrase) -> list[str]:
        """Classifier symbols to run (``detector(cup)``, ``color``, ``pose``, ``bbox``, ``denoise``)."""
        if _motion(tree):
            self.last_timings["perception"] = 0.0
            return []
        if isinstance(tree, ParseResult) and tree.parts:
            return list(dict.fromkeys(c for p in tree.parts for c in self.infer_classifiers(p)))
        inf = self.models["perception"].infer(_tree(tree))
        self.last_timings["perception"] = inf.seconds
        return inf.root_symbols()

    def ground(self, tree: ParseResult | Phrase, world: WorldModel, places=None) -> GroundingResult:
        """Ground the tree in a world model: a ``navigate`` command (to an object, or to a place),
        a ``plan`` of such steps in order, ``stop``, or a ``no_match`` reason.

        ``places`` (e.g. :class:`nlu_server.places.SitePlaces`) knows the site's places and a
        reachable free point in each; without it a place goal is sent without a point and the
        robot finds one on its own map.

        What the accountant read decides the rest: a motion is its command as it was said; a
        where-question is grounded like a trip and answered, never sent; speed words go on the
        command (or into the notes as ignored)."""
        acc = tree.account if isinstance(tree, ParseResult) else None
        if acc is not None and acc.kind == "motion":
            steps = [m.to_json() for m in acc.motions]
            cmd = steps[0] if len(steps) == 1 else {"action": "plan", "steps": steps}
            if acc.speed is not None:
                cmd["speed"] = acc.speed
            self.last_timings["grounding"] = 0.0
            return GroundingResult(cmd, None, [], world_size=len(world), notes=list(acc.notes))
        g = self._ground_parts(tree, world, places) if tree.parts else self._ground(tree, world, places)
        if acc is None:
            return g
        g.notes = list(acc.notes) + g.notes
        if acc.kind == "question":  # (not the policy's 'going to the nearest': nothing moves)
            g.notes = list(acc.notes)
            return _answer(g, world, " ".join(acc.words))
        steps = len(g.command.get("steps") or [g.command]) if g.command is not None else 0
        if g.command is not None and g.command["action"] != "stop" and steps < acc.goals:
            return GroundingResult(None, f"{acc.goals} goals in the instruction, but the robot reads only {steps} "
                                         f"of them: it will not do part of what was asked", g.symbols,
                                   seconds=g.seconds, world_size=g.world_size, code=rs.UNACCOUNTED)
        if g.command is not None and (acc.before or acc.after):
            trip = g.command["steps"] if g.command["action"] == "plan" else [
                {k: v for k, v in g.command.items() if k in ("action", "target", "place", "goal")}]
            g.command = {"action": "plan", "steps": [m.to_json() for m in acc.before] + trip +
                         [m.to_json() for m in acc.after]}
        if g.command is not None and acc.speed is not None and g.command["action"] != "stop":
            g.command["speed"] = acc.speed
        return g

    def _ground_parts(self, tree: ParseResult, world: WorldModel, places=None) -> GroundingResult:
        """A plan of 3+ goals: each part grounded in turn, "the X" from where the robot is by then."""
        steps, notes, here, t0 = [], [], world, time.perf_counter()
        for i, part in enumerate(tree.parts):
            g = self._ground(part, here, places)
            if g.command is None:
                return GroundingResult(None, f"step {i + 1} of {len(tree.parts)} ({part.tree.text()!r}): "
                                             f"{g.no_match}", g.symbols, seconds=time.perf_counter() - t0,
                                       world_size=len(world), code=g.code)
            notes += [f"step {i + 1}: {n}" for n in g.notes]
            for st in g.command.get("steps") or [g.command]:
                steps.append({k: v for k, v in st.items() if k in ("action", "target", "place", "goal")})
                at = (st.get("target") or {}).get("center") or st.get("goal")
                if at is not None:
                    here = WorldModel(objects=world.objects, robot_pose=Pose2D(float(at[0]), float(at[1]), 0.0))
        return GroundingResult({"action": "plan", "steps": steps}, None, [], seconds=time.perf_counter() - t0,
                               world_size=len(world), notes=notes)

    def _ground(self, tree: ParseResult | Phrase, world: WorldModel, places=None) -> GroundingResult:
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
            return GroundingResult(None, problem[1], root, seconds=seconds, world_size=len(world), code=problem[0])
        stray = self._stray_words(tree, phrase, inf)
        if stray:  # 'go halfway to the kitchen', 'go to the kitchen twice': never go all the way, or once, on a guess
            return GroundingResult(None, f"cannot account for {', '.join(map(repr, stray))}: the robot does not "
                                         f"know what it says about the goal or the way there, so it will not go "
                                         f"without it; say the command without it", root, seconds=seconds,
                                   world_size=len(world), code=rs.UNKNOWN_WORD)
        if sy.STOP in root:
            said = {w for _, w in phrase.leaves()}
            if not said & STOP_WORDS:  # 'please leave': never stop (or go) on a guess
                return GroundingResult(None, f"no command the robot knows in {phrase.text()!r} (to stop it, say "
                                             f"{' / '.join(sorted(STOP_WORDS))})", root, seconds=seconds,
                                       world_size=len(world), code=rs.NOT_A_COMMAND)
            return GroundingResult({"action": "stop"}, None, root, seconds=seconds, world_size=len(world))
        steps = [s for s in root if s.startswith(("navigate(", "goto("))]
        sequence = len(steps) >= 2 and self._ordered_steps(phrase, inf) is not None
        if sequence or any(s.startswith("goto(") for s in steps):
            unknown = self._unknown_modifiers(tree, phrase, inf)
            lacking = self._lacking_place(tree, unknown, places)
            if lacking:  # 'the cup in the bedroom'
                return GroundingResult(None, lacking[1], root, seconds=seconds, world_size=len(world), code=lacking[0])
            if unknown:  # "go to john's office": not just any office
                return GroundingResult(None, f"the goal's description has unknown word(s) "
                                             f"{', '.join(map(repr, unknown))} that are not an object class, colour, "
                                             f"place or relation the robot knows", root, seconds=seconds,
                                       world_size=len(world), code=rs.UNKNOWN_WORD)
            notes: list[str] = []
            cmd, why, code = self._steps_command(phrase, inf, world, places, steps, notes)
            seconds = time.perf_counter() - t0
            return GroundingResult(cmd, why, root, seconds=seconds, world_size=len(world), code=code, notes=notes)
        if not targets:
            code, why = self._why_no_match(tree, phrase, inf, world, places)
            return GroundingResult(None, why, root, seconds=seconds, world_size=len(world), code=code)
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
                                   seconds=seconds, world_size=len(world), code=rs.CONTRADICTION)
        if said.rank > 1 and not said.relations and not said.relatives and len(targets) == 1:
            # 'the second red chair' with one red chair: the ordinal has nothing to count, never dropped
            what = " ".join(filter(None, [" or ".join(sorted(said.colors)), " or ".join(sorted(said.types))]))
            return GroundingResult(None, f"only 1 {what or 'object'} fits {phrase.text()!r}: no "
                                         f"{ORDINAL_NAMES[said.rank - 1]} of them", root, seconds=seconds,
                                   world_size=len(world), code=rs.ABSENT_OBJECT)
        if len(targets) > 1 and any(x.startswith(("relative(", "ordinal(", "spatial_relation(")) for v in sets.values()
                                    for x in v):
            # a superlative, relation or ordinal singles out one object: several answers mean a misreading
            return GroundingResult(None, f"{len(targets)} objects fit {phrase.text()!r} and the relation or ordinal "
                                         f"in it does not single one out", root, seconds=seconds, world_size=len(world),
                                   code=rs.AMBIGUOUS)
        unknown = self._unknown_modifiers(tree, phrase, inf)
        lacking = self._lacking_place(tree, unknown, places)
        if lacking:  # 'the cup in the bedroom'
            return GroundingResult(None, lacking[1], root, seconds=seconds, world_size=len(world), code=lacking[0])
        if unknown:  # "the farthest cup in the zoo": do not drop what the robot cannot understand
            return GroundingResult(None, f"the description of the target has unknown word(s) "
                                         f"{', '.join(map(repr, unknown))} that are not an object class, colour, "
                                         f"place or relation the robot knows", root, seconds=seconds,
                                   world_size=len(world), code=rs.UNKNOWN_WORD)
        return self._several(targets, root, inf, world, seconds)

    @staticmethod
    def _several(targets: list[str], root: list[str], inf, world: WorldModel, seconds: float) -> GroundingResult:
        """The one policy for "the X" where several objects fit (B and OF+AP alike, plurals too):
        the nearest to the robot, the others named in the answer with their distances; its
        confidence is the model's belief that the phrase describes it, shared among the k that fit
        (p / k), never the p of one of seven."""
        p = {t: float(inf.probs[inf.space.index[sy.navigate(t)]]) for t in targets}
        rp = world.robot_pose
        dist = {t: math.hypot(float(world.by_id(t).center[0]) - rp.x, float(world.by_id(t).center[1]) - rp.y)
                for t in targets}
        targets = sorted(targets, key=lambda t: (round(dist[t], 6), -p[t], t))
        k = len(targets)
        cmd = {"action": "navigate", "target": describe(world.by_id(targets[0])),
               "confidence": round(p[targets[0]] / k, 4)}
        alts = [describe(world.by_id(t)) | {"confidence": round(p[t] / k, 4), "distance_m": round(dist[t], 2)}
                for t in targets[1:]]
        notes = []
        if k > 1:
            o = world.by_id(targets[0])
            others = ", ".join(f"{a['id']} ({' '.join(filter(None, [a['color'], a['cls']]))}, {a['distance_m']:.1f} m)"
                               for a in alts)
            notes.append(f"{k} objects fit; going to the nearest, {o.id} ({dist[targets[0]]:.1f} m away); "
                         f"the other{'s' if k > 2 else ''}: {others}; say which one (a colour, a place, 'the "
                         f"farthest …') to choose another")
            cmd["policy"] = f"nearest of {k}"
        return GroundingResult(cmd, None, root, alts, seconds, len(world), notes=notes)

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
                    if len(own) != 1 and not (own and all(x.startswith("navigate(") for x in own)):
                        return (f"step {i + 1} of {len(kids)} ({c.text()!r}) does not single out one goal: "
                                f"{len(own)} fit it")
                    out.append(own[0] if len(own) == 1 else own)  # several objects: the policy picks one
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
            said = [" ".join(n) for n in PLACES.get(arg, []) if " ".join(n) != arg.replace("_", " ")]
            also = f" ({', '.join(said)})" if said else ""  # 'the corridor': the name said, not only the label
            return f"{where} has no {arg.replace('_', ' ')}{also} (its places: {', '.join(places.labels)})"
        goal = places.goal(arg)
        if goal is None:
            return f"no reachable free point in the {arg.replace('_', ' ')} on {where}"
        return {"action": "navigate", "place": arg, "goal": [round(goal[0], 3), round(goal[1], 3)]}

    def _steps_command(self, phrase: Phrase, inf, world: WorldModel, places, steps: list[str], notes: list[str]
                       ) -> tuple[dict | None, str | None, str | None]:
        order = (self._ordered_steps(phrase, inf) or None) if len(steps) >= 2 else steps
        if isinstance(order, str):
            return None, order, rs.AMBIGUOUS
        flat = sorted(x for o in order or () for x in ([o] if isinstance(o, str) else o))
        if order is None or flat != sorted(steps):
            return None, "the instruction names several goals but their order cannot be told", rs.AMBIGUOUS
        out = []
        at = (world.robot_pose.x, world.robot_pose.y)
        for i, s in enumerate(order):
            if not isinstance(s, str):  # the policy for "the X" where several fit: the nearest (to where the
                s = min(s, key=lambda x, a=at: _distance(world.by_id(sy.split(x)[1]), a))  # robot is by then)
                notes.append(f"step {i + 1}: {len(order[i])} objects fit; going to the nearest, "
                                        f"{sy.split(s)[1]}")
            st = self._step(s, world, places)
            if isinstance(st, str):
                return None, (st if len(order) == 1 else f"step {i + 1} of {len(order)} is impossible: {st}"), \
                    rs.UNKNOWN_PLACE
            out.append(st)
            if st.get("target"):
                at = tuple(st["target"]["center"][:2])
            elif st.get("goal"):
                at = tuple(st["goal"])
        if len(out) == 1:
            return out[0], None, None
        return {"action": "plan", "steps": out}, None, None

    # --- one call for everything (CLI, benchmarks) --------------------------------------
    def understand(self, text: str, world: WorldModel, places=None) -> dict:
        t0 = time.perf_counter()
        try:
            parsed = self.parse(text)
        except ParseError as e:
            dt = round(time.perf_counter() - t0, 6)
            return {"instruction": text[:200], "error": str(e), "command": None, "no_match": str(e),
                    "code": e.code, "words": list(e.words), "timings": {"parse": dt, "total": dt}}
        t_parse = time.perf_counter() - t0
        scenes = self.infer_scenes(parsed)
        classifiers = self.infer_classifiers(parsed)
        g = self.ground(parsed, world, places)
        timings = {"parse": t_parse, "scene": self.last_timings["scene"],
                   "perception": self.last_timings["perception"], "grounding": g.seconds}
        timings["total"] = time.perf_counter() - t0
        answer = g.to_json()
        if answer.get("command") is None and answer.get("no_match") and parsed.corrections:  # how its words were read
            answer["no_match"] += " (read " + ", ".join(f"{k!r} as {v!r}" for k, v in parsed.corrections.items()) + ")"
        if answer.get("command") is None and answer.get("no_match") and parsed.notes:
            answer["no_match"] += " (" + "; ".join(parsed.notes) + ")"
        return {"instruction": text, "tree": parsed.tree.bracket(), "corrections": parsed.corrections,
                "unknown_words": parsed.unknown, "parse_notes": parsed.notes, "scenes": scenes, "classifiers": classifiers,
                **answer, "timings": {k: round(v, 6) for k, v in timings.items()}}

    # --- explanations -------------------------------------------------------------------
    @staticmethod
    def _unaccounted(phrase: Phrase, inf, world: WorldModel, has_goal: bool = True,
                     unknown: frozenset[str] = frozenset()) -> tuple[str, str] | None:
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
                return rs.AMBIGUOUS, (f"the landmark of {p.text()!r} is ambiguous: {len(lms)} {' or '.join(kinds)} "
                                      f"in the world model fit it; say which one (a colour, a place, 'the nearest …')")
            for item in p.words:
                w = item[1]
                if _kind_of_word(w) is None or id(item) in idiom_words or (
                        _accounts(w, syms) and (w != "first" or sy.ordinal(1) in syms or _steps(p) >= 2)):
                    continue  # ('first' of a plan: two steps under it, not the candidates of one goal)
                if _kind_of_word(w) == "relation":
                    strange = [u for _, u in p.leaves() if u in unknown]
                    if strange:  # 'near the window': not an object the robot knows
                        return rs.UNKNOWN_WORD, (
                                f"cannot account for {p.text()!r}: unknown word(s) {', '.join(map(repr, strange))} "
                                f"(not an object class the robot knows), so the relation {w!r} has no landmark")
                    for c in p.children:  # the landmark's description: absent or ambiguous?
                        cc = Constraints.of(sets[id(c)])
                        if not cc.describes_objects:
                            continue
                        wa = wa or WorldArrays(world)
                        n = int(referents(cc, wa).sum())
                        what = " ".join(filter(None, [" or ".join(sorted(cc.colors)), " or ".join(sorted(cc.types))]))
                        if n == 0:
                            return rs.ABSENT_OBJECT, (f"no {what} in the world model ({inventory(world)}) to be {w!r} of: "
                                    f"the landmark of {p.text()!r} is absent")
                        if n > 1:
                            return rs.AMBIGUOUS, (f"the landmark of {p.text()!r} is ambiguous: {n} {what} in the world model; "
                                    f"say which one (a colour, a place, 'the nearest …')")
                return rs.UNSUPPORTED_WORD, _refusal([w])
            if has_goal and p is not phrase and not syms and any(
                    x.startswith(("object(", "object_type(", "relative(")) for c in p.children for x in sets[id(c)]):
                # a description of objects whose phrase grounds nothing: 'from the sink' left over, or
                # 'then go to the car' where the world model has no car
                for c in p.children:
                    cc = Constraints.of(sets[id(c)])
                    if cc.describes_objects and not cc.relatives:
                        wa = wa or WorldArrays(world)
                        if not candidates(cc, wa).any():
                            what = " ".join(filter(None, [" or ".join(sorted(cc.colors)), " or ".join(sorted(cc.types))]))
                            where = f" in the {' or '.join(sorted(cc.regions))}" if cc.regions else ""
                            return rs.ABSENT_OBJECT, f"no {what}{where} in the world model ({inventory(world)})"
                return rs.UNACCOUNTED, (f"cannot account for {p.text()!r}: it names objects but does not fit the "
                                        f"command as the robot reads it; the robot will not guess a different target")
        return None

    @staticmethod
    def _stray_words(parsed, phrase: Phrase, inf) -> list[str]:
        """Unknown words that qualify the going itself: in a verb phrase beside its verb ('go *halfway* to
        the kitchen', 'go *backwards* to …') or after the last noun of the goal's description when no
        relation follows them ('the cone *sideways*', 'the kitchen *twice*'; but 'the cup *located* near
        the sink' goes on into its relation). Fillers and politeness (:data:`HARMLESS`) change nothing;
        words before the verb ('hey buddy, go …') are a preamble, and words before a known noun are the
        description's (:meth:`_unknown_modifiers`)."""
        unknown = set(parsed.unknown) if isinstance(parsed, ParseResult) else set()
        sets = inf.phrase_sets(phrase)
        found: list[str] = []

        def stray(w: str) -> bool:
            return w in unknown and w not in HARMLESS and w not in DETERMINERS and w not in found

        def walk(p: Phrase, follows: bool) -> None:
            if p.label == "VP":
                found.extend(w for t, w in p.words if not t.startswith("VB") and stray(w))
                kids = p.children
                for i, c in enumerate(kids):  # 'go (NP almost) (PP to the cone …)': an unknown word as a phrase of its own
                    leaves = [w for _, w in c.leaves()]
                    if len(leaves) == 1 and leaves[0] in unknown and any(k.label == "PP" for k in kids[i + 1:]):
                        found.extend(w for w in leaves if stray(w))
            if p.label == "S":  # words left after the command: 'go to the chair *that bob sat on*'
                last = max((i for i, x in enumerate(p.items) if isinstance(x, Phrase)), default=len(p.items))
                tail = [x[1] for x in p.items[last + 1:] if not isinstance(x, Phrase)]
                if set(tail) & RELATIVIZERS:
                    found.append(" ".join(tail))
                else:
                    found.extend(w for w in tail if stray(w))
            describes = any(s.startswith(("object(", "object_type(", "region(")) for s in sets[id(p)])
            if describes and not follows:
                ws = p.words
                nouns = [i for i, (tag, w) in enumerate(ws) if tag.startswith("NN") and w not in unknown]
                if nouns:
                    found.extend(w for _, w in ws[nouns[-1] + 1:] if stray(w))
            kids = p.children
            for i, c in enumerate(kids):  # a phrase followed by a relation or clause continues into it
                walk(c, any(k.label in ("PP", "SBAR", "ADJP") for k in kids[i + 1:]))

        walk(phrase, False)
        return list(dict.fromkeys(found))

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
            here = inside or any(s.startswith(("object(", "object_type(", "region(")) for s in sets[id(p)])
            if here:  # 'the big cup': a word before the noun that the robot does not know ('the cup located
                # near …', 'standing next to …' go on after it, into a relation)
                ws = p.words
                nouns = [i for i, (tag, w) in enumerate(ws) if tag.startswith("NN") and w not in unknown]
                found.extend(w for i, (_, w) in enumerate(ws)  # ('my phone': a determiner, not a modifier)
                             if w in unknown and nouns and i < nouns[-1] and w not in found and w not in DETERMINERS)
            if inside and not sets[id(p)]:
                found.extend(w for _, w in p.leaves() if w in unknown and w not in found)
                return
            for c in p.children:
                walk(c, here)

        walk(phrase, False)
        return found

    @staticmethod
    def _missing_places(parsed) -> list[str]:
        """Names of places, unknown to the robot, that the instruction holds: 'bedroom', 'break room'.
        A site lacks them; they are not words for an object the robot cannot see."""
        unknown = set(parsed.unknown) if isinstance(parsed, ParseResult) else set()
        if not unknown:
            return []
        words = [w for _, w in parsed.tree.leaves()]
        spans = ClassLexicon.load().place_spans(words)
        spans += [(i, i + 2) for i, (a, b) in enumerate(pairwise(words)) if a in unknown and b in ("room", "rooms")
                  and not any(s <= i < e for s, e in spans)]
        names = []
        for i, j in sorted(spans):
            while i > 0 and words[i - 1] in unknown and words[i - 1] not in DETERMINERS:
                i -= 1  # 'the charging station', 'the front porch'
            if set(words[i:j]) & unknown:
                names.append(" ".join(words[i:j]))
        return list(dict.fromkeys(names))

    def _lacking_place(self, parsed, unknown: list[str], places=None) -> tuple[str, str] | None:
        """The ``unknown_place`` refusal when the unknown words of a description all name places the
        site lacks ('the cup in the bedroom'), else None."""
        missing = self._missing_places(parsed) if unknown else []
        if missing and set(unknown) <= {w for n in missing for w in n.split()}:
            return self._place_refusal(missing, places)
        return None

    @staticmethod
    def _place_refusal(names: list[str], places=None) -> tuple[str, str]:
        labels = getattr(places, "labels", None)
        where = getattr(places, "where", "this site") if labels else "the robot's map"
        known = ", ".join(labels) if labels else ", ".join(SCENE_LABELS)
        return rs.UNKNOWN_PLACE, (f"{where} has no {' or '.join(names)} (a place; its places: {known}); "
                                  f"the robot will not go somewhere else instead")

    def _why_no_match(self, parsed, phrase: Phrase, inf, world: WorldModel, places=None) -> tuple[str, str]:
        sets = inf.phrase_sets(phrase)
        syms = [s for p in phrase.postorder() for s in sets[id(p)]]
        c = Constraints.of(syms)
        unknown = parsed.unknown if isinstance(parsed, ParseResult) else []
        missing = self._missing_places(parsed)
        if missing and (not c.types or set(unknown) <= {w for n in missing for w in n.split()}):
            return self._place_refusal(missing, places)
        if not c.types:
            if unknown:
                labels = getattr(places, "labels", None)
                known = (f"; the world model has {inventory(world)}" if len(world) else "") + \
                    (f"; the places here: {', '.join(labels)}" if labels else "")
                return rs.UNKNOWN_WORD, (f"no known object class in the instruction: unknown word(s) "
                                         f"{', '.join(map(repr, unknown))} (not a name of any of the "
                                         f"{len(sy.CLASSES)} object classes the robot knows{known})")
            nouns = [w for t, w in phrase.leaves() if t.startswith("NN")]
            if nouns:  # 'the nearest computer': a word the robot knows only as part of a name
                return rs.UNKNOWN_WORD, (f"{' '.join(nouns)!r} names no object class or place the robot knows "
                                         f"(known classes: {len(sy.CLASSES)}, e.g. laptop, monitor, chair)")
            return rs.NOT_A_COMMAND, "the instruction names no object to go to"
        what = " ".join(filter(None, [" or ".join(sorted(c.colors)), " or ".join(sorted(c.types))]))
        where = f" in the {' or '.join(sorted(c.regions))}" if c.regions else ""
        labels = getattr(places, "labels", None)
        lacking = sorted(r for r in c.regions if labels is not None and r not in labels)
        if lacking:  # 'the cup in the conference room' on a site without one: the place is what is missing
            return rs.UNKNOWN_PLACE, (f"{getattr(places, 'where', 'this site')} has no "
                                      f"{' or '.join(r.replace('_', ' ') for r in lacking)} "
                                      f"(its places: {', '.join(labels)})")
        n = int(candidates(c, WorldArrays(world)).sum())
        if 0 < n < c.rank:  # 'the third nearest cup' with two cups: there is no third, nothing to choose between
            return rs.ABSENT_OBJECT, f"only {n} {what}{where} in the world model: no {ORDINAL_NAMES[c.rank - 1]} of them"
        if n == 0:
            said = " ".join(w for t, w in phrase.leaves() if t.startswith("NN"))
            return rs.ABSENT_OBJECT, f"no {what}{where} ({said!r}) in the world model ({inventory(world)})"
        beside = self._words_beside_the_goal(phrase)
        if beside:  # 'go behind the red chair', 'the room with the fridge': more than going to the thing
            return rs.UNACCOUNTED, (f"cannot account for {' '.join(beside)!r}: the instruction asks for more than going "
                                    f"to the {what}{where} ({n} in the world model), e.g. a side of it, a spot by it or a "
                                    f"room with it; the robot goes to objects and places: say 'go to the {what}'")
        return rs.AMBIGUOUS, f"{n} {what}{where} in the world model, but the instruction does not single one out"

    @staticmethod
    def _words_beside_the_goal(phrase: Phrase) -> list[str]:
        """The words of a trip that are not its verb, its 'to', a determiner, a filler, a colour, a class's
        name or a place's: what the sentence says beyond 'go to the (red) chair (in the kitchen)'."""
        leaves = phrase.leaves()
        words = [w for _, w in leaves]
        inside = {i for a, b, _, _ in ClassLexicon.load().find(words) for i in range(a, b)}
        inside |= {j for i in range(len(words)) for j in range(i, i + place_at(words, i))}
        out = []
        for i, (t, w) in enumerate(leaves):
            if i in inside or t.startswith("VB") or w in _PLAIN or w in DETERMINERS or w in HARMLESS:
                continue
            out.append(w)
        return out
