"""Text → parse tree Λ with a PCFG learned from the corpus trees and Viterbi CKY.

Learning uses NLTK: every corpus tree is binarised (``Tree.chomsky_normal_form``, right
factored, no horizontal smoothing, so it is exactly the n-ary treebank grammar) with parent
annotation (vertical Markov order 1) and PPs split by their preposition — a plain PCFG cannot
tell "approach (the ball in the lobby)" from "take (me) (to the ball)" otherwise — and ``nltk.induce_pcfg`` estimates the rule probabilities; POS tags are the
preterminals, so the lexicon P(word | tag) is learned from the corpus too. Parsing is a CKY
chart over the binary, unary and lexical rules (our own loop: NLTK's ViterbiParser is far too
slow for a 5 ms budget); the best tree is read back from the chart straight into the Penn-style
tree (:meth:`Grammar.phrase`, what ``un_chomsky_normal_form`` would restore).

Unknown words: a word within a small edit distance of a known word is read as that word
(``nearst`` → ``nearest``); any other unknown word may take any open-class tag, chosen by the
context (the grammar). :class:`ParseError` carries a readable reason for empty, too long,
mostly unknown or ungrammatical input.
"""
from __future__ import annotations

import json
import math
import re
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

from nltk import Nonterminal, Tree, induce_pcfg

from nlu_server import reasons as rs
from nlu_server.tree import Phrase

MAX_TOKENS = 40
MAX_DELETION_WORDS = 20  # up to this length, a sentence outside the grammar is retried one word shorter
MAX_CHARS = 600
UNKNOWN_PENALTY = math.log(1e-3)
_TOKEN = re.compile(r"[^\W\d_]+(?:'[^\W\d_]+)?|\d+(?:\.\d+)?|,")


class ParseError(ValueError):
    """The instruction cannot be read or is refused before grounding; the message says why for a
    person, ``code`` (:mod:`nlu_server.reasons`) for a program, ``words`` names the words it is about."""

    def __init__(self, message: str, code: str = rs.PARSE_ERROR, words: tuple[str, ...] | list[str] = ()):
        super().__init__(message)
        self.code = code
        self.words = tuple(words)


@dataclass
class ParseResult:
    tree: Phrase
    tokens: list[str]
    corrections: dict[str, str] = field(default_factory=dict)  # unknown word -> known word it was read as
    unknown: list[str] = field(default_factory=list)  # words tagged by context only
    logprob: float = 0.0
    skipped: list[str] = field(default_factory=list)  # words outside any constituent (robust reading)
    notes: list[str] = field(default_factory=list)  # how a sentence outside the grammar was read
    account: object | None = None  # what the sentence asks for (nlu_server.accountant.Account), set by the NLU
    parts: list | None = None  # a plan of 3+ goals: one ParseResult per goal (set by the NLU)


# an ordinal in digits is the same word as spelled out ('the 2nd chair' is 'the second chair')
_NUMERAL_ORDINAL = re.compile(r"(?<![\d.])(\d+)(?:st|nd|rd|th)\b")
ORDINAL_NAMES = ("first", "second", "third", "fourth", "fifth", "sixth", "seventh", "eighth", "ninth", "tenth")


def _spelled_ordinal(m: re.Match) -> str:
    n = int(m[1])
    return ORDINAL_NAMES[n - 1] if 1 <= n <= len(ORDINAL_NAMES) else m[0]


def numeral_ordinals(text: str) -> dict[str, str]:
    """The ordinals written in digits that :func:`tokenize` spells out ({'3rd': 'third'})."""
    return {m[0]: w for m in _NUMERAL_ORDINAL.finditer(text.lower()) if (w := _spelled_ordinal(m)) != m[0]}


_SIGNED = re.compile(r"(?<![\w.])[-+\u2212]\s?\d+(?:\.\d+)?|\d\s?[-\u2013]\s?\d+")  # '-2 m', '+30 degrees', '2-3 m'


