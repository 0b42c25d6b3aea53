"""People's ways of asking for a trip that the grammar does not read, rewritten into the phrase it
does (third blind check). Each rewrite is one whose meaning is certain, and each leaves a note:

- **hedged requests**: "it would be great if you could go to X", "i'd appreciate it if you went to
  X" ask for the trip, they set no condition ("if" would otherwise be refused as one);
- **wanting the robot somewhere**: "i need you in the kitchen", "we want you at the lab", "i need you to
  be in the office" is "go to …";
- **robot jargon**: "set goal to the office", "set your destination as the lab" is "go to …";
- **texting**: "go 2 the office" ('2' between a verb of going and a goal is 'to'), "da" ('the'), "n"
  ('and' between words), "k" / "kk" ('ok', a filler at either end);
- **speech transcripts**: a spoken "period" (or "full stop" after a goal) at the very end is
  punctuation; a colour's homophone between a determiner and a noun is the colour ("the read cup",
  "the blew chair": a verb cannot stand there);
- **a request asked as a question**: "is it possible for you to go to X", "do you think you could …";
- **cancelling**: "never mind", "forget it" is "cancel" (a stop); "never mind, go to X" the new command;
- **sending the robot**: "send the robot / yourself to X" is "go to X" (sending a thing stays refused);
- **steps taken**: "take two steps back" is "move two steps back", "scoot forward" "move forward";
  "find me a chair" is "go to a chair";
- **a goal refused, then another**: "don't go to the lab, go to the office" is the office (the lab a
  goal it is not, as below);
- **a place after 'after' / 'before'**: "go to the lab after the kitchen" is "… after you go to the
  kitchen" (the kitchen first), "go to the office before the lab" the office first (places only);
- **goals alone in a row**: "lab then office", "kitchen, then storage" is a plan of those goals;
- **thanks at the end**: "…, thanks a lot", "thank you very much" is politeness;
- **one of several**: "go to one of the laptops" is going to a laptop, which one left to the robot
  (the documented policy for "the X": the nearest);
- **a relation without its article**: "the cup left of the laptop" is "the cup to the left of the laptop";
- **a goal replaced**: "go to the office instead" (the new goal replaces the old one, as every
  command does); "go to the office, not the lab" / "instead of the lab" / "rather than the lab" when
  what is excluded is a *place* or an object of another class than the goal's: it is not a goal.
  Where the exclusion could narrow the goal's own description ("the chair, not the red one") no model
  has a symbol for it: refused (``unsupported_word``), naming it.

    idioms("it would be great if you could go to the red chair".split())
    # (['go', 'to', 'the', 'red', 'chair'], ["read 'it would be great if you could' as a request"])
"""
from __future__ import annotations

from nlu_server import reasons as rs
from nlu_server.accountant import GERUNDS, MOTION_VERBS, NAV_VERBS, STOP_VERBS, UNSUPPORTED, VOCATIVES
from nlu_server.class_lexicon import ClassLexicon
from nlu_server.generator import COLOR_WORDS, PLACES
from nlu_server.parser import ParseError
from nlu_server.rewrites import class_at as _class_at
from nlu_server.rewrites import place_at as _place_at

COLOUR_WORDS = frozenset(w for names in COLOR_WORDS.values() for w in names)
PLACE_LABELS = {tuple(n): label for label, names in PLACES.items() for n in names}
DETERMINERS = frozenset({"the", "a", "an", "my", "your", "our", "this", "that"})
GOING = frozenset({"go", "drive", "head", "get", "come", "walk", "navigate", "travel", "proceed", "roll", "move",
                   "run", "hurry", "rush", "return"})
ASKABLE = NAV_VERBS | MOTION_VERBS | STOP_VERBS | frozenset(UNSUPPORTED)  # verbs a request may ask

# --- hedged requests: '<hedge> if you could <request>' is the request ---------------------------
_PRAISE = ("great", "nice", "lovely", "good", "helpful", "awesome", "wonderful", "perfect", "cool", "brilliant",
           "fantastic", "amazing", "fine", "handy", "super")
_HEDGE_HEADS = tuple(tuple(h.split()) for h in (
    [f"it would be {p}" for p in _PRAISE] + [f"it'd be {p}" for p in _PRAISE] +
    [f"that would be {p}" for p in _PRAISE] + [f"would be {p}" for p in _PRAISE] + [
        "i would appreciate it", "i'd appreciate it", "i would really appreciate it", "i'd really appreciate it",
        "i would be grateful", "i'd be grateful", "i would love it", "i'd love it", "i would like it",
        "i'd like it"]))
