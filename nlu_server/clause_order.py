"""Clauses that say *when*: the order of a plan as it was asked, or a refusal (blind check 2).

The grammar reads two verb phrases with any adverb between them as a plan in the order they are
written: "go to the kitchen *after* you go to the office" became kitchen → office, "*before*
going to the lab, go to the office" lab → office, and "go to the kitchen *if* you go to the
office" both trips. The words that link the clauses decide the order, or make a condition the
robot cannot check; read before the accountant, they

- put the steps in the order asked: after / once / when / as soon as the other clause, the other
  clause first ("go to the kitchen after you go to the office" → "go to the office, then go to the
  kitchen"); before the other clause, this one first ("before going to the lab, go to the office" →
  "go to the office, then go to the lab"); a later clause that starts with "first" comes first
  ("go to the kitchen, first go to the office" → the office, then the kitchen);
- refuse a condition, a reason, a duration or a purpose between clauses ("if", "unless", "while",
  "until", "because", "so", …): ``unaccounted``, naming the word (the robot never drops it).

    in_order("go to the kitchen after you go to the office".split())
    # (['go', 'to', 'the', 'office', ',', 'then', 'go', 'to', 'the', 'kitchen'],
    #  ["read 'after you go to the office' as the first step"])
"""
from __future__ import annotations

from nlu_server import reasons as rs
from nlu_server.accountant import (
    AUX,
    GERUNDS,
    MOTION_VERBS,
    NAV_VERBS,
    STOP_VERBS,
    TRAILERS,
    UNSUPPORTED,
    WH,
    _strip_preamble,
)
from nlu_server.parser import ParseError

FIRST_THE_OTHER = frozenset({"after", "once", "when", "whenever"})  # the other clause happens first
AFTER_THE_OTHER = frozenset({"before"})  # this clause happens first
CONDITIONS = frozenset({"if", "unless", "while", "whilst", "until", "till", "because", "since", "although", "though",
                        "whereas", "whether", "so", "as", "lest"})
SUBJECTS = frozenset({"you", "u", "ya", "i", "we", "it", "they", "he", "she", "someone", "somebody", "there",
                      "you're", "you've", "you'll", "i'm", "we're", "it's", "there's"})
BACK_REFERENCES = frozenset({"there", "it", "here", "them", "that", "this"})  # 'once there', 'when you get there'
VERBS = NAV_VERBS | MOTION_VERBS | STOP_VERBS | frozenset(GERUNDS)
BREAKS = frozenset({",", "and", "but", "then"})
HEDGES = TRAILERS + tuple(tuple(h.split()) for h in ("if you could", "if u could", "if you would", "if you will",
                                                     "if you please", "if u can", "whenever you can"))
_ARTICLES = frozenset({"the", "a", "an"})


def _starts_clause(words: list[str]) -> bool:
    """Does a clause begin here: a subject ('you reach …') or a gerund ('going to …')?"""
    return bool(words) and (words[0] in SUBJECTS or words[0] in GERUNDS)


def _trailer(words: list[str]) -> bool:
    """'if you can', 'when you can', 'if possible': a hedge, not a condition."""
    return any(tuple(words[:len(t)]) == t and (len(words) == len(t) or words[len(t)] == ",") for t in HEDGES)


def _purpose(words: list[str]) -> bool:
    """'go to the office to see if there is a laptop': a purpose, refused as an action by the accountant."""
    return any(w == "to" and words[i + 1] in UNSUPPORTED and words[i + 1] not in NAV_VERBS
               for i, w in enumerate(words[:-1]))


def _as_step(words: list[str]) -> list[str]:
    """A subordinate clause as an imperative: 'you reach the office' → 'reach the office',
    'going to the lab' → 'go to the lab', 'the lab' → 'go to the lab'."""
    w = [x for x in words if x not in BREAKS] if words and words[-1] in BREAKS else list(words)
    while w and w[0] in SUBJECTS:
        w = w[1:]
    if w[:1] in (["have"], ["has"]):
        w = w[1:]
    if w and w[0] in GERUNDS:
        w = [GERUNDS[w[0]], *w[1:]]
    if w and w[0] in _ARTICLES:
        w = ["go", "to", *w]
    return w


def _strip_breaks(words: list[str]) -> list[str]:
    w = list(words)
    while w and w[-1] in BREAKS:
        w.pop()
    while w and w[0] in BREAKS:
        w = w[1:]
    return w