def tokenize(text: str) -> list[str]:
    text = _NUMERAL_ORDINAL.sub(_spelled_ordinal, text.lower().replace("\u2019", "'"))
    return _TOKEN.findall(text)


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


NEGATIONS = {"not", "never", "dont", "don't", "nowhere", "neither", "nor"}
DIRECTIONAL = {"to", "towards", "toward", "into", "onto"}


def _split_label(p: Phrase) -> str:
    """PPs are split by the kind of preposition (``PP=to`` directional vs ``PP=in`` locative):
    where a PP attaches depends on it."""
    if p.label == "PP" and p.items and not isinstance(p.items[0], Phrase):
        # "to the left of X" is locative: directional only when the preposition is the PP's one word
        return "PP=to" if p.items[0][1] in DIRECTIONAL and len(p.words) == 1 else "PP=in"
    return p.label


def _to_nltk(p: Phrase) -> Tree:
    return Tree(_split_label(p), [_to_nltk(i) if isinstance(i, Phrase) else Tree(i[0], [i[1]]) for i in p.items])


def _penn_label(label: str) -> str:
    """A grammar label without its parent annotation (``^<…>``) and PP split (``PP=to``): ``NP^<VP>`` → ``NP``."""
    return label.split("^", 1)[0].split("=", 1)[0]


SUPERLATIVE_WORDS = {"nearest", "closest", "farthest", "furthest", "distant", "most"}
CONTENT_TAGS = {"NN", "NNS", "JJ", "JJS", "RBS"}
PROPERTY_KINDS = {"object_type", "color", "region", "spatial_relation"}
MODIFIER_LABELS = ("PP=in^<NP>", "SBAR^<NP>", "ADJP^<NP>")


def _partitive(words: list[str], notes: list[str]) -> list[str]:
    """'the closest of (all) the chairs' → 'the closest chairs'; 'that is the farthest' → 'that is farthest'."""
    out: list[str] = []
    k = 0
    while k < len(words):
        if words[k] == "the" and out and out[-1] in ("is", "'s") and k + 1 < len(words) \
                and words[k + 1] in SUPERLATIVE_WORDS:
            k += 1
            continue
        out.append(words[k])
        if words[k] in SUPERLATIVE_WORDS and k + 2 < len(words) and words[k + 1] == "of":
            m = k + 2
            if words[m] == "all":
                m += 1
            if m < len(words) and words[m] in ("the", "these", "those"):
                notes.append(f"read {' '.join(words[k:m + 1])!r} as {words[k]!r}")
                k = m + 1
                continue
        k += 1
    return out


def _target_np(vp: Phrase) -> Phrase | None:
    """The object description of a command VP: the NP of its 'to' PP, or its own NP object."""
    for c in vp.children:
        if c.label == "PP" and c.children and c.items and not isinstance(c.items[0], Phrase) \
                and c.items[0][1] in DIRECTIONAL:
            return c.children[-1]
    for c in vp.children:
        if c.label == "NP" and not (len(c.items) == 1 and not isinstance(c.items[0], Phrase) and c.items[0][0] == "PRP"):
            return c
    return None


def _attach(target: Phrase, pps: list[Phrase]) -> None:
    """Add locative PPs to an object description, in the corpus's shape NP → NP PP … ."""
    if not any(isinstance(i, Phrase) and i.label == "NP" for i in target.items):
        inner = Phrase("NP", list(target.items))
        target.items[:] = [inner]
    target.items.extend(pps)
    target._features = None