_HEDGE_IFS = tuple(tuple(h.split()) for h in ("if you could please", "if you would please", "if you could",
                                              "if you would", "if you can", "if you", "if u could", "if u"))
_ASKS = tuple(tuple(h.split()) for h in (  # a request asked as a question: 'is it possible for you to go to …'
    "is it possible for you to", "would it be possible for you to", "would it be possible to", "is it possible to",
    "is there any way you could", "is there any chance you could", "do you think you could", "do you think you can",
    "any chance you could", "any chance you can", "what i need is for you to", "what i want is for you to",
    "all i need is for you to", "i need for you to", "what i'd like is for you to",
    "when you get a chance could you", "when you get a chance", "when you get a chance can you",
    "when you have a moment could you", "when you have a moment", "whenever you get a chance", "mind", "do you mind"))
_PAST = {"went": "go", "drove": "drive", "headed": "head", "came": "come", "walked": "walk",
         "moved": "move", "navigated": "navigate", "turned": "turn", "stopped": "stop", "backed": "back"}


_OPENERS = frozenset(h[0] for h in (*_ASKS, *_HEDGE_HEADS)) | {"if"}


def _hedged(words: list[str], notes: list[str]) -> list[str]:
    lead = 0
    while lead < len(words) and words[lead] in _FILLERS | {"so", "well", "hmm", "um", "uh"}:
        lead += 1  # 'okay so what i need is for you to …'
    if lead:
        rest = _hedged(words[lead:], notes)
        return rest if rest != words[lead:] else words
    if not words or words[0] not in _OPENERS:
        return words
    for ask in _ASKS:
        rest = [x for x in words[len(ask):len(ask) + 1] if x != ","] or words[len(ask) + 1:len(ask) + 2]
        if tuple(words[:len(ask)]) == ask and rest and (rest[0] in ASKABLE or rest[0] in GERUNDS) and \
                (ask not in (("mind",), ("do", "you", "mind")) or rest[0] in GERUNDS):
            notes.append(f"read {' '.join(ask)!r} as a request")
            after = [x for x in words[len(ask):]]
            after = after[1:] if after[:1] == [","] else after
            return [GERUNDS.get(after[0], after[0]), *after[1:]]
    for tail in _HEDGE_IFS[:4]:  # 'if you could go to the kitchen (that would be great)': the request alone
        rest = words[len(tail):]
        if tuple(words[:len(tail)]) == tail and rest and rest[0] in ASKABLE and \
                not set(rest) & {",", "then", "and", "if", "when", "so"}:
            notes.append(f"read {' '.join(tail)!r} as a request")
            return rest
    for head in _HEDGE_HEADS:
        if tuple(words[:len(head)]) != head:
            continue
        k = len(head) + (words[len(head):len(head) + 1] == [","])
        for tail in _HEDGE_IFS:
            if tuple(words[k:k + len(tail)]) == tail and len(words) > k + len(tail):
                rest = words[k + len(tail):]
                rest = [_PAST.get(rest[0], rest[0]), *rest[1:]]
                notes.append(f"read {' '.join(words[:k + len(tail)])!r} as a request")
                return rest
    return words


# --- 'i need you in the kitchen': go there ---------------------------------------------------------
_WANTERS = tuple(tuple(h.split()) for h in ("i need you", "we need you", "i want you", "we want you",
                                            "i'd like you", "i would like you", "i need the robot",
                                            "i want the robot"))
_IN = tuple((*be, *p) for be in ((), ("to", "be")) for p in (("over", "in"), ("over", "at"), ("in",), ("at",),
                                                               ("down", "in"), ("up", "in")))


def _wanted_somewhere(words: list[str], notes: list[str]) -> list[str]:
    for who in _WANTERS:
        if tuple(words[:len(who)]) != who:
            continue
        for prep in _IN:
            k = len(who) + len(prep)
            if tuple(words[len(who):k]) == prep and words[k:k + 1] and words[k] in DETERMINERS:
                notes.append(f"read {' '.join(words[:k])!r} as 'go to'")
                return ["go", "to", *words[k:]]
    return words