def _refuse(word: str, words: list[str]) -> ParseError:
    return ParseError(f"cannot account for {word!r} in {' '.join(words)!r}: the robot does not check conditions, "
                      f"wait for events or keep a reason; say the steps in order ('go to the office, then go to "
                      f"the kitchen'); {rs.CAN_DO}", rs.UNACCOUNTED, [word])


def _linked(words: list[str]) -> list[tuple[int, int, str]]:
    """(start, length, kind) of each word that links a clause: 'after', 'as soon as', 'if', …"""
    out = []
    k = 0
    while k < len(words):
        w = words[k]
        if words[k:k + 3] == ["as", "soon", "as"] and _starts_clause(words[k + 3:]):
            out.append((k, 3, "first_the_other"))
            k += 3
            continue
        if w in FIRST_THE_OTHER | AFTER_THE_OTHER | CONDITIONS and _starts_clause(words[k + 1:]) and \
                not _trailer(words[k:]) and not (k == 0 and w == "so"):  # 'so you go to …': a discourse 'so'
            kind = "first_the_other" if w in FIRST_THE_OTHER else "after_the_other" if w in AFTER_THE_OTHER \
                else "condition"
            out.append((k, 1, kind))
        k += 1
    return out


def in_order(words: list[str]) -> tuple[list[str], list[str]]:
    """``words`` with their clauses in the order asked (and a note), or a :class:`ParseError`
    for a condition; unchanged where no clause says when."""
    words = list(words)
    notes: list[str] = []
    if words and (words[0] in (WH - {"when"}) | AUX or words[0] == "when" and not _starts_clause(words[1:])):
        return words, notes  # a question ('where is the cup after you go to the kitchen'): never a trip
    links = _linked(words)
    for k, n, kind in links:
        if _purpose(words[:k]):
            return words, notes
        if kind == "condition":
            raise _refuse(words[k], words)
    if len(links) > 1:
        raise _refuse(words[links[1][0]], words)
    if links:
        k, n, kind = links[0]
        link = " ".join(words[k:k + n])
        if k == 0 or all(w in BREAKS for w in words[:k]):  # 'after you go to the office, go to the kitchen'
            rest = words[k + n:]
            if "," not in rest:
                raise _refuse(link, words)
            c = rest.index(",")
            sub, main = rest[:c], _strip_breaks(rest[c + 1:])
        else:  # 'go to the kitchen after you go to the office'
            main, sub = _strip_breaks(words[:k]), _strip_breaks(words[k + n:])
            if any(w in BREAKS for w in sub):  # 'X after you go to Y and then Z': which order?
                raise _refuse(link, words)
        step = _as_step(sub)
        if not main or not step or step[0] not in VERBS or BACK_REFERENCES & set(sub):  # 'once there, …'
            raise _refuse(link, words)
        pre = main[:len(main) - len(_strip_preamble(main))]  # 'can you …': stays in front
        main = main[len(pre):]
        if not main or main[0] in STOP_VERBS:  # 'stop once you reach the kitchen': not a trip there
            raise _refuse(link, words)
        first, then = (step, main) if kind == "first_the_other" else (main, step)
        which = "first" if kind == "first_the_other" else "second"
        notes.append(f"read {link + ' ' + ' '.join(sub)!r} as the {which} step")
        words = [*pre, *first, ",", "then", *then]
    return _first_clause_first(words, notes)


def _first_clause_first(words: list[str], notes: list[str]) -> tuple[list[str], list[str]]:
    """'go to the kitchen, first go to the office': the clause that says 'first' is the first step."""
    for k in range(1, len(words) - 1):
        if words[k] in ("first", "firstly") and words[k - 1] in BREAKS and \
                (words[k + 1] in VERBS or words[k + 1] in _ARTICLES or words[k + 1] in (",", "to")):
            j = k - 1
            while j > 0 and words[j - 1] in BREAKS:
                j -= 1
            rest = _strip_breaks(words[k + 1:])
            if any(w in BREAKS for w in rest):  # 'go to X, first go to Y, then Z': which order?
                raise _refuse(words[k], words)
            step = _as_step(["go", *rest] if rest[:1] == ["to"] else rest)
            before = _strip_breaks(words[:j])
            if not step or not before or step[0] not in VERBS:
                raise _refuse(words[k], words)
            notes.append(f"read {' '.join(words[k:])!r} as the first step")
            return [*step, ",", "then", *before], notes
    return words, notes
