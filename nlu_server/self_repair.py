"""Corrections mid-sentence and hesitations, read before anything else (blind check 2).

People (and speech transcripts) repair what they say: "go to the kitchen, no wait, the office",
"go to the red cup sorry i mean the white cup", "go to the lab, actually make that the office",
"go to the chair uh no the laptop". The repair replaces what came before it: the new goal in the
same trip ("the office" → "go to the office"), a whole new clause ("…, no wait, stop" → "stop"), or
the other side of a motion with one side ("turn left, I mean right" → "turn right").
Several corrections in a row each repair what they follow ("the kitchen, no wait, the lab, sorry i mean
the office" → the office). A repair the robot cannot place — after a plan, where it would not know which goal it replaces,
with nothing after it, or with no goal, side or clause after it ("go to the office, no kitchen") — is
refused (``unaccounted``). Hesitations ("um", "uh", "er") say nothing and are dropped wherever they
stand ("go to the um kitchen").

    repaired("go to the kitchen , no wait , the office".split())
    # (['go', 'to', 'the', 'office'], ["read 'no wait' as a correction: 'go to the office'"])
"""
from __future__ import annotations

from nlu_server import reasons as rs
from nlu_server.accountant import MOTION_VERBS, NAV_VERBS, STOP_VERBS
from nlu_server.parser import ParseError

HESITATIONS = frozenset({"um", "umm", "uh", "uhh", "uhm", "er", "erm", "hmm", "ehm"})
MARKERS: tuple[tuple[str, ...], ...] = tuple(sorted((tuple(m.split()) for m in (
    "no wait", "wait no", "no i mean", "no i meant", "no sorry i mean", "no sorry", "sorry no", "sorry i mean", "sorry i meant", "i mean", "i meant",
    "i meant to say", "actually make that", "make that", "scratch that", "actually no", "no no", "or rather",
    "oops", "correction")), key=len, reverse=True))  # the longest first
VERBS = NAV_VERBS | MOTION_VERBS | STOP_VERBS
DIRECTIONAL = frozenset({"to", "into", "towards", "toward"})
BREAKS = frozenset({",", "and", "then", "but"})
SIDES = frozenset({"left", "right"})
STARTS = frozenset({"the", "a", "an"}) | DIRECTIONAL


def _marker_at(words: list[str], k: int) -> int:
    """The length of the repair marker at ``words[k]`` (0 for none); a bare 'no' counts after a
    comma or a hesitation ('the chair uh no the laptop')."""
    for m in MARKERS:
        if tuple(words[k:k + len(m)]) == m:
            return len(m)
    if words[k] == "no" and k > 0 and (words[k - 1] == "," or words[k - 1] in HESITATIONS or
                                       words[k + 1:k + 3] in ([",", "the"], [",", "to"], [",", "a"]) or
                                       words[k + 1:k + 2] in (["the"], ["to"])):  # ('the lab - no - the office')
        return 1  # ('go to the kitchen... no, the lobby': the dots are no word)
    if words[k] in ("sorry", "oops") and words[k - 1] == "," and words[k + 1:k + 2] and words[k + 1] in {","} | STARTS:
        return 1  # 'go to the red chair, sorry, the blue chair'
    if words[k] == "actually" and words[k + 1:k + 2] and words[k + 1] in {","} | STARTS:
        return 1  # 'go to the office... actually, the lobby'
    return 0


def _trim(words: list[str]) -> list[str]:
    w = list(words)
    while w and (w[-1] in BREAKS or w[-1] in HESITATIONS):
        w.pop()
    while w and (w[0] == "," or w[0] in HESITATIONS):
        w = w[1:]
    return w


def _refuse(marker: str, words: list[str]) -> ParseError:
    return ParseError(f"cannot account for the correction {marker!r} in {' '.join(words)!r}: I cannot tell what it "
                      f"replaces; say the whole command again ('go to the office'); {rs.CAN_DO}", rs.UNACCOUNTED,
                      [marker])


def repaired(words: list[str]) -> tuple[list[str], list[str]]:
    """``words`` with the last correction applied and hesitations dropped, and a note for each."""
    words = list(words)
    notes: list[str] = []
    found, k = [], 1
    while k < len(words):  # the markers, left to right, the longest at each place ('actually make that')
        n = _marker_at(words, k)
        if n and any(w in VERBS for w in words[:k]):
            found.append((k, n))
        k += n or 1
    if len(found) > 1:  # 'the kitchen, no wait, the lab, sorry i mean the office': each repairs what it follows
        k, n = found[-1]
        head, notes = repaired(words[:k])
        words, found = head + words[k:], [(len(head), n)]
    for k, n in found[-1:]:  # the last correction is what stands
        marker = " ".join(words[k:k + n])
        before, after = _trim(words[:k]), _trim(words[k + n:])
        if not after:
            raise _refuse(marker, words)
        if after[0] in VERBS:  # a whole new clause: '…, no wait, stop'
            new = after
        elif after[0] in STARTS:  # a new goal for the same trip
            to = [i for i, w in enumerate(before) if w in DIRECTIONAL]
            if len(to) != 1 or any(w in BREAKS for w in before):
                raise _refuse(marker, words)
            new = before[:to[0]] + after if after[0] in DIRECTIONAL else before[:to[0] + 1] + after
        elif after in (["left"], ["right"]) and sum(w in SIDES for w in before) == 1 and \
                not any(w in BREAKS for w in before) and any(w in VERBS for w in before):
            new = [after[0] if w in SIDES else w for w in before]  # 'turn left, I mean right': the other side
        else:  # 'go to the office, no kitchen': what does it replace?
            raise _refuse(marker, words)
        notes.append(f"read {marker!r} as a correction: {' '.join(new)!r}")
        words = new
        break
    kept = [w for w in words if w not in HESITATIONS]
    if len(kept) < len(words) and kept:
        notes.append("left out the hesitation(s) " + ", ".join(repr(w) for w in words if w in HESITATIONS))
        words = kept
    return words, notes