# --- whole phrases: 'never mind', 'take two steps back', 'find me a chair' -------------------------
_CANCELS = tuple(tuple(c.split()) for c in ("never mind", "nevermind", "forget it", "forget that",
                                            "forget about it"))
_FILLERS = frozenset({"oh", "ok", "okay", "robot", "please", "pls", "hey", ",", "then", "actually", "just"})
STEPS = frozenset({"step", "steps"})
SCOOTS = frozenset({"scoot", "creep", "shuffle", "budge"})


_THINKING = tuple(tuple(t.split()) for t in ("let me think", "let me see", "let's see", "lets see", "let me think about it"))
_FAVOURS = tuple(tuple(t.split()) for t in ("be a dear and", "be a sweetheart and", "be a love and", "do me a favour and",
                                            "do me a favor and", "be so good as to", "be a good robot and"))


_ASKERS = frozenset({"can", "could", "would", "will", "you", "u", "please", "pls", "just"})


def _go_ahead(words: list[str], notes: list[str]) -> list[str]:
    """'go ahead and turn left': a preamble, never a move forward first ('go ahead and then …' is one); so
    are thinking aloud ('hmm let me think, ok, go to …') and asking a favour ('be a dear and go to …')."""
    for i in range(len(words)):
        if not all(x in _FILLERS | VOCATIVES | {"hmm", "um", "uh", "well"} for x in words[:i]):
            break
        for t in _THINKING + _FAVOURS:
            if tuple(words[i:i + len(t)]) == t and len(words) > i + len(t) + 1 and (t in _FAVOURS or
                                                                                    words[i + len(t)] == ","):
                notes.append(f"read {' '.join(t)!r} as a preamble")
                return _go_ahead(words[i + len(t):], notes)
    for i in range(len(words) - 3):
        if words[i:i + 3] in (["go", "ahead", "and"], ["go", "on", "and"]) and words[i + 3] != "then" and \
                all(x in _FILLERS | VOCATIVES | _ASKERS for x in words[:i]):  # ('can you go ahead and …')
            notes.append(f"read {' '.join(words[i:i + 3])!r} as a preamble")
            return words[:i] + words[i + 3:]
    return words


def _phrases(words: list[str], notes: list[str]) -> list[str]:
    core = [w for w in words if w not in _FILLERS]
    if tuple(core) in _CANCELS:  # 'never mind': cancel what it was asked
        notes.append(f"read {' '.join(core)!r} as 'cancel'")
        return ["cancel"]
    for c in _CANCELS:  # 'never mind, go to the lab': the new command
        if tuple(words[:len(c)]) == c and words[len(c):len(c) + 1] == [","] and len(words) > len(c) + 1:
            notes.append(f"read {' '.join(c)!r} as dropping what came before")
            words = words[len(c) + 1:]
            break
    w = list(words)
    for i in range(len(w) - 1):  # 'scoot forward a little': a move
        if w[i] in SCOOTS and w[i + 1] in ("forward", "forwards", "ahead", "back", "backward", "backwards") and \
                (i == 0 or w[i - 1] in _FILLERS | {"you", "and", "then"}):
            notes.append(f"read {w[i]!r} as 'move'")
            w[i] = "move"
    for i in range(len(w) - 2):  # 'send the robot to the lab': go there (sending a thing is not this)
        n = 2 if w[i + 1] == "yourself" else 3 if w[i + 1:i + 3] in (["the", "robot"], ["the", "husky"]) else 0
        if w[i] == "send" and n and w[i + n:i + n + 1] in (["to"], ["over"], ["into"]):
            notes.append(f"read {' '.join(w[i:i + n])!r} as 'go'")
            w[i:i + n] = ["go"]
            break
    for i in range(len(w) - 2):  # 'keep going to the lab': go to the lab
        if w[i] == "keep" and w[i + 1] in ("going", "heading", "driving", "moving") and \
                w[i + 2] in ("to", "towards", "toward", "into"):
            notes.append(f"read {' '.join(w[i:i + 2])!r} as {w[i + 1][:-3]!r}")
            w[i:i + 2] = [{"going": "go", "heading": "head", "driving": "drive", "moving": "move"}[w[i + 1]]]
            break
    for i in range(len(w) - 2):
        if w[i] == "take" and (w[i + 1] in STEPS or w[i + 2] in STEPS or w[i + 1:i + 4] in (["a", "couple", "of"],
                                                                                           ["a", "few", "steps"])):
            # 'take two steps back': a move of steps
            notes.append(f"read {' '.join(w[i:i + 2])!r} as 'move {w[i + 1]}'")
            w[i] = "move"
            break
    for i in range(len(w) - 1):  # 'find me a chair' (the parser reads 'a' as 'to'): going to one
        if "where" in w or (i and w[i - 1] in ("i", "we", "they", "to")):
            break  # 'where would i find a laptop': a question
        if w[i] == "find" and w[i + 1:i + 3] in (["me", "a"], ["us", "a"], ["me", "an"], ["us", "an"]):
            notes.append(f"read {' '.join(w[i:i + 2])!r} as 'go to'")
            w[i:i + 2] = ["go", "to"]
            break
        if w[i] == "find" and w[i + 1] in ("a", "an"):
            notes.append("read 'find' as 'go to'")
            w[i:i + 1] = ["go", "to"]
            break
    return w


