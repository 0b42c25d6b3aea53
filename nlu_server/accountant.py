"""The instruction accountant: what each part of a sentence asks for, before any DCG grounds it (issue 27).

The DCGs ground trips to objects and places, plans of such trips and ``stop``; a parser that
reads every sentence as one of those turns "bring me the red mug" into a trip to the red cup,
"look for daniel" into ``stop`` and "where is the umbrella" into a drive. The accountant
reads the (spell-checked) words first, clause by clause ("go to the kitchen *and* grab the
plate"), and decides what the sentence is:

- a **question** or a **statement** ("where is the red umbrella", "the cup is in the kitchen",
  "thank you"): never a command. A where-question keeps its object description, so that it can be
  answered from the world model without moving;
- an **egocentric motion** ("go forward 2 m", "back up", "turn left 45 degrees", "turn around"):
  a :class:`Motion` within :data:`MAX_MOVE_M` / :data:`MAX_TURN_DEG`, refused past them;
- a **trip** (or plan of trips, or stop) for the parser and the DCGs, when every clause starts
  with a verb of going (or continues one: "and then to the lab") or names its goal alone;
- otherwise a refusal of the **whole** instruction with a reason code (:mod:`nlu_server.reasons`)
  that names what the robot cannot do: an action (``unsupported_action``: "I cannot bring
  things; I can go to places and objects, …"), a person as the goal (``person_goal``), a motion
  past its bounds (``out_of_bounds``), words that fit nothing (``unaccounted``).

Speed words are honoured when they slow the robot ("slowly": :data:`SLOW`) and named as
ignored otherwise ("quickly": the robot has one cruise speed).

    acc = account(["please", "go", "forward", "two", "meters", "slowly"])
    acc.kind, acc.motions, acc.speed        # 'motion', [Motion('move', 2.0, …)], 0.5
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

from nlu_server import reasons as rs
from nlu_server.parser import ParseError
from nlu_server.spelling import is_english
from shared.messages import MOTION_MAX_DEG, MOTION_MAX_M

MAX_MOVE_M = MOTION_MAX_M  # one egocentric move at most (a longer trip: name a place or an object)
MAX_TURN_DEG = MOTION_MAX_DEG
DEFAULT_FORWARD_M = 1.0
DEFAULT_BACK_M = 0.5
A_BIT_M, A_BIT_DEG = 0.5, 15.0  # "a bit", "a little"
SLOW = 0.5  # fraction of the cruise speed for "slowly", "carefully"

# --- words ----------------------------------------------------------------------------------
STOP_VERBS = frozenset({"stop", "cancel", "halt", "abort", "freeze"})
STOP_TAIL = frozenset({"now", "please", "right", "there", "here", "immediately", "moving", "driving", "going",
                       "that", "it", "this", "robot", "the", "command", "everything", "all", "thanks", "thank",
                       "you", "at", "once", "straight", "away", "current", "task", "order", "instruction",
                       "plan", "last", "previous", "what", "are", "doing", "motion", "navigation", "stop",
                       "husky", "your", "trip", "drive", "asap", "quick", "whatever", "mission", "job", "route",
                       "operation", "movement", "goal", "abort", "halt", "cancel", "freeze"})  # ('abort abort')
NAV_VERBS = frozenset({"go", "navigate", "drive", "head", "proceed", "travel", "visit", "approach", "reach", "find",
                       "walk", "roll", "return", "come", "move", "get", "bring", "take", "guide", "lead", "show",
                       "enter", "run", "hurry", "rush", "make", "continue"})
MOTION_VERBS = frozenset({"turn", "rotate", "spin", "back", "reverse", "step", "pivot"})
# verbs of going that need a particle to be a trip: "move to", "get to", "take me to", "make your way"
_TRIP_AFTER = {"move": {"to", "towards", "toward", "into", "over", "on", "onto", "up", "closer", "back"},
               "get": {"to", "towards", "toward", "over", "into", "back", "yourself", "going", "me", "us"},
               "bring": {"me", "us"}, "take": {"me", "us"}, "guide": {"me", "us", "the"}, "lead": {"me", "us", "the"},
               "show": {"me", "us"}, "make": {"your", "a"}, "come": {"to", "towards", "toward", "over", "into", "back"},
               "return": {"to", "towards", "toward", "back", "into"}, "continue": {"to", "on", "towards", "toward"}}
DIRECTIONAL = frozenset({"to", "towards", "toward", "into", "onto"})
_FETCH = frozenset({"get", "bring", "take", "show", "make"})  # verbs of going that, after 'to', are fetching
ROUND_TRIP = frozenset({"back", "again", "here", "home", "please", "now", "afterwards", "after", "that", "right",
                        "away", "then", "too", "thanks", "soon", "quickly", "asap", "later", "straight", "once", "over"})
PERSONS = frozenset({"me", "us", "him", "her", "them", "you", "here", "back", "mom", "mum", "dad", "everyone", "somebody",
                     "someone", "anybody", "anyone"})  # (a detector's 'person' class is an object word)
# what the robot cannot do: the head verb (and particle) → what it would be asked to do
UNSUPPORTED: dict[str, str] = {
    "bring": "bring things", "take": "take or carry things", "carry": "carry things", "fetch": "fetch things",
    "grab": "grab things", "pick": "pick things up", "get": "get (fetch) things", "put": "put things anywhere",
    "place": "place things", "set": "set things down", "drop": "drop things", "leave": "leave things or places",
    "give": "give things", "hand": "hand things over", "pass": "pass things", "throw": "throw things",
    "toss": "throw things", "push": "push things", "pull": "pull things", "lift": "lift things",
    "hold": "hold things", "open": "open things", "close": "close things", "shut": "shut things",
    "lock": "lock things", "unlock": "unlock things", "switch": "switch things on or off",
    "press": "press buttons", "clean": "clean", "wipe": "wipe things", "wash": "wash things", "tidy": "tidy up",
    "vacuum": "vacuum", "sweep": "sweep", "mop": "mop", "dust": "dust", "empty": "empty things",
    "fill": "fill things", "pour": "pour", "water": "water plants", "cook": "cook", "make": "make things",
    "prepare": "prepare things", "heat": "heat things", "charge": "charge things", "plug": "plug things in",
    "unplug": "unplug things", "look": "look at things", "inspect": "inspect things",
    "check": "check things", "examine": "examine things", "see": "look at things", "watch": "watch things",
    "observe": "observe things", "scan": "scan things", "search": "search places", "explore": "explore",
    "patrol": "patrol", "photograph": "take pictures", "film": "film", "record": "record", "count": "count things",
    "measure": "measure things", "follow": "follow people or things", "chase": "chase things",
    "track": "track things", "accompany": "accompany people", "meet": "meet people", "greet": "greet people",
    "wave": "wave", "tell": "tell things", "say": "speak", "call": "call people", "ask": "ask people",
    "remind": "remind people", "play": "play", "sing": "sing", "dance": "dance", "sit": "sit", "lie": "lie down",
    "jump": "jump", "climb": "climb", "wake": "wake people", "feed": "feed anyone", "help": "help with that",
    "assist": "assist with that", "deliver": "deliver things", "move": "move things",
    "remove": "remove things", "replace": "replace things", "fix": "fix things", "repair": "repair things",
    "knock": "knock", "kick": "kick things", "hit": "hit things", "touch": "touch things", "point": "point at things",
    "show": "show things", "stack": "stack things", "sort": "sort things", "arrange": "arrange things",
    "organise": "organise things", "organize": "organize things", "fold": "fold things", "hang": "hang things",
    "wait": "wait (to stop, say 'stop')", "stay": "stay anywhere (to stop, say 'stop')",
    "park": "park", "dock": "dock", "avoid": "avoid things", "escape": "escape", "exit": "leave places",
    "guard": "guard things", "protect": "protect things", "monitor": "monitor things", "print": "print",
    "email": "send messages", "text": "send messages", "order": "order things", "buy": "buy things",
    "return": "return things", "face": "turn to face things", "listen": "listen", "speak": "speak",
    "sniff": "smell", "smell": "smell", "taste": "taste", "eat": "eat", "drink": "drink", "kill": "kill",
    "destroy": "destroy things", "break": "break things", "attack": "attack", "hide": "hide", "recharge": "recharge",
    "locate": "locate things", "identify": "identify things", "describe": "describe things", "read": "read",
    "write": "write", "draw": "draw", "dispose": "dispose of things", "throwaway": "throw things away",
    "stir": "stir", "serve": "serve things", "sniffing": "smell", "circle": "circle things",
    "orbit": "circle things", "keep": "keep things", "turn": "turn things",
}
# particles that make a different action of a verb of going: "come with me", "move away from"
_PARTICLE_ACTIONS = {("come", "with"): "come with anyone", ("go", "with"): "go with anyone",
                     ("move", "away"): "move away from things", ("go", "away"): "go away from things",
                     ("get", "away"): "move away from things", ("drive", "away"): "drive away from things",
                     ("back", "away"): "back away from things", ("turn", "on"): "turn things on",
                     ("turn", "off"): "turn things off", ("go", "around"): "go around things",
                     ("drive", "around"): "drive around things", ("walk", "around"): "walk around things",
                     ("move", "around"): "move around things", ("go", "past"): "go past things",
                     ("drive", "past"): "drive past things", ("go", "through"): "go through things",
                     ("go", "out"): "go out", ("go", "outside"): "go outside", ("go", "up"): "go up stairs",
                     ("go", "down"): "go down stairs", ("go", "upstairs"): "go upstairs",
                     ("go", "downstairs"): "go downstairs", ("take", "a"): "take pictures or things",
                     ("come", "and"): "come and do things", ("hold", "on"): "wait (to stop, say 'stop')",
                     ("hold", "up"): "wait (to stop, say 'stop')", ("hold", "it"): "wait (to stop, say 'stop')",
                     ("hang", "on"): "wait (to stop, say 'stop')",
                     ("get", "out"): "leave places (say where to go instead)"}
WH = frozenset({"where", "where's", "what", "what's", "which", "who", "who's", "whose", "how", "how's", "why",
                "when", "whom"})
AUX = frozenset({"is", "are", "was", "were", "do", "does", "did", "have", "has", "had", "am", "isn't", "aren't",
                 "shall", "should"})
MODAL_YOU = frozenset({"can", "could", "would", "will", "won't"})
QUESTION_VERBS = frozenset({"see", "hear", "tell", "know", "remember", "find", "spot", "show"})
SUBJECTS = frozenset({"i", "i'm", "i've", "i'd", "i'll", "we", "we're", "it", "it's", "this", "that's", "there",
                      "there's", "here's", "he", "she", "he's", "she's", "they", "they're", "my", "our", "his",
                      "their", "you're", "its", "nobody", "everything", "something", "someone"})
COPULAS = frozenset({"is", "are", "was", "were", "am", "isn't", "aren't", "wasn't", "looks", "seems", "belongs",
                     "has", "have", "contains", "sits", "stands", "lies"})
RELATIVIZERS = frozenset({"that", "which", "who", "where", "whose"})
SOCIAL = frozenset({"thanks", "thank", "you", "hello", "hi", "hey", "good", "morning", "evening", "night", "job",
                    "bye", "goodbye", "robot", "ok", "okay", "yes", "no", "great", "nice", "well", "done", "cool",
                    "please", "sorry", "oops", "welcome", "awesome", "husky", "buddy", "yeah", "yep", "nope",
                    "wow", "fine", "alright", "very", "much", "so", "perfect", "excellent", "work", "a", "lot",
                    "bunch", "million", "cheers", "many", "appreciated", "kindly", "ta", "thx", "ty"})
PREAMBLES: tuple[tuple[str, ...], ...] = tuple(sorted((tuple(p.split()) for p in (
    "i would like you to", "i'd like you to", "i need the robot to", "i want the robot to",
    "i'd like the robot to", "the robot should", "robot should", "you can", "you could", "i'd like you to please", "i want you to", "i need you to", "i wish you would",
    "would you mind", "would you please", "could you please", "can you please", "will you please",
    "go ahead and", "you need to", "you have to", "you should", "you must", "i want to ask you to",
    "please could you", "after that", "and then", "can you", "could you", "would you", "will you", "can u",
    "try to", "be so kind as to", "please", "kindly", "robot", "hey", "hi", "hello", "ok", "okay", "so", "now",
    "first", "firstly", "then", "next", "also", "just", "alright", "husky", "afterwards", "finally", "lastly",
    "hi there", "hello there", "hey there", "let's", "lets", "and", "oh", "um", "uh", "right", "well", "quickly", "slowly", "carefully", "second",
    "third", "yo", "buddy", "dear", "could u", "would u", "will u", "pls", "plz", "umm", "um", "uh", "er",
    "erm", "hmm", "so um", "excuse me", "pardon me", "sorry", "whoa", "woah", "whoa whoa", "hey hey")), key=len,
    reverse=True))  # the longest first: "hi there" before "hi"
SPEED_SLOW = frozenset({"slowly", "slow", "carefully", "gently", "cautiously", "slower"})
SPEED_FAST = frozenset({"quickly", "fast", "quick", "rapidly", "hurry", "asap", "faster", "swiftly", "speedily",
                        "immediately"})
_SPEED_PHRASES = (("at", "full", "speed"), ("as", "fast", "as", "you", "can"), ("as", "quickly", "as", "you", "can"),
                  ("in", "a", "hurry"), ("right", "away"), ("real", "quick"))
CLAUSE_BREAKS = frozenset({"and", "then", ","})

NUMBERS = {"zero": 0, "a": 1, "an": 1, "one": 1, "two": 2, "three": 3, "four": 4, "five": 5, "six": 6, "seven": 7,
           "eight": 8, "nine": 9, "ten": 10, "eleven": 11, "twelve": 12, "fifteen": 15, "twenty": 20,
           "thirty": 30, "forty": 40, "fifty": 50, "sixty": 60, "seventy": 70, "eighty": 80, "ninety": 90,
           "hundred": 100, "half": 0.5, "couple": 2}
LENGTH_UNITS = {"m": 1.0, "meter": 1.0, "meters": 1.0, "metre": 1.0, "metres": 1.0, "cm": 0.01,
                "centimeter": 0.01, "centimeters": 0.01, "centimetre": 0.01, "centimetres": 0.01,
                "foot": 0.3048, "feet": 0.3048, "ft": 0.3048, "yard": 0.9144, "yards": 0.9144, "step": 0.5,
                "steps": 0.5, "inch": 0.0254, "inches": 0.0254}
ANGLE_UNITS = {"degree": 1.0, "degrees": 1.0, "deg": 1.0, "turn": 360.0, "turns": 360.0}
_AMOUNT_AFTER_A = frozenset(LENGTH_UNITS) | frozenset(ANGLE_UNITS) | {"quarter", "full", "half"}
FORWARD = frozenset({"forward", "forwards", "ahead", "straight", "onward", "onwards"})
BACKWARD = frozenset({"back", "backward", "backwards", "reverse"})
MOTION_FILLERS = frozenset({"please", "now", "robot", "the", "your", "of", "by", "for", "about", "approximately",
                            "roughly", "just", "again", "exactly", "to", "a", "bit", "little", "slightly", "more",
                            "some", "up", "further", "farther", "go", "move", "drive", "around", "round",
                            "thanks", "thank", "you", "then", "and", "direction", "side", "way", "yourself"})
# words of these sets the parser has to know for the speller (nlu_server.spelling) to correct into
VOCABULARY: dict[str, str] = ({w: "verb" for w in (*NAV_VERBS, *MOTION_VERBS, *UNSUPPORTED, *STOP_VERBS)} |
                              {w: "function" for w in (*FORWARD, *BACKWARD, "left", "right", "around", "degrees",
                                                       "meters", "metres", "centimeters")} |
                              {w: "modifier" for w in (*SPEED_SLOW, *SPEED_FAST)})


@dataclass(frozen=True)
class Motion:
    """One egocentric motion: ``move`` ``amount`` metres (negative: backwards) or ``turn``
    ``amount`` degrees (positive: left, counter-clockwise)."""
    kind: str
    amount: float
    said: str

    def to_json(self) -> dict:
        key = "distance_m" if self.kind == "move" else "angle_deg"
        return {"action": self.kind, key: round(self.amount, 3)}


@dataclass
class Account:
    """What the sentence asks for: ``kind`` is ``trip`` (for the parser and DCGs: a trip, plan or
    stop), ``motion`` or ``question`` (a where-question: ``words`` are its object description)."""
    kind: str
    words: list[str]  # the words the parser reads (speed words taken out)
    motions: list[Motion] = field(default_factory=list)
    speed: float | None = None  # fraction of the cruise speed, None = cruise
    notes: list[str] = field(default_factory=list)
    before: list[Motion] = field(default_factory=list)  # motions before the trip ('turn around and go to …')
    after: list[Motion] = field(default_factory=list)  # motions after it ('go to the lab and turn around')
    goals: int = 0  # clauses that name a goal: each must be a step of the command (no silent partial execution)
    parts: list[list[str]] = field(default_factory=list)  # a plan of 3+ goals: one trip per goal, in order


def _refuse(code: str, message: str, *words: str) -> ParseError:
    return ParseError(message, code, words)


def _cannot(action_words: str, what: str) -> ParseError:
    return _refuse(rs.UNSUPPORTED_ACTION, f"I cannot {what} ({action_words!r}); {rs.CAN_DO}", action_words)


def _strip_preamble(clause: list[str]) -> list[str]:
    k, changed = 0, True
    while changed and k < len(clause):
        changed = False
        for p in PREAMBLES:
            if tuple(clause[k:k + len(p)]) == p:
                k += len(p)
                changed = True
                break
    return clause[k:]


VOCATIVES = frozenset({"hey", "hi", "hello", "robot", "ok", "okay", "so", "um", "uh", "oh", "please", "husky",
                       "buddy", "yo", "excuse", "me", "sorry", "well", "alright"})


def _strip_vocative(words: list[str]) -> list[str]:
    k = 0
    while k < len(words) and (words[k] in VOCATIVES or words[k] == ","):
        k += 1
    return words[k:]


def _clauses(words: list[str]) -> list[list[str]]:
    out, cur = [], []
    for k, w in enumerate(words):
        if w == "and" and words[k + 1:k + 3] in (["a", "half"], ["a", "quarter"]) and cur and \
                _number(cur, len(cur) - 1) is not None:  # 'three and a half meters': one amount
            cur.append(w)
            continue
        if w in CLAUSE_BREAKS:
            if cur:
                out.append(cur)
            cur = []
        else:
            cur.append(w)
    if cur:
        out.append(cur)
    return out


def _speed(words: list[str], notes: list[str]) -> tuple[list[str], float | None]:
    """Take the speed words out of the sentence: slow ones set the speed, fast ones are named ignored."""
    out, speed, fast = list(words), None, []
    for p in _SPEED_PHRASES:
        for i in range(len(out) - len(p) + 1):
            if tuple(out[i:i + len(p)]) == p:
                fast.append(" ".join(p))
                del out[i:i + len(p)]
                break
    kept = []
    for w in out:
        if w in SPEED_SLOW:
            speed = SLOW
            notes.append(f"{w!r}: at {SLOW:.0%} of the cruise speed")
        elif w in SPEED_FAST:
            fast.append(w)
        else:
            kept.append(w)
    if fast:
        notes.append(f"ignored {', '.join(map(repr, fast))}: the robot drives at its one cruise speed")
    return kept, speed


_NUMBER = re.compile(r"^\d+(\.\d+)?$")


def _number(tokens: list[str], i: int) -> tuple[float, int] | None:
    """A number at ``tokens[i]`` ('2', 'two', 'a', 'half a', 'twenty five', 'one and a half') and
    how many tokens it takes."""
    t = tokens[i]
    if _NUMBER.match(t):
        return float(t), 1
    if t == "half" and i + 1 < len(tokens) and tokens[i + 1] in ("a", "an"):
        return 0.5, 2
    if t not in NUMBERS:
        return None
    v, n = float(NUMBERS[t]), 1
    if t == "couple" and i + 1 < len(tokens) and tokens[i + 1] == "of":
        n += 1
    if 20 <= v < 100 and i + 1 < len(tokens) and tokens[i + 1] in NUMBERS and NUMBERS[tokens[i + 1]] < 10:
        v, n = v + NUMBERS[tokens[i + 1]], 2
    if tokens[i + n:i + n + 3] == ["and", "a", "half"]:
        v, n = v + 0.5, n + 3
    return v, n


OTHER_ASSISTANTS = frozenset({"google", "alexa", "siri", "cortana", "bixby"})
REPEATS = {"twice": 2, "thrice": 3}


def _repeats(rest: list[str]) -> tuple[list[str], int]:
    """A motion said more than once ('turn left twice', 'go forward 1 m three times'): the words
    without the repeat, and how many times."""
    for i, w in enumerate(rest):
        if w in REPEATS:
            return rest[:i] + rest[i + 1:], REPEATS[w]
        if w == "times" and i > 0:
            num = _number(rest, i - 1)
            if num is not None and num[1] == 1 and float(num[0]).is_integer() and num[0] >= 1:
                return rest[:i - 1] + rest[i + 1:], int(num[0])
    return rest, 1


def _motion(head: str, rest: list[str], said: str) -> Motion:
    """An egocentric motion from its head verb and the words after it; a refusal when the words
    do not make one motion or it goes past the bounds."""
    rest, times = _repeats(rest)
    rest = [w for i, w in enumerate(rest)  # 'turn left right now': 'right' of 'right now' is no side
            if not (w == "right" and rest[i + 1:i + 2] in (["now"], ["away"], ["here"], ["there"], ["then"]))]
    direction: str | None = {"back": "back", "reverse": "back"}.get(head)
    amount: float | None = None
    unit: str | None = None
    vague = by_article = False
    left_over: list[str] = []
    i = 0
    while i < len(rest):
        w = rest[i]
        num = _number(rest, i) if w not in ("a", "an") or rest[i + 1:i + 2] and rest[i + 1] in _AMOUNT_AFTER_A \
            else None
        if num is not None and amount is not None and not by_article:  # 'turn right a quarter of a turn'?
            raise _refuse(rs.AMBIGUOUS, f"{said!r}: two amounts in one motion; say one, e.g. 'go forward 2 m' "
                                        f"or 'turn right 90 degrees'", head)
        if num is not None:
            v, n = num
            nxt = rest[i + n] if i + n < len(rest) else None
            if nxt in ("quarter",):  # 'a quarter turn'
                v, n, nxt = 0.25 * v, n + 1, rest[i + n + 1] if i + n + 1 < len(rest) else None
            if nxt in ("full",):
                n, nxt = n + 1, rest[i + n + 1] if i + n + 1 < len(rest) else None
            if nxt in LENGTH_UNITS:
                amount, unit = v * LENGTH_UNITS[nxt], "m"
                i += n + 1
                continue
            if nxt in ANGLE_UNITS:
                amount, unit = v * ANGLE_UNITS[nxt], "deg"
                i += n + 1
                continue
            amount, unit = v, None
            by_article = w in ("a", "an") and n == 1  # 'a' before 'half turn': the amount is still to come
            i += n
            continue
        if w in FORWARD:
            direction = direction or "forward"
        elif w in BACKWARD:
            direction = "back"
        elif w in ("left", "right", "clockwise", "counterclockwise", "anticlockwise"):
            direction = {"clockwise": "right", "counterclockwise": "left", "anticlockwise": "left"}.get(w, w)
        elif w in ("around", "round") and head in ("turn", "spin", "rotate", "pivot") and direction is None:
            direction = "around"
        elif w in ("bit", "little", "slightly") and amount is None:
            vague = True
        elif w in MOTION_FILLERS:
            pass
        else:
            left_over.append(w)
        i += 1
    if left_over:
        return_words = " ".join(left_over)
        raise _refuse(rs.UNACCOUNTED, f"I read {said!r} as a motion but cannot account for {return_words!r}; "
                                      f"{rs.CAN_DO}", *left_over)
    turn_head = head in ("turn", "rotate", "spin", "pivot")
    if turn_head and (direction == "back" or (direction is None and unit == "deg" and amount in (180.0, 360.0))):
        direction = "around"  # 'turn back', 'turn a half turn': either way is the same
    if turn_head or direction in ("left", "right", "around"):
        if direction in (None, "forward"):
            raise _refuse(rs.AMBIGUOUS, f"{said!r}: which way? Say 'turn left', 'turn right' or 'turn around' "
                                        f"(and how far: 'turn left 45 degrees')", head)
        if not turn_head:  # 'go left': the base does not move sideways
            raise _cannot(said, f"{head} sideways: say 'turn {direction}', then 'go forward'")
        if unit == "m":
            raise _refuse(rs.UNACCOUNTED, f"{said!r}: a turn is in degrees, not a distance", head)
        if unit is None and amount is not None and amount < 1:  # 'turn right a quarter', 'turn half way around'
            raise _refuse(rs.AMBIGUOUS, f"{said!r}: {amount:g} of what? Say degrees or turns, e.g. 'turn right "
                                        f"90 degrees', 'turn a quarter turn to the right'", head)
        if times > 1 and direction == "around":  # 'spin around twice': two half turns or two full spins?
            raise _refuse(rs.UNACCOUNTED, f"I read {said!r} as a motion but cannot account for turning around "
                                          f"more than once (half turns or full spins?); say degrees, e.g. 'turn "
                                          f"left 360 degrees'; {rs.CAN_DO}", "twice" if times == 2 else "times")
        deg = times * (amount if amount is not None else (A_BIT_DEG if vague else 90.0)) if direction != "around" \
            else (amount if amount is not None else 180.0)
        if not (0 < deg <= MAX_TURN_DEG):
            raise _refuse(rs.OUT_OF_BOUNDS, f"{said!r}: a turn is between 0 and {MAX_TURN_DEG:.0f} degrees", head)
        return Motion("turn", -deg if direction == "right" else deg, said)
    if unit == "deg":
        raise _refuse(rs.UNACCOUNTED, f"{said!r}: a move is a distance, not an angle", head)
    if direction is None:
        raise _refuse(rs.AMBIGUOUS, f"{said!r}: which way? Say 'go forward 1 m' or 'back up'", head)
    if amount is None:
        m = A_BIT_M if vague else (DEFAULT_BACK_M if direction == "back" else DEFAULT_FORWARD_M)
    elif unit is None:
        raise _refuse(rs.AMBIGUOUS, f"{said!r}: {amount:g} what? Say metres, e.g. 'go forward {amount:g} m'", head)
    else:
        m = amount
    m *= times
    if not (0 < m <= MAX_MOVE_M) or not math.isfinite(m):
        raise _refuse(rs.OUT_OF_BOUNDS, f"{said!r}: I move at most {MAX_MOVE_M:g} m at a time; for a longer "
                                        f"trip name a place or an object to go to", head)
    return Motion("move", -m if direction == "back" else m, said)


def _is_motion(head: str, rest: list[str]) -> bool:
    if any(w in DIRECTIONAL for w in rest) and not _turn_to_side(rest):
        return False  # 'go back to the corridor', 'go straight to the kitchen': a trip
    if head in ("turn", "rotate", "spin", "pivot"):  # ('turn a quarter turn' is one, 'turn the tap' is not)
        return not rest or rest[0] not in ("on", "off", "the", "a", "it", "this", "that") or \
            (rest[0] == "a" and rest[1:2] in (["quarter"], ["half"], ["full"], ["bit"], ["little"]))
    if head in ("back", "reverse", "step"):
        return True
    if head in ("go", "move", "drive", "walk", "roll", "head", "run", "continue") and rest:
        return rest[0] in FORWARD | BACKWARD | {"left", "right"} or (
            _number(rest, 0) is not None and (any(w in FORWARD | BACKWARD | {"left", "right"} for w in rest) or
                                              _distance_only(rest)))
    return False


def _distance_only(rest: list[str]) -> bool:
    """'drive 3 meters', 'go 50 cm please': a number and a unit of length, nothing else but fillers (forward)."""
    num = _number(rest, 0)
    if num is None or len(rest) <= num[1] or rest[num[1]] not in LENGTH_UNITS:
        return False
    return all(w in MOTION_FILLERS for w in rest[num[1] + 1:])


def _turn_to_side(rest: list[str]) -> bool:
    """'to the left', 'to your right': a side, not a goal."""
    for i, w in enumerate(rest):
        if w in DIRECTIONAL:
            nxt = [x for x in rest[i + 1:i + 3] if x not in ("the", "your", "my")]
            if not nxt or nxt[0] not in ("left", "right"):
                return False
    return True


def _where_question(words: list[str]) -> list[str] | None:
    """The object description of a where-question ('where is the red umbrella' → the red umbrella)."""
    w = list(words)
    for pre in (("do", "you", "know"), ("can", "you", "tell", "me"), ("could", "you", "tell", "me"),
                ("tell", "me"), ("show", "me"), ("please", "tell", "me")):
        if tuple(w[:len(pre)]) == pre:
            w = w[len(pre):]
            break
    if not w or w[0] not in ("where", "where's"):
        if w[:1] == ["locate"] and len(w) > 1:
            return w[1:]
        return None
    w = w[1:]
    for pre in (("is",), ("are",), ("was",), ("were",), ("can", "i", "find"), ("do", "i", "find"),
                ("would", "i", "find"), ("did", "you", "see"), ("have", "you", "seen"), ("can", "i", "get")):
        if tuple(w[:len(pre)]) == pre:
            w = w[len(pre):]
            break
    while w and w[-1] in ("is", "are", "located", "now", "please", "kept", "standing", "at", "right", "moment"):
        w = w[:-1]
    return w if w and w[0] in ("the", "a", "an", "my", "our", "your", "that", "this") else None


def account(words: list[str], text: str = "", known=None) -> Account:
    """What ``words`` (spell-checked tokens of ``text``) ask for; raises a :class:`ParseError`
    with a reason code for anything the robot must not do or cannot account for. ``known``: the
    words the robot knows (its parser's lexicon); with it, an English word it does not know in a
    verb's place ('escort the visitor to the lobby') is an action it cannot do."""
    notes: list[str] = []
    words, speed = _speed(words, notes)
    for k in range(len(words) - 1, 0, -1):  # 'look for the red cup': find it (a trip to it)
        if words[k] == "for" and words[k - 1] in ("look", "search", "hunt"):
            words[k - 1:k + 1] = ["find"]
    if not words:
        raise _refuse(rs.NOT_A_COMMAND, f"no command in {text!r}; {rs.CAN_DO}")
    lead = _strip_preamble(words) or words
    # questions and statements never move the robot
    np_ = _where_question(lead)
    if np_ is not None:
        return Account("question", np_, notes=notes)
    if set(words) <= SOCIAL:
        raise _refuse(rs.NOT_A_COMMAND, f"{text!r} is not a command; {rs.CAN_DO}")
    opening = _strip_vocative(words)
    first = opening[0] if opening else words[0]
    polite = first in MODAL_YOU and opening[1:2] == ["you"] and len(opening) > 2
    asks = polite and opening[2] in QUESTION_VERBS - {"find", "show"}  # 'can you see the cup'
    negated = opening[:2] == ["do", "not"] or (  # 'do not go to the lab': a negation; 'do a 180': no question
        first in ("do", "does", "did") and opening[1:2] in (["a"], ["an"], ["some"], ["something"], ["this"]))
    if first in WH or (first in AUX and not negated) or asks or (text.strip().endswith("?") and not polite):
        raise _refuse(rs.NOT_A_COMMAND, f"{text!r} is a question, not a command: the robot does not move (it "
                                        f"answers where-questions: 'where is the red cup'); {rs.CAN_DO}")
    _choice_between_goals(words)
    _alternatives(words, text)
    others = [w for w in words if w in OTHER_ASSISTANTS]
    if others:  # 'okay google, go to the kitchen': said to another assistant
        raise _refuse(rs.NOT_A_COMMAND, f"{text!r} is addressed to {others[0]!r}, not to me: the robot does not move; "
                                        f"{rs.CAN_DO}", others[0])
    raw = [r for r in _clauses(words) if _strip_preamble(r) and not set(_strip_preamble(r)) <= {"you", "u", "there"}]
    if raw and _stops_a_trip(_strip_preamble(raw[0])):  # 'stop going to the kitchen': a stop, the trip it ends
        notes.append(f"{' '.join(_strip_preamble(raw[0]))!r}: a stop (the trip named is the one it ends)")
        raw[0] = ["stop"]
        words = [w for r in raw for w in (*r, "and")][:-1]
    for r in raw[1:]:  # 'go to the kitchen and back': a round trip, not a step backwards
        c = _strip_preamble(r)
        if c[0] in ("go", "drive", "head", "walk", "move") and c[1:2] == ["back"] and set(c[1:]) <= ROUND_TRIP:
            c = c[1:]  # 'go to the cone, turn around, and go back': back to where it was, not 0.5 m backwards
        if c[0] == "back" and set(c) <= ROUND_TRIP:
            raise _cannot(" ".join(c), "go back to where I started (say where to go next, e.g. 'go to the "
                                       "kitchen, then go to the office')")
    for r in raw[1:]:  # 'go to the car and then inside': a way to go with no goal the robot knows, never dropped
        c = [w for w in _strip_preamble(r) if w not in ("please", "now", "too", "also")]
        if c and set(c) <= WAYS_WITHOUT_A_GOAL:
            raise _refuse(rs.UNACCOUNTED, f"cannot account for {' '.join(c)!r}: no place or object the robot knows; "
                                          f"name where to go next ('go to the car, then go to the lobby'); "
                                          f"{rs.CAN_DO}", *c)
    for r in raw:  # 'go to the kitchen to get a drink': the purpose is an action too, never dropped
        c = _strip_preamble(r)
        for i in range(2, len(c) - 1):
            if c[i] in ("to", "for") and c[i + 1] in UNSUPPORTED and c[i + 1] not in NAV_VERBS - _FETCH and \
                    (c[:i].count("to") or c[i] == "for" and any(w in DIRECTIONAL | {"in", "at"} for w in c[:i])):
                # 'go in the office for take the laptop' (a learner's 'to take'): a purpose too
                raise _cannot(" ".join(c[i:i + 3]), UNSUPPORTED[c[i + 1]])
            if c[i] == "for" and c[i + 1] in ("a", "an", "the", "some", "my", "your", "our") and \
                    any(w in DIRECTIONAL | {"in", "at"} for w in c[:i]):  # 'go to the kitchen for a cup': to fetch it
                raise _cannot(" ".join(c[i:i + 3]), "go for things or for a time (fetch them, wait)")
    stops = [i for i, r in enumerate(raw) if _strip_preamble(r)[:1] and _strip_preamble(r)[0] in STOP_VERBS and
             set(_strip_preamble(r)) <= STOP_VERBS | STOP_TAIL]
    if len(raw) > 1 and len(stops) == 1:
        statements = 0
        for r in raw[:stops[0]] + raw[stops[0] + 1:]:  # 'stop, you're going the wrong way', "that's enough, stop"
            try:
                _clause(_strip_preamble(r), [], text, known)
            except ParseError as e:
                statements += e.code == rs.NOT_A_COMMAND
        if statements == len(raw) - 1:  # the stop stands, the reason changes nothing
            notes.append("a statement beside the stop")
            return Account("trip", ["stop"], [], None, notes)
    last = _strip_preamble(raw[-1]) if raw else []
    if len(raw) > 1 and last[:1] == ["stop"] and len(last) <= 3 and \
            set(last[1:]) <= {"there", "please", "now", "then", "here", "straight", "away", "at", "once"}:  # ('… and stop now': the robot stops at its goal, never instead of going)
        notes.append(f"{' '.join(_strip_preamble(raw[-1]))!r}: the robot stops at its goal")
        raw = raw[:-1]  # 'go to the sink and stop': the trip (never a stop instead of it)
        words = [w for r in raw for w in (*r, "and")][:-1]
    opener = _strip_preamble([w for w in _strip_preamble(raw[0]) if w not in ("you", "u")]) if raw else []
    if len(raw) > 1 and opener and set(opener) <= STOP_VERBS | STOP_TAIL and opener[0] in STOP_VERBS:
        notes.append(f"{' '.join(opener)!r}: the new goal replaces what the robot was doing")
        raw = raw[1:]  # 'stop and go to the kitchen': the trip (never a stop that drops it)
        words = [w for r in raw for w in (*r, "and")][:-1]
    motions: list[Motion] = []
    kinds = [_clause(_strip_preamble(r), motions, text, known) for r in raw]
    goals = sum((k == "trip" or _strip_preamble(r)[0] in DIRECTIONAL or
                 (_strip_preamble(r)[0] in ("the", "a", "an") and "trip" in kinds[:i])) and
                any(w not in _NOT_A_GOAL for w in _strip_preamble(r)) for i, (k, r) in enumerate(zip(kinds, raw)))
    if kinds and all(k == "stop" for k in kinds):  # 'stop what you are doing': every word is a stop's
        return Account("trip", ["stop"], [], None, notes)
    if kinds and all(k == "motion" for k in kinds):
        return Account("motion", words, motions, speed, notes)
    moves = [i for i, k in enumerate(kinds) if k == "motion"]
    if not moves:
        acc = Account("trip", _go_to(_then_to(_trailers_off(_greeting_off(words)))), [], speed, notes, goals=goals)
        listed = goals == 2 and any(_strip_preamble(r)[0] in ("the", "a", "an") for r in raw[1:])
        if goals >= 3 or listed:  # the grammar reads two steps at most, and 'X and the Y' not at all:
            acc.parts = _parts(raw, kinds)  # each goal its own trip, in order
        return acc
    # a trip with motions before and/or after it: 'turn around and go to the office'
    trip = [i for i, k in enumerate(kinds) if k != "motion"]
    if any(trip[0] < i < trip[-1] for i in moves) or "stop" in kinds:
        raise _cannot(text, "mix motions into a trip or a stop like that: say them one at a time")
    order = iter(motions)
    before = [next(order) for i in moves if i < trip[0]]
    after = list(order)
    body: list[str] = []
    for i in trip:
        body += (["and", "then"] if body else []) + raw[i]
    return Account("trip", _go_to(_then_to(body)), [], speed, notes, before, after, goals)


WAYS_WITHOUT_A_GOAL = frozenset({"inside", "outside", "in", "out", "indoors", "outdoors", "upstairs", "downstairs",
                                 "up", "down", "home", "there", "here", "away", "around", "over", "across", "along",
                                 "through", "forward", "on", "onward", "onwards", "further", "farther", "elsewhere",
                                 "somewhere", "anywhere", "everywhere", "off"})
CHOOSERS = frozenset({"nearest", "closest", "farthest", "furthest", "nearer", "closer", "farther", "further"})


def _choice_between_goals(words: list[str]) -> None:
    """'go to the closest of the kitchen and the office': one goal chosen among those listed (no model
    has a symbol for that), never a plan of them all; 'the closest of the cups and then the office' is."""
    for k, w in enumerate(words[:-1]):
        if w in CHOOSERS and words[k + 1] == "of":
            j = next((i for i in range(k + 2, len(words)) if words[i] in CLAUSE_BREAKS), None)
            if j is not None and words[j] in ("and", ",") and words[j + 1:j + 2] in (["the"], ["a"], ["an"]):
                raise _refuse(rs.UNSUPPORTED_WORD, f"cannot account for {w!r} ({' '.join(words[k:])!r}): a choice "
                                                   f"among the goals listed; say which one to go to; {rs.CAN_DO}", w)


def _alternatives(words: list[str], text: str) -> None:
    """'go to the office or the lab', 'the red or the blue cup', 'turn left or right': the robot does not
    choose between alternatives (no model has a symbol for 'or'); 'go forward 2 m or so' is an amount."""
    for k, w in enumerate(words):
        if w == "or" and 0 < k < len(words) - 1 and words[k + 1] not in ("so", "something"):
            start = max((i + 1 for i in range(k) if words[i] in DIRECTIONAL | CLAUSE_BREAKS | NAV_VERBS | MOTION_VERBS),
                        default=0)
            end = next((i for i in range(k + 1, len(words)) if words[i] in CLAUSE_BREAKS), len(words))
            raise _refuse(rs.AMBIGUOUS, f"cannot account for 'or' in {' '.join(words)!r}: a choice between "
                                        f"{' '.join(words[start:k])!r} and {' '.join(words[k + 1:end])!r} "
                                        f"that the robot does not make; say which one; {rs.CAN_DO}", "or")


GOING = frozenset({"going", "driving", "heading", "moving", "navigating", "travelling", "traveling", "rolling"})


def _stops_a_trip(clause: list[str]) -> bool:
    """'stop going to the kitchen', 'cancel driving to the lab': the stop of the trip it names."""
    return len(clause) > 2 and clause[0] in STOP_VERBS and clause[1] in GOING and clause[2] in DIRECTIONAL


def _parts(raw: list[list[str]], kinds: list[str]) -> list[list[str]]:
    """A plan of three or more goals as one trip per goal ('go to the office, then the lab, then the
    lobby' → 'go to the office' · 'go to the lab' · 'go to the lobby')."""
    parts: list[list[str]] = []
    for r, k in zip(raw, kinds):
        c = _strip_preamble(r)
        if k == "trip":
            parts.append(_go_to(_trailers_off(c)))
        elif c[0] in DIRECTIONAL:
            parts.append(["go", *_trailers_off(c)])
        elif c[0] in ("the", "a", "an") and parts:
            parts.append(["go", "to", *_trailers_off(c)])
        elif parts:
            parts[-1] += c
    return parts


_NOT_A_GOAL = NAV_VERBS | frozenset({"to", "towards", "toward", "into", "over", "back", "please", "now", "me", "us",
                                     "there", "then", "first", "also", "again", "right", "away", "straight"})
GREETINGS = frozenset({"hi", "hello", "hey", "hiya", "yo", "greetings"})


TRAILERS = tuple(tuple(t.split()) for t in ("i guess", "i think", "i suppose", "if you can", "if possible",
                                             "when you can", "if you don't mind", "for me", "thanks", "thank you",
                                             "please", "ok", "okay", "now"))


def _trailers_off(words: list[str]) -> list[str]:
    """'go to the orange cone i guess': a hedge at the end is not part of the goal's description."""
    out = list(words)
    changed = True
    while changed:
        changed = False
        for t in TRAILERS:
            if len(out) > len(t) + 1 and tuple(out[-len(t):]) == t and t not in (("please",), ("now",)):
                del out[-len(t):]
                while out and out[-1] == ",":
                    out.pop()
                changed = True
    return out


def _greeting_off(words: list[str]) -> list[str]:
    """'hi there, please go to …': the greeting is not part of the command."""
    k = 0
    while k < len(words) and words[k] in GREETINGS:
        k += 1
        if words[k:k + 1] == ["there"]:
            k += 1
        if words[k:k + 1] == [","]:
            k += 1
    return words[k:] or words


VERBS_OF_OBJECTS = frozenset({"find", "approach", "reach", "visit"})


def _go_to(words: list[str]) -> list[str]:
    """'find the ball that is nearest to the fire extinguisher' is read as 'go to the ball …': the
    same trip, and the parser's grammar attaches the landmark's 'to' right only after 'go to'."""
    out: list[str] = []
    for k, w in enumerate(words):
        if w in VERBS_OF_OBJECTS and words[k + 1:k + 2] in (["the"], ["a"], ["an"]) and \
                any(x in ("that", "which", "who") for x in words[k + 2:]):
            out += ["go", "to"]
        else:
            out.append(w)
    return out


def _then_to(words: list[str]) -> list[str]:
    """'go to the bench and then the parking lot': the later goal's 'to' is understood."""
    out: list[str] = []
    for k, w in enumerate(words):
        out.append(w)
        if w == "then" and words[k + 1:k + 2] in (["the"], ["a"], ["an"]) and any(v in NAV_VERBS for v in words[:k]):
            out.append("to")
    return out


GERUNDS = {"going": "go", "driving": "drive", "heading": "head", "moving": "move", "navigating": "navigate",
           "coming": "come", "getting": "get", "taking": "take", "bringing": "bring", "turning": "turn",
           "finding": "find", "visiting": "visit", "approaching": "approach", "backing": "back",
           "returning": "return", "stopping": "stop"}
OBJECT_STARTS = frozenset({"the", "a", "an", "my", "your", "our", "this", "that", "these", "those", "me", "us", "him",
                           "her", "them", "it", "everything", "some", "all"})


def _clause(c: list[str], motions: list[Motion], text: str, known=None) -> str:
    """The kind of one clause (``trip``, ``stop``, ``motion``, ``goal``: an object description
    or 'to …' continuing a trip); raises the refusal for anything else."""
    if c[0] in ("you", "u") and c[1:2] and c[1] in ("please", "just", "kindly", "now", "then", "really"):
        c = [c[0], *c[2:]]  # 'you please bring me the cup'
    if c[0] in ("you", "u") and len(c) > 1:
        if c[1] in NAV_VERBS | MOTION_VERBS | STOP_VERBS | set(UNSUPPORTED) or (
                known is not None and c[1] not in known and is_english(c[1]) and c[2:3] and
                c[2] in OBJECT_STARTS | DIRECTIONAL):  # ('you escort the visitor …': an action it cannot do)
            return _clause(c[1:], motions, text, known)  # 'you bring me the laptop': the imperative with its subject
        raise _refuse(rs.NOT_A_COMMAND, f"{' '.join(c)!r} is a statement, not a command: the robot does not move; "
                                        f"{rs.CAN_DO}")  # 'you got to the kitchen', 'you know where the cup is'
    head, rest = GERUNDS.get(c[0], c[0]), c[1:]  # 'would you mind going to …'
    said = " ".join(c)
    if head == "go" and rest and (rest[0] in UNSUPPORTED or rest[0] in NAV_VERBS or rest[0] in STOP_VERBS):
        head, rest = rest[0], rest[1:]  # 'go get the cup', 'go find the umbrella', 'go check the sink'
    if head in SUBJECTS or (head not in NAV_VERBS | MOTION_VERBS | STOP_VERBS and
                            any(w in COPULAS and (i == 0 or c[i - 1] not in RELATIVIZERS)
                                for i, w in enumerate(c))) or _says_what_something_does(c, known):
        raise _refuse(rs.NOT_A_COMMAND, f"{said!r} is a statement, not a command: the robot does not move; "
                                        f"{rs.CAN_DO}")
    if c in KEEP_GOING or (c[0] in ("keep", "carry") and rest[:1] in (["going"], ["on"], ["moving"], ["driving"])):
        raise _cannot(said, "carry on with what I was doing (say where to go again, e.g. 'go to the kitchen', "
                            "or 'go forward 2 m')")
    if head in STOP_VERBS:
        extra = [w for w in rest if w not in STOP_TAIL]
        if extra:  # 'stop the tap': the robot can only stop itself
            raise _cannot(said, f"{head} anything but myself")
        return "stop"
    if rest and (head, rest[0]) in _PARTICLE_ACTIONS and not (rest[0] in ("up", "down") and rest[1:2] == ["to"]):
        # ('go up to the red cup', 'go down to the lab': going to it, not stairs)
        raise _cannot(f"{head} {rest[0]}", _PARTICLE_ACTIONS[(head, rest[0])])
    if head in ("turn", "rotate", "spin") and rest[:1] in (["on"], ["off"]):
        raise _cannot(f"{head} {rest[0]}", f"turn things {rest[0]}")
    if head in NAV_VERBS | MOTION_VERBS and _is_motion(head, rest):
        motions.append(_motion(head, rest, said))
        return "motion"
    somewhere = [w for w in rest if w in ("anywhere", "somewhere", "everywhere", "elsewhere")]
    if head in NAV_VERBS and somewhere:  # 'go anywhere but the kitchen': no one goal
        raise _refuse(rs.AMBIGUOUS, f"cannot account for {somewhere[0]!r} in {said!r}: no one place or object to "
                                    f"go to; name it ('go to the office'); {rs.CAN_DO}", somewhere[0])
    if head in NAV_VERBS and "there" in rest and set(rest) <= {"there", "over", "right", "please", "now", "up"}:
        raise _refuse(rs.AMBIGUOUS, f"{said!r}: I cannot see where 'there' is (where you point or look); name a "
                                    f"place or an object to go to; {rs.CAN_DO}", "there")
    if head in NAV_VERBS:
        need = _TRIP_AFTER.get(head)
        nxt = [w for w in rest if w not in ("over", "right", "straight")][:1]
        if need is not None and not (nxt and nxt[0] in need) and head in UNSUPPORTED:
            raise _cannot(said, UNSUPPORTED[head])  # 'move the chair', 'get the cup', 'return the mug'
        if head in ("bring", "take", "get", "show") and rest[:1] in (["me"], ["us"]):
            trip = rest[1:4] == ["the", "way", "to"] if head == "show" else (
                len(rest) > 1 and rest[1] in DIRECTIONAL | {"back", "over"})
            if not trip:  # 'bring me the red mug', 'get me a cup': fetching, not a trip
                raise _cannot(said, UNSUPPORTED[head])
        if head == "make" and rest[:2] not in (["your", "way"], ["a", "trip"]):
            raise _cannot(said, UNSUPPORTED["make"])
        _person_goal(c, said)
        if c[-2:] in (["with", "me"], ["with", "us"], ["with", "him"], ["with", "her"], ["with", "them"]):
            raise _cannot(" ".join(c[-2:]), "go with anyone (accompany people)")  # 'come to the kitchen with me'
        return "trip"
    if head in UNSUPPORTED:
        raise _cannot(said if len(c) <= 4 else " ".join(c[:2]), UNSUPPORTED[head])
    if head in ("rotate", "spin", "pivot", "reverse") and rest:  # 'rotate it', 'spin the chair': turning a thing
        raise _cannot(said if len(c) <= 4 else " ".join(c[:2]), "turn things" if head != "reverse" else "reverse things")
    if head == "not":  # '…, not the lab' the NLU could not read as a goal it is not
        raise _refuse(rs.NEGATION, f"cannot account for {said!r}: the robot cannot leave out what is not "
                                   f"meant; say only where to go; {rs.CAN_DO}", said)
    if known is not None and head not in known and head not in VOCABULARY and len(c) >= 2 and \
            c[1] in OBJECT_STARTS | DIRECTIONAL and is_english(head):  # 'escort the visitor to the lobby'
        raise _refuse(rs.UNSUPPORTED_ACTION, f"I do not know how to {head!r} ({said!r}); {rs.CAN_DO}", head)
    if head in ("to", "into", "towards", "toward", "the", "a", "an", "over", "back", "on", "onto"):
        _person_goal(c, said)
        return "goal"
    return "goal"  # an object description alone ('the farthest cup'), or words the parser judges


STATEMENT_OPENERS = frozenset({"the", "a", "an", "my", "our", "your", "his", "her", "their", "this", "that"})
PREDICATE_STARTS = frozenset({"at", "in", "on", "to", "from", "for", "with", "by", "the", "a", "an", "now", "soon",
                              "today", "tomorrow", "tonight", "later", "every", "up", "down", "out", "off", "again"})


def _says_what_something_does(c: list[str], known=None) -> bool:
    """'the meeting starts at noon', 'the printer needs paper': a subject and a verb the robot does not
    know in its third person (an English word in -s after the subject's noun, followed by the rest of a
    predicate), not a goal's description; never with a verb of going in the clause."""
    if known is None or c[0] not in STATEMENT_OPENERS or any(w in NAV_VERBS for w in c):
        return False
    for j in range(2, min(len(c) - 1, 4)):
        w = c[j]
        if w.endswith("s") and not w.endswith("ss") and w not in known and is_english(w) and \
                c[j + 1] in PREDICATE_STARTS and not any(x in RELATIVIZERS for x in c[1:j]):
            return True
    return False


KEEP_GOING = (["continue"], ["go", "on"], ["carry", "on"], ["keep", "going"], ["keep", "on"], ["proceed"],
              ["continue", "please"], ["go", "on", "please"], ["resume"])


def _person_goal(c: list[str], said: str) -> None:
    """'come to me', 'go to him', 'come here', 'find someone': the goal is a person, and the robot
    does not know where people are ('the cup nearest to me' is a relation to the robot's view, not this)."""
    head, k = c[0], 1
    while k < len(c) and c[k] in ("over", "back", "me", "us", "right", "straight"):
        k += 1
    goal = c[k + 1] if k < len(c) and c[k] in DIRECTIONAL and k + 1 < len(c) else None
    if head in ("find", "approach", "visit", "reach") and len(c) > 1 and (len(c) == 2 or c[2] in ("please", "now")):
        goal = goal or c[1]  # 'find someone' (but 'find me the black keyboard' is a trip)
    if head == "come" and k < len(c) and c[k] == "here":
        goal = "here"
    if head == "come" and c[1:2] == ["back"] and set(c[2:]) <= ROUND_TRIP | {"to", "me", "us"}:
        goal = "back"  # 'come back (now)': to the speaker, wherever they are
    if goal in PERSONS:
        raise _refuse(rs.PERSON_GOAL, f"{said!r}: I do not know where people are ({goal!r}); tell me a place or "
                                      f"an object to go to; {rs.CAN_DO}", goal)
