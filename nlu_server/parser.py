"""Text → parse tree Λ with a PCFG learned from the corpus trees and Viterbi CKY.

Learning uses NLTK: every corpus tree is binarised (``Tree.chomsky_normal_form``, right
factored, no horizontal smoothing, so it is exactly the n-ary treebank grammar) with parent
annotation (vertical Markov order 1) and PPs split by their preposition — a plain PCFG cannot
tell "approach (the ball in the lobby)" from "take (me) (to the ball)" otherwise — and ``nltk.induce_pcfg`` estimates the rule probabilities; POS tags are the
preterminals, so the lexicon P(word | tag) is learned from the corpus too. Parsing is a CKY
chart over the binary, unary and lexical rules (our own loop: NLTK's ViterbiParser is far too
slow for a 5 ms budget), then ``un_chomsky_normal_form`` restores the Penn-style tree.

Unknown words: a word within a small edit distance of a known word is read as that word
(``nearst`` → ``nearest``); any other unknown word may take any open-class tag, chosen by the
context (the grammar). :class:`ParseError` carries a readable reason for empty, too long,
mostly unknown or ungrammatical input.
"""
from __future__ import annotations

import json
import math
import re
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path

from nltk import Nonterminal, Tree, induce_pcfg

from nlu_server.tree import Phrase

MAX_TOKENS = 40
MAX_CHARS = 600
UNKNOWN_PENALTY = math.log(1e-3)
_TOKEN = re.compile(r"[^\W\d_]+(?:'[^\W\d_]+)?|\d+(?:\.\d+)?|,")


class ParseError(ValueError):
    """The instruction cannot be parsed; the message says why."""


@dataclass
class ParseResult:
    tree: Phrase
    tokens: list[str]
    corrections: dict[str, str] = field(default_factory=dict)  # unknown word -> known word it was read as
    unknown: list[str] = field(default_factory=list)  # words tagged by context only
    logprob: float = 0.0


def tokenize(text: str) -> list[str]:
    return _TOKEN.findall(text.lower().replace("\u2019", "'"))


def edit_distance(a: str, b: str, limit: int) -> int:
    """Levenshtein distance, or ``limit + 1`` as soon as it must exceed ``limit``."""
    if abs(len(a) - len(b)) > limit:
        return limit + 1
    prev = list(range(len(b) + 1))
    for i, ca in enumerate(a, 1):
        cur = [i] + [0] * len(b)
        for j, cb in enumerate(b, 1):
            cur[j] = min(prev[j] + 1, cur[j - 1] + 1, prev[j - 1] + (ca != cb))
        if min(cur) > limit:
            return limit + 1
        prev = cur
    return prev[-1]


DIRECTIONAL = {"to", "towards", "toward", "into", "onto"}


def _split_label(p: Phrase) -> str:
    """PPs are split by the kind of preposition (``PP=to`` directional vs ``PP=in`` locative):
    where a PP attaches depends on it."""
    if p.label == "PP" and p.items and not isinstance(p.items[0], Phrase):
        return "PP=to" if p.items[0][1] in DIRECTIONAL else "PP=in"
    return p.label


def _to_nltk(p: Phrase) -> Tree:
    return Tree(_split_label(p), [_to_nltk(i) if isinstance(i, Phrase) else Tree(i[0], [i[1]]) for i in p.items])


def _from_nltk(t: Tree) -> Phrase:
    items: list = []
    for c in t:
        if isinstance(c, Tree) and len(c) == 1 and isinstance(c[0], str):
            items.append((c.label(), c[0]))
        else:
            items.append(_from_nltk(c))
    return Phrase(t.label().split("=")[0], items)