# --- 'don't go to the lab, go to the office': the goal is the office --------------------------------
_NEGATIONS = (("don't",), ("do", "not"), ("dont",), ("never",))


def _not_this_but_that(words: list[str], notes: list[str], lexicon: ClassLexicon) -> list[str]:
    """'not the kitchen, the lab': the lab (when it is another goal)."""
    if words[:1] != ["not"] or "," not in words:
        return words
    cut = words.index(",")
    excluded, rest = words[1:cut], [x for x in words[cut + 1:] if x != "but"]
    if rest[:1] in (["the"], ["a"], ["an"]) and _goal_end(excluded, lexicon) and _goal_end(rest, lexicon) and \
            _other_goal(rest, excluded, lexicon):
        notes.append(f"read {' '.join(words[:cut])!r} as a goal it is not (left out)")
        return ["go", "to", *rest]
    return words


def _negated_then_goal(words: list[str], notes: list[str], lexicon: ClassLexicon) -> list[str]:
    for neg in _NEGATIONS:
        if tuple(words[:len(neg)]) != neg or words[len(neg):len(neg) + 1] == [] or words[len(neg)] not in GOING:
            continue
        cut = next((j for j, x in enumerate(words) if x in (",", "but", ";")), None)
        if cut is None:
            return words
        rest = words[cut:]
        while rest and rest[0] in (",", "but", ";", "instead", "just", "please"):
            rest = rest[1:]
        if not rest or rest[0] not in GOING or "to" not in rest[:3]:
            return words
        excluded = [x for x in words[len(neg) + 1:cut] if x not in ("to", "into", "in")]
        if rest[-1:] == ["instead"]:
            rest = rest[:-1]
        if _goal_end(excluded, lexicon) and _goal_end(rest, lexicon) and _other_goal(rest, excluded, lexicon):
            notes.append(f"read {' '.join(words[:cut])!r} as a goal it is not (left out)")
            return rest
    return words


# --- 'set goal to the office' --------------------------------------------------------------------
_GOAL_NOUNS = frozenset({"goal", "destination", "target", "waypoint", "navigation goal", "nav goal"})


def _set_goal(words: list[str], notes: list[str]) -> list[str]:
    for i in range(1, len(words) - 1):  # 'proceed to waypoint lab': the place
        if words[i] == "waypoint" and words[i - 1] in ("to", "towards") and _place_at(words, i + 1) == len(words) - i - 1:
            notes.append(f"read 'waypoint {' '.join(words[i + 1:])}' as the {' '.join(words[i + 1:])}")
            return [*words[:i], "the", *words[i + 1:]]
    if words[:1] != ["set"]:
        return words
    k = 1 + (words[1:2] in (["the"], ["your"], ["a"], ["my"], ["new"]))
    k += words[k:k + 1] == ["new"]
    n = 2 if " ".join(words[k:k + 2]) in _GOAL_NOUNS else 1 if words[k:k + 1] and words[k] in _GOAL_NOUNS else 0
    if n and words[k + n:k + n + 1] in (["to"], ["as"], [":"], ["for"]) and len(words) > k + n + 1:
        notes.append(f"read {' '.join(words[:k + n + 1])!r} as 'go to'")
        return ["go", "to", *words[k + n + 1:]]
    return words


# --- texting and speech ----------------------------------------------------------------------------
HOMOPHONES = {"read": "red", "blew": "blue"}  # colours' homophones a transcript writes


