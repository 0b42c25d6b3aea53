"""Spelling correction that never changes the meaning (issue 27).

A word the robot does not know is read as a known word only when it is a slip of the keyboard:

- it is not an English word at all, judged by a real English word list (pyspellchecker's
  English frequency list, 160 000 words), not by the robot's own vocabulary: ``come``, ``mark``,
  ``daniel`` and ``tap`` are English, so they stay what they are and are named unknown;
- it is longer than a short word (:data:`SHORT`): a one-letter edit of a short word is another
  word as often as a slip; a short word is read only as the one function word that two of its
  letters swapped give ('teh' → 'the', 'adn' → 'and'), never as an object or a verb;
- the nearest known words (Damerau-Levenshtein, 1 edit up to 6 letters, else 2) all have one
  role (an object, a modifier, a verb, a function word), and the correction has the role the
  sentence gives that position (never a verb right after a determiner);
- a plural of a known object word is read as that word ('mugs' → 'mug': the same policy as "the mug");
- never into a word that stops the robot (``stop``, ``cancel``, …), and into a meaning-changing
  word (an ordinal, a relation) only by one edit.

    speller = Speller(vocabulary, roles, never_into=STOP_WORDS, careful=MEANING_WORDS)
    speller.correct("kichen", previous="the")     # 'kitchen'
    speller.correct("come")                        # None: an English word
"""
from __future__ import annotations

import functools
from collections import defaultdict
from collections.abc import Iterable, Mapping

SHORT = 4  # letters: a word this short is never corrected
DETERMINERS = frozenset({"the", "a", "an", "this", "that", "these", "those", "my", "your", "our"})


@functools.cache
def english_words() -> frozenset[str]:
    """The English word list (lower case): pyspellchecker's English dictionary."""
    from spellchecker import SpellChecker

    return frozenset(SpellChecker(distance=1).word_frequency.dictionary)


def is_english(word: str) -> bool:
    return word in english_words()


def damerau(a: str, b: str, limit: int) -> int:
    """Optimal-string-alignment distance (a swap of two neighbours is one edit), or ``limit + 1``
    as soon as it must exceed ``limit``."""
    if abs(len(a) - len(b)) > limit:
        return limit + 1
    prev2: list[int] = []
    prev = list(range(len(b) + 1))
    for i in range(1, len(a) + 1):
        cur = [i] + [0] * len(b)
        for j in range(1, len(b) + 1):
            cost = a[i - 1] != b[j - 1]
            cur[j] = min(prev[j] + 1, cur[j - 1] + 1, prev[j - 1] + cost)
            if i > 1 and j > 1 and a[i - 1] == b[j - 2] and a[i - 2] == b[j - 1]:
                cur[j] = min(cur[j], prev2[j - 2] + 1)
        if min(cur) > limit:
            return limit + 1
        prev2, prev = prev, cur
    return prev[-1]


class Speller:
    """Reads a misspelt word as a known one, under the rules of the module docstring.

    ``roles`` maps each known word to its role(s): ``object``, ``modifier``, ``verb``, ``function``."""

    def __init__(self, roles: Mapping[str, frozenset[str]], frequency: Mapping[str, int] | None = None,
                 never_into: Iterable[str] = (), careful: Iterable[str] = (), english: frozenset[str] | None = None):
        self.roles = dict(roles)
        self.frequency = dict(frequency or {})
        self.never_into = frozenset(never_into)
        self.careful = frozenset(careful)
        self._english = english
        self._by_len: dict[int, list[str]] = defaultdict(list)
        for w in self.roles:
            if len(w) >= 3 and w.isalpha() and w not in self.never_into:
                self._by_len[len(w)].append(w)

    @property
    def english(self) -> frozenset[str]:
        if self._english is None:
            self._english = english_words()
        return self._english

    def correct(self, word: str, previous: str | None = None) -> str | None:
        """The known word ``word`` is a slip for (or the plural of: 'mugs' → 'mug'), or None (leave it unknown)."""
        if word in self.roles:
            return None
        stem = self.singular(word)
        if stem is not None:
            return stem
        if not word.isalpha() or word in self.english:
            return None
        if len(word) <= SHORT:  # only a swap of two letters of a function word: 'teh' → 'the', 'adn' → 'and'
            swaps = {word[:i] + word[i + 1] + word[i] + word[i + 2:] for i in range(len(word) - 1)}
            into = [w for w in swaps if self.roles.get(w) == frozenset({"function"})]
            return into[0] if len(into) == 1 else None
        limit = 1 if len(word) <= 6 else 2
        found: list[tuple[int, str]] = []
        for n in range(len(word) - limit, len(word) + limit + 1):
            for w in self._by_len.get(n, ()):
                d = damerau(word, w, limit)
                if d > limit or (w in self.careful and d > 1):
                    continue
                found.append((d, w))
        if not found:
            return None
        best = min(d for d, _ in found)
        words = [w for d, w in found if d == best]
        roles = frozenset.intersection(*(self.roles[w] for w in words))
        if not roles:  # two words of different roles are as near: which one was meant is a guess
            return None
        if previous in DETERMINERS and not roles - {"verb", "function"}:  # 'the brign': not a verb after 'the'
            return None
        return max(words, key=lambda w: self.frequency.get(w, 0))


    def singular(self, word: str) -> str | None:
        """The known object word ``word`` is the plural of ('cups', 'boxes', 'lobbies'), if any."""
        for end, repl in (("ies", "y"), ("es", ""), ("s", "")):
            if word.endswith(end) and len(word) > len(end) + 2:
                stem = word[: -len(end)] + repl
                if "object" in self.roles.get(stem, ()):
                    return stem
        return None


def lexicon_roles(lexicon: Mapping[str, list], extra: Mapping[str, str] = {}) -> dict[str, frozenset[str]]:
    """Roles of the parser's words from their part-of-speech tags, plus ``extra`` words (word → role)."""
    role_of = {"NN": "object", "NNS": "object", "JJ": "modifier", "JJS": "modifier", "RBS": "modifier", "VB": "verb"}
    out: dict[str, set[str]] = defaultdict(set)
    for w, tags in lexicon.items():
        for t in tags:
            out[w].add(role_of.get(t[0], "function"))
    for w, r in extra.items():
        out[w].add(r)
    return {w: frozenset(r) for w, r in out.items()}