class Grammar:
    """A binarised PCFG: binary and unary rules over nonterminals, rules as (lhs, log p)."""

    def __init__(self, binary: dict, unary: dict):
        self.binary: dict[tuple[str, str], list[tuple[str, float]]] = binary
        self.unary: dict[str, list[tuple[str, float]]] = unary
        self.by_left: dict[str, dict[str, list[tuple[str, float]]]] = defaultdict(dict)
        for (b, c), rules in binary.items():
            self.by_left[b][c] = rules

    @staticmethod
    def induce(trees: list[Phrase], vert_markov: int) -> tuple["Grammar", dict]:
        prods = []
        for p in trees:
            t = _to_nltk(p)
            t.chomsky_normal_form(factor="right", horzMarkov=1, vertMarkov=vert_markov)
            prods.extend(t.productions())
        binary: dict = defaultdict(list)
        unary: dict = defaultdict(list)
        lexicon: dict = defaultdict(list)
        for r in induce_pcfg(Nonterminal("S"), prods).productions():
            lp = math.log(r.prob())
            a, rhs = r.lhs().symbol(), r.rhs()
            if len(rhs) == 1 and isinstance(rhs[0], str):
                lexicon[rhs[0]].append((a, lp))
            elif len(rhs) == 1:
                unary[rhs[0].symbol()].append((a, lp))
            else:
                binary[(rhs[0].symbol(), rhs[1].symbol())].append((a, lp))
        return Grammar(dict(binary), dict(unary)), dict(lexicon)

    def to_json(self) -> dict:
        return {"binary": [[b, c, rules] for (b, c), rules in self.binary.items()], "unary": self.unary}

    @staticmethod
    def from_json(d: dict) -> "Grammar":
        return Grammar({(b, c): [tuple(r) for r in rules] for b, c, rules in d["binary"]},
                       {k: [tuple(r) for r in v] for k, v in d["unary"].items()})

    def _closure(self, cell: dict) -> None:
        agenda = list(cell)
        while agenda:
            b = agenda.pop()
            lp_b = cell[b][0]
            for a, lp in self.unary.get(b, ()):
                s = lp_b + lp
                if a not in cell or s > cell[a][0]:
                    cell[a] = (s, ("u", b))
                    agenda.append(a)

    def cky(self, tags: list[list[tuple[str, float]]], words: list[str], start: str) -> tuple[float, Tree] | None:
        """Viterbi CKY over the per-word tag scores; returns (log p, tree) or None."""
        n = len(words)
        chart: list[list[dict]] = [[{} for _ in range(n + 1)] for _ in range(n + 1)]
        for i, (w, tw) in enumerate(zip(words, tags)):
            cell = chart[i][i + 1]
            for tag, lp in tw:
                cell[tag] = (lp, ("w", w))
            self._closure(cell)
        for span in range(2, n + 1):
            for i in range(n - span + 1):
                j = i + span
                cell = chart[i][j]
                for k in range(i + 1, j):
                    left, right = chart[i][k], chart[k][j]
                    if not left or not right:
                        continue
                    for b, (lpb, _) in left.items():
                        rules_b = self.by_left.get(b)
                        if not rules_b:
                            continue
                        for c, (lpc, _) in right.items():
                            rules = rules_b.get(c)
                            if not rules:
                                continue
                            base = lpb + lpc
                            for a, lp in rules:
                                s = base + lp
                                if a not in cell or s > cell[a][0]:
                                    cell[a] = (s, ("b", k, b, c))
                if cell:
                    self._closure(cell)
        top = chart[0][n].get(start)
        if top is None:
            return None
        return top[0], self._build(chart, 0, n, start)

    def _build(self, chart, i: int, j: int, label: str) -> Tree:
        _, bp = chart[i][j][label]
        if bp[0] == "w":
            return Tree(label, [bp[1]])
        if bp[0] == "u":
            return Tree(label, [self._build(chart, i, j, bp[1])])
        _, k, b, c = bp
        return Tree(label, [self._build(chart, i, k, b), self._build(chart, k, j, c)])