def _texting(words: list[str], notes: list[str], lexicon: ClassLexicon) -> list[str]:
    out: list[str] = []
    for i, w in enumerate(words):
        nxt = words[i + 1] if i + 1 < len(words) else None
        new = w
        if w == "2" and out and out[-1] in GOING and nxt is not None and (nxt in DETERMINERS | {"da"} or
                                                                          _place_at(words, i + 1)):
            new = "to"
        elif w == "da" and nxt is not None and out:
            new = "the"
        elif w == "n" and out and nxt is not None and out[-1] != ",":
            new = "and"
        elif w == "cn" and nxt in ("u", "you"):
            new = "can"
        elif w in ("k", "kk") and (i == 0 or nxt is None):
            new = "ok"
        elif w in HOMOPHONES and out and out[-1] in DETERMINERS and nxt is not None and _class_at(words, i + 1, lexicon):
            new = HOMOPHONES[w]
        if new != w:
            notes.append(f"read {w!r} as {new!r}")
        out.append(new)
    return out


SPOKEN_ENDS = (("period",), ("full", "stop"), ("exclamation", "mark"), ("exclamation", "point"))
PRAISE_ENDS = tuple((*opener, p) for opener in (("that", "would", "be"), ("that'd", "be"), ("would", "be"),
                                                ("it", "would", "be"), ("it'd", "be")) for p in _PRAISE) + \
    tuple(tuple(t.split()) for t in ("if you would", "if you could", "if you wouldn't mind", "if that's ok",
                                     "if that's okay", "if you please", "if you would be so kind"))
THANKS = tuple(tuple(t.split()) for t in (
    "thanks a lot", "thanks a bunch", "thanks a million", "thanks so much", "thanks very much", "thank you so much",
    "thank you very much", "thank you kindly", "many thanks", "much appreciated", "cheers", "ta", "thanks",
    "thank you", "thx", "ty"))


def _ends(words: list[str], notes: list[str], lexicon: ClassLexicon) -> list[str]:
    w = list(words)
    changed = True
    while changed and len(w) > 2:
        changed = False
        for end in SPOKEN_ENDS:
            said = w[-len(end):]
            if tuple(said) == end and w[-len(end) - 1] not in DETERMINERS and \
                    (end == ("period",) or _goal_end(w[:-len(end)], lexicon)):
                notes.append(f"read the spoken {' '.join(end)!r} as the end of the sentence")
                w = w[:-len(end)]
                changed = True
                break
        for end in PRAISE_ENDS:  # 'go to the kitchen, that would be great', '… if you would'
            if tuple(w[-len(end):]) == end and len(w) > len(end) + 1:
                notes.append(f"left out {' '.join(end)!r} (politeness)")
                w = w[:-len(end)]
                while w and w[-1] in (",", "please"):
                    w.pop()
                changed = True
                break
        for end in THANKS:
            if tuple(w[-len(end):]) == end and len(w) > len(end) + 1 and w[-len(end) - 1] not in ("say", "to"):
                if len(end) > 1 or end[0] in ("cheers", "ta"):
                    notes.append(f"left out {' '.join(end)!r} (politeness)")
                w = w[:-len(end)]
                while w and w[-1] == ",":
                    w.pop()
                changed = True
                break
    return w


def _goal_end(words: list[str], lexicon: ClassLexicon) -> bool:
    """Do ``words`` end in a class name ('the red cup') or a place ('the kitchen')?"""
    return any(_class_at(words, i, lexicon) == len(words) - i or _place_at(words, i) == len(words) - i
               for i in range(max(0, len(words) - 3), len(words)))


# --- 'one of the laptops', 'the cup left of the laptop' --------------------------------------------
def _one_of(words: list[str], notes: list[str]) -> list[str]:
    out, i = [], 0
    while i < len(words):
        if words[i:i + 3] in (["one", "of", "the"], ["any", "of", "the"]) and out and out[-1] in ("to", "towards",
                                                                                               "toward", "find", "reach"):
            notes.append(f"read {' '.join(words[i:i + 3])!r} as 'the' (any one of them: the nearest)")
            out.append("the")
            i += 3
            continue
        out.append(words[i])
        i += 1
    return out