class Grammar:
    """A binarised PCFG: binary and unary rules over nonterminals, rules as (lhs, log p)."""

    def __init__(self, binary: dict, unary: dict):
        self.binary: dict[tuple[str, str], list[tuple[str, float]]] = binary
        self.unary: dict[str, list[tuple[str, float]]] = unary
        self.by_left: dict[str, dict[str, list[tuple[str, float]]]] = defaultdict(dict)
        for (b, c), rules in binary.items():
            self.by_left[b][c] = rules

    @staticmethod
    def induce(trees: list[Phrase], vert_markov: int) -> tuple[Grammar, dict]:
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
    def from_json(d: dict) -> Grammar:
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

    def cky(self, tags: list[list[tuple[str, float]]], words: list[str], start: str) -> tuple[float, Phrase] | None:
        """Viterbi CKY over the per-word tag scores; returns (log p, Penn-style tree) or None."""
        chart = self.chart(tags, words)
        top = chart[0][len(words)].get(start)
        if top is None:
            return None
        return top[0], self.phrase(chart, 0, len(words), start)

    def chart(self, tags: list[list[tuple[str, float]]], words: list[str]) -> list[list[dict]]:
        """The Viterbi chart: ``chart[i][j][label] = (log p, back-pointer)`` for every span."""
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
        return chart

    def phrase(self, chart, i: int, j: int, label: str) -> Phrase:
        """The chart's best tree for ``label`` over words i..j, read straight back into the Penn-style
        tree (what NLTK's ``un_chomsky_normal_form`` gives, without building NLTK trees): the
        binarisation's artificial nodes (``X|<…>``) are spliced into their parent, the parent
        annotation (``^<…>``) and the PP split (``PP=to``) are dropped from the labels."""
        _, bp = chart[i][j][label]
        if bp[0] == "w":  # a preterminal at the top: not a phrase
            raise ValueError(f"{label} over {i}..{j} is a word, not a phrase")
        return Phrase(_penn_label(label), self._items(chart, i, j, label))

    def _items(self, chart, i: int, j: int, label: str) -> list:
        _, bp = chart[i][j][label]
        if bp[0] == "u":
            spans = ((i, j, bp[1]),)
        else:
            _, k, b, c = bp
            spans = ((i, k, b), (k, j, c))
        out: list = []
        for a0, a1, lab in spans:
            sub = chart[a0][a1][lab][1]
            if sub[0] == "w":
                out.append((lab, sub[1]))  # (POS, word)
            elif "|" in lab:  # artificial node of the binarisation
                out.extend(self._items(chart, a0, a1, lab))
            else:
                out.append(Phrase(_penn_label(lab), self._items(chart, a0, a1, lab)))
        return out