class Parser:
    """Parent-annotated grammar first; when it finds no reading, the plain grammar (back-off)."""

    def __init__(self, fine: Grammar, coarse: Grammar, lexicon: dict, open_tags: dict, start: str = "S"):
        self.fine, self.coarse = fine, coarse
        self.lexicon: dict[str, list[tuple[str, float]]] = lexicon
        self.open_tags: dict[str, float] = open_tags
        self.start = start
        self._vocab_by_len: dict[int, list[str]] = defaultdict(list)
        for w in lexicon:
            self._vocab_by_len[len(w)].append(w)
        self._freq = {w: len(v) for w, v in lexicon.items()}

    # --- learning -----------------------------------------------------------------------
    @staticmethod
    def train(trees: list[Phrase]) -> "Parser":
        trees = [t.strip() for t in trees]
        fine, lexicon = Grammar.induce(trees, vert_markov=1)
        coarse, _ = Grammar.induce(trees, vert_markov=0)
        tag_words: dict[str, set] = defaultdict(set)
        for t in trees:
            for tag, w in t.leaves():
                tag_words[tag].add(w)
        # open classes: tags with many word types; an unknown word is more likely in those
        total_types = sum(len(c) for c in tag_words.values())
        open_tags = {t: math.log(len(c) / total_types) + UNKNOWN_PENALTY
                     for t, c in tag_words.items() if len(c) >= 3}
        return Parser(fine, coarse, lexicon, open_tags)

    # --- persistence --------------------------------------------------------------------
    def to_json(self) -> dict:
        return {"start": self.start, "fine": self.fine.to_json(), "coarse": self.coarse.to_json(),
                "lexicon": self.lexicon, "open_tags": self.open_tags}

    @staticmethod
    def from_json(d: dict) -> "Parser":
        lexicon = {k: [tuple(r) for r in v] for k, v in d["lexicon"].items()}
        return Parser(Grammar.from_json(d["fine"]), Grammar.from_json(d["coarse"]), lexicon,
                      dict(d["open_tags"]), d.get("start", "S"))

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_json()))

    @staticmethod
    def load(path: str | Path) -> "Parser":
        return Parser.from_json(json.loads(Path(path).read_text()))

    # --- unknown words ------------------------------------------------------------------
    def correct(self, word: str) -> str | None:
        """The known word ``word`` is most likely a misspelling of, if any is close enough."""
        if len(word) < 4 or not word.isalpha():
            return None
        limit = 1 if len(word) <= 5 else 2
        best: tuple[int, int, str] | None = None
        for n in range(len(word) - limit, len(word) + limit + 1):
            for w in self._vocab_by_len.get(n, ()):
                if len(w) < 3:
                    continue
                d = edit_distance(word, w, limit)
                if d <= limit and (best is None or (d, -self._freq[w]) < best[:2]):
                    best = (d, -self._freq[w], w)
        return best[2] if best else None

    # --- parsing ------------------------------------------------------------------------
    def _parse_words(self, words: list[str]):
        tags = [self.lexicon.get(w) or list(self.open_tags.items()) for w in words]
        return self.fine.cky(tags, words, self.start) or self.coarse.cky(tags, words, self.start)

    def parse(self, text: str) -> ParseResult:
        if not isinstance(text, str) or not text.strip():
            raise ParseError("empty instruction: say what the robot should do, e.g. 'go to the nearest cup'")
        if len(text) > MAX_CHARS:
            raise ParseError(f"instruction too long ({len(text)} characters; at most {MAX_CHARS})")
        tokens = tokenize(text)
        if not tokens:
            raise ParseError(f"no words in the instruction {text!r}")
        if len(tokens) > MAX_TOKENS:
            raise ParseError(f"instruction too long ({len(tokens)} words; at most {MAX_TOKENS})")
        words, corrections, unknown = [], {}, []
        for t in tokens:
            if t in self.lexicon:
                words.append(t)
                continue
            c = self.correct(t)
            if c is not None:
                corrections[t] = c
                words.append(c)
            else:
                unknown.append(t)
                words.append(t)
        if len(unknown) > max(1, len(tokens) // 2):
            raise ParseError(f"instruction not understood: {len(unknown)} of {len(tokens)} words are unknown "
                             f"({', '.join(unknown[:8])}); instructions must be in English, e.g. "
                             f"'go to the farthest cup in the kitchen'")
        best = self._parse_words(words)
        if best is None and "," in words:  # punctuation is optional: try again without commas
            best = self._parse_words([w for w in words if w != ","])
        if best is None:
            raise ParseError(f"could not parse {' '.join(tokens)!r}: no grammatical reading found "
                             f"(try e.g. 'navigate to the nearest cone in the parking lot')")
        lp, t = best
        t.un_chomsky_normal_form()
        return ParseResult(_from_nltk(t), tokens, corrections, unknown, lp)