def _side_of(words: list[str], notes: list[str], lexicon: ClassLexicon) -> list[str]:
    out = []
    for i, w in enumerate(words):
        if w in ("left", "right") and words[i + 1:i + 2] == ["of"] and \
                any(end == i for _, end, _, _ in lexicon.find(words[:i])):  # after a thing: 'the cup left of …'
            notes.append(f"read {w + ' of'!r} as {'to the ' + w + ' of'!r}")
            out += ["to", "the"]
        out.append(w)
    return out


# --- 'go to the office instead', 'go to the office, not the lab' -----------------------------------
_EXCLUDERS = ((",", "not"), ("not",), ("instead", "of"), ("rather", "than"), (",", "instead", "of"),
              (",", "rather", "than"), ("and", "not"), (",", "and", "not"))


def _replaced_goal(words: list[str], notes: list[str], lexicon: ClassLexicon) -> list[str]:
    w = list(words)
    if len(w) > 2 and w[-1] == "instead" and _goal_end(w[:-1] if w[-2] != "," else w[:-2], lexicon):
        notes.append("read 'instead': the new goal replaces the old one")
        w = w[:-2] if w[-2] == "," else w[:-1]
    for ex in _EXCLUDERS:
        for k in range(1, len(w) - len(ex)):
            if tuple(w[k:k + len(ex)]) != ex:
                continue
            before = w[:k]
            end = next((j for j in range(k + len(ex), len(w)) if w[j] in (",", "and", "then", "but")), len(w))
            excluded = w[k + len(ex):end]
            if excluded[:2] in (["going", "to"], ["driving", "to"], ["heading", "to"]):
                excluded = excluded[1:]  # 'instead of going to the lab'
            if excluded[:1] in (["to"], ["into"]):
                excluded = excluded[1:]
            while excluded and excluded[-1] in ("please", "now", "thanks", "pls", "plz"):
                excluded = excluded[:-1]
            if not _goal_end(before, lexicon) or excluded[:1] not in (["the"], ["a"], ["an"]):
                continue
            said = " ".join(x for x in w[k:end] if x != ",")
            if not (_goal_end(excluded, lexicon) and _other_goal(before, excluded, lexicon)):  # 'the chair, not the red one': it narrows the goal
                raise ParseError(f"cannot account for {said!r}: the robot cannot leave things out of its goal (it would "
                                 f"narrow or contradict it); say which one to go to (a colour, a place, 'the "
                                 f"nearest …'); {rs.CAN_DO}",
                                 rs.UNSUPPORTED_WORD, [said])
            notes.append(f"read {said!r} as a goal it is not (left out)")
            return before + w[end:]
    return w


def _places(words: list[str]) -> set[str]:
    """The site places (labels) a word sequence names ('the lab' → {'laboratory'})."""
    out, i = set(), 0
    while i < len(words):
        n = _place_at(words, i)
        if n:
            out.add(PLACE_LABELS[tuple(words[i:i + n])])
        i += n or 1
    return out


def _other_goal(before: list[str], excluded: list[str], lexicon: ClassLexicon) -> bool:
    """Is ``excluded`` another goal than ``before``'s: a place ``before`` does not name, or an object of
    another class than every class ``before`` names (never the same place or class: 'the chair, not
    the red one', 'don't go to the kitchen, go to the kitchen')?"""
    ours_p, theirs_p = _places(before), _places(excluded)
    theirs = {c for _, _, c, _ in lexicon.find(excluded)}
    ours = {c for _, _, c, _ in lexicon.find(before)}
    if theirs_p & ours_p or theirs & ours:
        return False
    if theirs_p:
        return bool(ours_p or ours)
    return bool(theirs) and bool(ours or ours_p)


def _after_a_place(words: list[str], notes: list[str]) -> list[str]:
    """'go to the lab after the kitchen', 'go to the office before the lab': a place after 'after' /
    'before' with a trip to another place is a step (the clause-order reading then orders the plan).
    Only places: 'the chair after the red cup' may be a chair beyond it."""
    for k, w in enumerate(words):
        if w not in ("after", "before") or words[k + 1:k + 2] != ["the"] or not _place_at(words, k + 2):
            continue
        end = k + 2 + _place_at(words, k + 2)
        if words[end:end + 1] not in ([], [","], ["go"], ["head"], ["drive"], ["please"], ["now"], ["pls"]):
            continue
        other = words[:k] if k else words[end:]
        if not any(x in GOING for x in other) or not _places(other):
            continue
        notes.append(f"read {' '.join(words[k:end])!r} as {' '.join([w, 'you', 'go', 'to', *words[k + 1:end]])!r}")
        tail = words[end:]
        if k == 0 and tail[:1] != [","]:
            tail = [",", *tail]
        return words[:k] + [w, "you", "go", "to"] + words[k + 1:end] + tail
    return words


