"""Two phrasings people use that the grammar reads wrongly, rewritten before anything else reads the words.

**Noun compounds of a place and an object class**: *the office chair* is the chair in the office.
People name an object by the room it stands in ("the kitchen sink", "the lab monitor", "the
meeting room chairs"). Read word by word, such a compound holds two goals (a place and an object)
and no order between them, or it loses its head noun ("go to the office chair" would go to the
office). The NLU rewrites it, before anything else reads the words, into the phrase the grammar
and the DCGs know, "the chair in the office", and says so in a note; where the world model has
no chair in the office, the refusal then names the reading it refused.

    place_compounds("go to the kitchen sink".split())
    # (['go', 'to', 'the', 'sink', 'in', 'the', 'kitchen'], ["read 'kitchen sink' as 'sink in the kitchen'"])

**Going near a thing** ("go near the plant", "get close to the cone", "drive up next to the sink", a
learner's "go at the chair") is going to it, and so is a visit ("stop by the kitchen", "swing by the lab"): the robot stops beside its goal in any case. Read as a relation without a landmark, the
sentence would be refused as ambiguous with one plant in sight. ('go by the cone' stays: it may mean
passing it.)

    go_near("get close to the cone".split())  # (['get', 'to', 'the', 'cone'], ["read 'get close to' as 'get to'"])
"""
from __future__ import annotations

from nlu_server.class_lexicon import ClassLexicon
from nlu_server.generator import PLACES

PLACE_NAMES: tuple[tuple[str, ...], ...] = tuple(sorted({tuple(n) for names in PLACES.values() for n in names},
                                                        key=len, reverse=True))


def place_at(words: list[str], i: int) -> int:
    """The length of the longest place name starting at ``words[i]`` (0 for none)."""
    for name in PLACE_NAMES:
        if tuple(words[i:i + len(name)]) == name:
            return len(name)
    return 0


def class_at(words: list[str], i: int, lexicon: ClassLexicon) -> int:
    """The length of the longest class name starting at ``words[i]`` (0 for none)."""
    hits = lexicon.find(words[i:])
    return hits[0][1] if hits and hits[0][0] == 0 else 0


def place_compounds(words: list[str], lexicon: ClassLexicon | None = None) -> tuple[list[str], list[str]]:
    """``words`` with every *place + class name* compound read as *class name in the place*, and a
    note for each one rewritten. A place name that itself holds a class name ('car park') stays a place."""
    lexicon = lexicon or ClassLexicon.load()
    plain = [w.removesuffix("'s") for w in words]  # 'the kitchen's sink'
    out, notes, i = [], [], 0
    while i < len(words):
        p = place_at(plain, i)
        if p and any(w.endswith("'s") for w in words[i:i + p - 1]):
            p = 0  # a possessive inside a place's name
        c = class_at(words, i + p, lexicon) if p else 0
        if p and c:
            place, thing = plain[i:i + p], words[i + p:i + p + c]
            out += thing + ["in", "the"] + place
            notes.append(f"read {' '.join(words[i:i + p] + thing)!r} as {' '.join(thing + ['in', 'the'] + place)!r}")
            i += p + c
        else:
            out.append(words[i])
            i += 1
    return out, notes


GOING = frozenset({"go", "drive", "move", "head", "get", "come", "walk", "navigate", "travel", "proceed", "roll"})
NEAR = (("right", "next", "to"), ("next", "to"), ("close", "to"), ("closer", "to"), ("up", "next", "to"),
        ("up", "close", "to"), ("near",), ("nearer",), ("beside",), ("alongside",), ("at",))
VISITS = {("stop", "by"): 2, ("stop", "off", "at"): 3, ("swing", "by"): 2, ("drop", "by"): 2, ("pop", "by"): 2,
          ("call", "in", "at"): 3}  # a visit is a trip: 'stop by the kitchen'


def visits(words: list[str]) -> tuple[list[str], list[str]]:
    """``words`` with every *stop by / swing by / drop by X* read as *go to X* (never 'stop')."""
    out, notes, i = [], [], 0
    while i < len(words):
        for phrase, n in VISITS.items():
            if tuple(words[i:i + n]) == phrase and words[i + n:i + n + 2] != ["the", "way"]:
                out += ["go", "to"]
                notes.append(f"read {' '.join(phrase)!r} as 'go to'")
                i += n
                break
        else:
            out.append(words[i])
            i += 1
    return out, notes


def go_near(words: list[str]) -> tuple[list[str], list[str]]:
    """``words`` with every *verb of going + near / next to / close to / beside* read as *verb + to*."""
    out, notes, i = [], [], 0
    while i < len(words):
        out.append(words[i])
        if words[i] in GOING:
            for near in NEAR:
                if tuple(words[i + 1:i + 1 + len(near)]) == near:
                    out.append("to")
                    notes.append(f"read {' '.join((words[i], *near))!r} as {words[i] + ' to'!r}")
                    i += len(near)
                    break
        i += 1
    return out, notes