class Parser:
    """Parent-annotated grammar first; when it finds no reading, the plain grammar (back-off)."""

    def __init__(self, fine: Grammar, coarse: Grammar, lexicon: dict, open_tags: dict, start: str = "S",
                 content_words: set[str] | None = None):
        self.fine, self.coarse = fine, coarse
        self.content_words: set[str] = set(content_words or ())
        self.lexicon: dict[str, list[tuple[str, float]]] = lexicon
        self.open_tags: dict[str, float] = open_tags
        self.start = start
        self._vocab_by_len: dict[int, list[str]] = defaultdict(list)
        for w in lexicon:
            self._vocab_by_len[len(w)].append(w)
        self._freq = {w: len(v) for w, v in lexicon.items()}
        self.protected: set[str] = set()  # unknown words never read as another word ('closer' is not 'closest')
        self.speller = None  # nlu_server.spelling.Speller, set by the NLU that loads this parser

    # --- learning -----------------------------------------------------------------------
    @staticmethod
    def train(trees: list[Phrase]) -> Parser:
        content = {w for t in trees for p in t.postorder() for tag, w in p.words
                   if tag in CONTENT_TAGS and any(g.split("(")[0] in PROPERTY_KINDS for g in p.groundings.get("grounding", []))}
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
        return Parser(fine, coarse, lexicon, open_tags, content_words=content)

    # --- persistence --------------------------------------------------------------------
    def to_json(self) -> dict:
        return {"start": self.start, "fine": self.fine.to_json(), "coarse": self.coarse.to_json(),
                "lexicon": self.lexicon, "open_tags": self.open_tags, "content_words": sorted(self.content_words)}

    @staticmethod
    def from_json(d: dict) -> Parser:
        lexicon = {k: [tuple(r) for r in v] for k, v in d["lexicon"].items()}
        return Parser(Grammar.from_json(d["fine"]), Grammar.from_json(d["coarse"]), lexicon,
                      dict(d["open_tags"]), d.get("start", "S"), set(d.get("content_words", ())))

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_json()))

    @staticmethod
    def load(path: str | Path) -> Parser:
        return Parser.from_json(json.loads(Path(path).read_text()))

    # --- the class lexicon ----------------------------------------------------------------
    def add_class_names(self, singular, plural) -> int:
        """Know every word of the class names (``singular`` and ``plural``: name word tuples) as a
        noun (the last word of a plural as NNS, and as NN where the corpus has a plural only after a
        superlative: "go to the chairs"), at the median probability of the corpus's nouns, so
        that a class the corpus never names ("the sofa") parses like one it does. Words added here
        are not spelling-correction targets: an unknown word is never read as a class the corpus
        never showed. Returns how many words were added."""
        def median(tag: str) -> float | None:
            v = sorted(lp for tags in self.lexicon.values() for t, lp in tags if t == tag)
            return v[len(v) // 2] if v else None

        lp = {"NN": median("NN"), "NNS": median("NNS")}
        if lp["NN"] is None:
            return 0
        added = 0
        for names, last in ((singular, ("NN",)), (plural, ("NNS", "NN") if lp["NNS"] is not None else ("NN",))):
            for name in names:
                for k, w in enumerate(name):
                    tags = self.lexicon.setdefault(w, [])
                    for tag in last if k == len(name) - 1 else ("NN",):
                        if not any(t == tag for t, _ in tags):
                            tags.append((tag, lp[tag]))
                            added += 1
                    self.content_words.add(w)
        return added

    # --- unknown words ------------------------------------------------------------------
    def correct(self, word: str, previous: str | None = None) -> str | None:
        """The known word ``word`` is most likely a misspelling of, if any is close enough: by
        :attr:`speller` (:class:`nlu_server.spelling.Speller`, never into another meaning) when
        it is set, else by edit distance to the lexicon alone."""
        if self.speller is not None:
            return self.speller.correct(word, previous)
        if len(word) < 4 or not word.isalpha() or word in self.protected:
            return None
        limit = 1 if len(word) <= 5 else 2
        best: tuple[int, int, str] | None = None
        for n in range(len(word) - limit, len(word) + limit + 1):
            for w in self._vocab_by_len.get(n, ()):
                if len(w) < 3:
                    continue
                d = edit_distance(word, w, limit)
                if w in self.protected and d > 1:  # a meaning-changing word only for a one-letter slip
                    continue
                if d <= limit and (best is None or (d, -self._freq[w]) < best[:2]):
                    best = (d, -self._freq[w], w)
        return best[2] if best else None

    # --- parsing ------------------------------------------------------------------------
    def _parse_words(self, words: list[str]):
        tags = self._tags(words)
        return self.fine.cky(tags, words, self.start) or self.coarse.cky(tags, words, self.start)

    def tokens(self, text: str) -> list[str]:
        """The instruction's tokens; :class:`ParseError` (``bad_input``) for empty or too long text."""
        if not isinstance(text, str) or not text.strip():
            raise ParseError("empty instruction: say what the robot should do, e.g. 'go to the nearest cup'", rs.BAD_INPUT)
        if len(text) > MAX_CHARS:
            raise ParseError(f"instruction too long ({len(text)} characters; at most {MAX_CHARS})", rs.BAD_INPUT)
        tokens = tokenize(text.replace("&", " and ").replace(" + ", " and "))  # 'turn around & back up'
        if not tokens:
            raise ParseError(f"no words in the instruction {text!r}", rs.BAD_INPUT)
        signed = _SIGNED.search(text)
        if signed:  # 'go forward -2 m': the words would read it as 2 m forward
            raise ParseError(f"a signed number or a range ({signed.group(0).strip()!r}) in {text!r}: say one amount and "
                             f"the direction in words ('go back 2 m', 'turn right 30 degrees')", rs.AMBIGUOUS,
                             [signed.group(0).strip()])
        if len(tokens) > MAX_TOKENS:
            raise ParseError(f"instruction too long ({len(tokens)} words; at most {MAX_TOKENS})", rs.BAD_INPUT)
        return tokens

    def parse(self, text: str) -> ParseResult:
        tokens = self.tokens(text)
        negated = [t for t in tokens if t in NEGATIONS or t.endswith("n't")]
        if negated:
            raise ParseError(f"negated instructions are not supported ({', '.join(negated)}): say where the robot "
                             f"should go, e.g. 'go to the nearest cup'", rs.NEGATION, negated)
        words, corrections, unknown = [], {}, []
        for t in tokens:
            if t in self.lexicon:
                words.append(t)
                continue
            c = self.correct(t, words[-1] if words else None)
            if c is not None:
                corrections[t] = c
                words.append(c)
            else:
                unknown.append(t)
                words.append(t)
        if 2 * len(unknown) > len(tokens):  # mostly unknown words
            raise ParseError(f"instruction not understood: {len(unknown)} of {len(tokens)} words are unknown "
                             f"({', '.join(unknown[:8])}); instructions must be in English, e.g. "
                             f"'go to the farthest cup in the kitchen'", self._unknown_code(unknown), unknown)
        notes: list[str] = []
        words = _partitive(words, notes)
        unknown = [u for u in unknown if u in words]  # 'of' in 'the closest of the cups' is read, not unknown
        best = self._parse_words(words)
        if best is None and "," in words:  # punctuation is optional: try again without commas
            words = [w for w in words if w != ","]
            best = self._parse_words(words)
        if best is None and len(words) <= MAX_DELETION_WORDS:  # one word too many: 'would you kindly visit ...'
            best, dropped = self._one_word_less(words)
            if best is not None:
                notes.append(f"skipped word(s) outside the command: {dropped}")
                lp, t = best
                return ParseResult(t, tokens, corrections, unknown, lp + UNKNOWN_PENALTY, [dropped], notes)
        if best is None:
            robust = self._robust(words, notes)
            if robust is None:
                raise ParseError(f"could not parse {' '.join(tokens)!r}: no grammatical reading found "
                                 f"(try e.g. 'navigate to the nearest cone in the parking lot')")
            lp, tree, skipped = robust
            return ParseResult(tree, tokens, corrections, unknown, lp, skipped, notes)
        lp, t = best
        return ParseResult(t, tokens, corrections, unknown, lp, [], notes)

    def _unknown_code(self, unknown: list[str]) -> str:
        """``unknown_word`` when some of the words are English (the robot does not know them), else
        ``parse_error`` (not English: nothing to name)."""
        english = getattr(self.speller, "english", None)
        return rs.UNKNOWN_WORD if english is not None and any(u in english for u in unknown) else rs.PARSE_ERROR

    # --- robust reading of sentences outside the grammar ----------------------------------
    def _tags(self, words: list[str]):
        return [self.lexicon.get(w) or list(self.open_tags.items()) for w in words]

    def _robust(self, words: list[str], notes: list[str]) -> tuple[float, Phrase, list[str]] | None:
        """A reading for a sentence the grammar does not cover: the command phrase (a VP, or an
        object description: "the farthest cup please") that covers the most content words becomes the core; locative phrases elsewhere
        ("in the kitchen, go to ...") join the target's description; every other word is kept
        as a filler word of S ("I want you to", "kindly")."""
        g = self.fine
        chart = g.chart(self._tags(words), words)
        n = len(words)

        def best_span(labels: tuple[str, ...], lo: int, hi: int, min_len: int = 1):
            top = None
            for i in range(lo, hi):
                for j in range(i + min_len, hi + 1):
                    for lab in labels:
                        e = chart[i][j].get(lab)
                        if e is not None and (top is None or (j - i, e[0]) > (top[1] - top[0], top[3])):
                            top = (i, j, lab, e[0])
            return top

        # the core: the command phrase covering the most content words; a VP before an object
        # description alone, then the longer, then the more probable
        content = [w in self.content_words for w in words]
        core, core_key = None, None
        for labels, is_verb, min_len in ((("VP^<S>",), True, 2), (("NP^<VP>", "NP^<PP=to>"), False, 1)):
            for i in range(n):
                for j in range(i + min_len, n + 1):
                    for lab_ in labels:
                        e = chart[i][j].get(lab_)
                        if e is not None:
                            key = (sum(content[i:j]), is_verb, j - i, e[0])
                            if core_key is None or key > core_key:
                                core, core_key = (i, j, lab_, e[0]), key
        if core is None or core_key[0] == 0:  # a 'command' naming nothing ('the the the to to') is no reading
            return None
        i0, j0, lab, lp = core
        is_vp = lab == "VP^<S>"
        core_tree = self._phrase(chart, i0, j0, lab)
        # modifiers of the target outside the core: "in the kitchen, go to ...", "... that is the farthest from me"
        pps: list[tuple[int, int, Phrase]] = []
        segments = [(0, i0), (j0, n)]
        while segments:
            lo, hi = segments.pop()
            if hi - lo < 2:
                continue
            pp = best_span(MODIFIER_LABELS, lo, hi, 2)
            if pp is None or words[pp[0]] not in self.lexicon:
                continue
            pps.append((pp[0], pp[1], self._phrase(chart, pp[0], pp[1], pp[2])))
            lp += pp[3]
            segments += [(lo, pp[0]), (pp[1], hi)]
        target = _target_np(core_tree) if is_vp else core_tree
        if pps and target is not None:
            _attach(target, [p for _, _, p in sorted(pps, key=lambda t: t[0])])
            notes.append("read " + ", ".join(repr(p.text()) for _, _, p in pps) + " as part of the target's description")
        elif pps:
            pps = []
        covered = set(range(i0, j0)) | {k for a, b, _ in pps for k in range(a, b)}
        if not is_vp:  # no verb: the description alone is the command ("the farthest cup please")
            core_tree = Phrase("VP", [core_tree])
            notes.append("no verb: read as 'go to " + core_tree.text() + "'")
        items: list = []
        skipped: list[str] = []
        for k in range(n):
            if k == i0:
                items.append(core_tree)
            elif k not in covered and words[k] != ",":
                items.append((self._best_tag(words[k]), words[k]))
                skipped.append(words[k])
        lost = [w for w in skipped if w in self.content_words]
        if lost:  # never drop what the target is: 'the farthest', 'blue', 'kitchen' outside the command
            raise ParseError(f"could not parse {' '.join(words)!r}: the word(s) {', '.join(map(repr, lost))} do not "
                             f"fit the command (try e.g. 'go to the farthest blue cup in the kitchen')", rs.UNACCOUNTED, lost)
        if skipped:
            notes.append(f"skipped word(s) outside the command: {' '.join(skipped)}")
        return lp + UNKNOWN_PENALTY * len(skipped), Phrase("S", items), skipped

    def _one_word_less(self, words: list[str]):
        """The best full parse with one filler word (not a content word) left out."""
        best, dropped = None, None
        for k, w in enumerate(words):
            if w in self.content_words or (k and words[k - 1] == w):
                continue
            rest = words[:k] + words[k + 1:]
            r = self.fine.cky(self._tags(rest), rest, self.start)
            if r is not None and (best is None or r[0] > best[0]):
                best, dropped = r, w
        return best, dropped

    def _phrase(self, chart, i: int, j: int, label: str) -> Phrase:
        return self.fine.phrase(chart, i, j, label)

    def _best_tag(self, word: str) -> str:
        tags = self.lexicon.get(word)
        return max(tags, key=lambda t: t[1])[0] if tags else "FW"