_LINKS = frozenset({"then", "and", ","})


def _bare_goals(words: list[str], notes: list[str], lexicon: ClassLexicon) -> list[str]:
    """'lab then office', 'kitchen, then storage', 'first the lab, then the office': goals alone, one after
    another (a plan)."""
    said = words
    if words[:1] == ["first"] and "then" in words:
        words = words[2:] if words[1:2] == [","] else words[1:]
    segments, cur = [], []
    for w in words:
        if w in _LINKS:
            if cur:
                segments.append(cur)
            cur = []
        else:
            cur.append(w)
    segments.append(cur)
    if len(segments) < 2 or "then" not in words or any(not seg for seg in segments):
        return said
    segments = [seg[:-1] if len(seg) > 1 and seg[-1] in ("please", "now", "pls", "plz") else seg for seg in segments]
    for seg in segments:
        body = seg[1:] if seg[0] == "the" else seg
        if body[:1] and body[0] in COLOUR_WORDS and _class_at(body, 1, lexicon) == len(body) - 1:
            continue  # 'red cup then blue cup'
        if not (_place_at(body, 0) == len(body) or _class_at(body, 0, lexicon) == len(body)):
            return said
    out: list[str] = []
    for seg in segments:
        out += (["then"] if out else []) + ["go", "to"] + ([] if seg[0] == "the" else ["the"]) + seg
    notes.append(f"read {' '.join(words)!r} as a plan: {' '.join(out)!r}")
    return out


def _after_that(words: list[str], notes: list[str]) -> list[str]:
    """'go to the office after that come back here': 'after that' between two clauses is 'then'."""
    for i in range(1, len(words) - 1):
        n = 2 if words[i:i + 2] == ["after", "that"] else 1 if words[i] == "afterwards" else 0
        if n and words[i - 1] != "," and words[i + n:i + n + 1] and words[i + n] in ASKABLE:
            notes.append(f"read {' '.join(words[i:i + n])!r} as ', then'")
            return words[:i] + [",", "then"] + words[i + n:]
    return words


def _then_a_place(words: list[str], notes: list[str]) -> list[str]:
    """'go to the red cup, then lab': the later goal is a trip too ('then lab' alone was read as the only goal)."""
    out = []
    for i, w in enumerate(words):
        out.append(w)
        n = _place_at(words, i + 1) if w == "then" else 0
        if n and any(x in GOING for x in words[:i]) and i + 1 + n == len(words) or \
                n and words[i + 1 + n:i + 2 + n] in ([","], ["and"], ["then"]):
            notes.append(f"read 'then {' '.join(words[i + 1:i + 1 + n])}' as 'then go to the …'")
            out += ["go", "to", "the"]
    return out


def _elliptic_turns(words: list[str], notes: list[str]) -> list[str]:
    """'turn left 90 then right 90': the later side is a turn too."""
    out = []
    for i, w in enumerate(words):
        if w in ("left", "right") and out and out[-1] in ("then", "and", ",") and "turn" in out and \
                not set(out[out.index("turn"):]) & {"to", "go", "move", "drive", "towards"}:
            notes.append(f"read {w!r} after a turn as 'turn {w}'")
            out.append("turn")
        out.append(w)
    return out


def idioms(words: list[str], lexicon: ClassLexicon | None = None) -> tuple[list[str], list[str]]:
    """``words`` with each idiom above read as the phrase the grammar knows, and a note for each."""
    lexicon = lexicon or ClassLexicon.load()
    notes: list[str] = []
    w = _go_ahead(_texting(list(words), notes, lexicon), notes)
    w = _ends(w, notes, lexicon)
    for step in (_hedged, _wanted_somewhere, _set_goal, _one_of, _phrases):
        w = step(w, notes)
    w = _not_this_but_that(_negated_then_goal(w, notes, lexicon), notes, lexicon)
    w = _after_a_place(w, notes)
    w = _bare_goals(_elliptic_turns(w, notes), notes, lexicon)
    w = _then_a_place(_after_that(w, notes), notes)
    w = _side_of(w, notes, lexicon)
    w = _replaced_goal(w, notes, lexicon)
    return w, notes
