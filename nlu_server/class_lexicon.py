"""The everyday names of every class a detector can report: tv / television for ``monitor``,
couch / sofa for ``couch``, table / dining table for ``dining_table``, with their plurals.

The table (``class_lexicon.json``) is generated at build time from WordNet by
:mod:`corpus.class_lexicon`, where each class's senses and every name left out are reviewed;
this module only reads it. The corpus generator draws the surface forms of its class-covering
examples from it, and the NLU reads it to name the class a word stands for.

    lex = ClassLexicon.load()
    lex.names("dining_table")                 # [('dining', 'table'), ('table',)]
    lex.find("go to the big sofa".split())    # [(4, 5, 'couch', False)]
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cached_property, lru_cache
from pathlib import Path

LEXICON_PATH = Path(__file__).resolve().parent / "class_lexicon.json"


@dataclass(frozen=True)
class ClassLexicon:
    singular: dict[str, tuple[tuple[str, ...], ...]]  # class -> its names, word by word
    plural: dict[str, tuple[tuple[str, ...], ...]]
    _index: dict[tuple[str, ...], tuple[str, bool]]  # name -> (class, plural)
    places: tuple[tuple[str, ...], ...] = ()  # place names holding a class name ('car park'): not a class
    place_words: frozenset[tuple[str, ...]] = frozenset()  # names of places a site may lack ('bedroom', 'garage')

    @staticmethod
    @lru_cache(maxsize=4)
    def load(path: Path = LEXICON_PATH) -> ClassLexicon:
        d = json.loads(Path(path).read_text())
        sing: dict[str, tuple] = {}
        plur: dict[str, tuple] = {}
        index: dict[tuple[str, ...], tuple[str, bool]] = {}
        for cls, e in d["classes"].items():
            s = tuple(tuple(f["name"].split()) for f in e["forms"] if f["name"])
            p = tuple(dict.fromkeys(tuple(f["plural"].split()) for f in e["forms"] if f["plural"]))
            sing[cls], plur[cls] = s, p
            for n in p:
                index[n] = (cls, True)
            for n in s:
                index[n] = (cls, False)  # 'sheep', 'scissors': the singular reading
        return ClassLexicon(sing, plur, index, tuple(tuple(p.split()) for p in d.get("places", ())),
                            frozenset(tuple(p.split()) for p in d.get("place_words", ())))

    @property
    def classes(self) -> tuple[str, ...]:
        return tuple(self.singular)

    def names(self, cls: str) -> list[tuple[str, ...]]:
        return list(self.singular.get(cls, ()))

    def plurals(self, cls: str) -> list[tuple[str, ...]]:
        return list(self.plural.get(cls, ()))

    def place_spans(self, words: list[str]) -> list[tuple[int, int]]:
        """Where names of places (not the site's own) stand in a word sequence, longest first: (start, end)."""
        return [(i, j) for i, j, _ in _longest_names(words, lambda k: k in self.place_words or None, 3)]

    def place_names(self, words: list[str]) -> list[str]:
        """The names of places (not the site's own) in a word sequence: ['living room', 'garage']."""
        return [" ".join(words[i:j]) for i, j in self.place_spans(words)]

    def class_of(self, words) -> tuple[str, bool] | None:
        """(class, plural) of a whole name (``("dining", "table")``), or None."""
        return self._index.get(tuple(words))

    def in_place_name(self, words: list[str], start: int, end: int) -> bool:
        """Whether words[start:end] lie inside one of :attr:`places` ('car' in 'the car park')."""
        for p in self.places:
            for i in range(max(0, end - len(p)), min(start, len(words) - len(p)) + 1):
                if tuple(words[i:i + len(p)]) == p:
                    return True
        return False

    @cached_property
    def _longest(self) -> int:
        return max((len(k) for k in self._index), default=1)

    def find(self, words: list[str]) -> list[tuple[int, int, str, bool]]:
        """The class names in a word sequence, longest first, left to right: (start, end, class, plural)."""
        return [(i, j, *hit) for i, j, hit in _longest_names(words, self._index.get, self._longest)]


def _longest_names(words: list[str], lookup, longest: int) -> list[tuple[int, int, object]]:
    """The names in a word sequence, longest first (at most ``longest`` words), left to right:
    (start, end, ``lookup(name)``) for every word tuple ``lookup`` knows (not None)."""
    out, i = [], 0
    while i < len(words):
        for n in range(min(longest, len(words) - i), 0, -1):
            hit = lookup(tuple(words[i:i + n]))
            if hit is not None:
                out.append((i, i + n, hit))
                i += n
                break
        else:
            i += 1
    return out
