"""A Distributed Correspondence Graph over H2SL's own symbols (any object, relation and constraint
types), learned from an H2SL corpus (:mod:`nlu_server.h2sl_corpus`).

Factors and learning follow :mod:`nlu_server.dcg`: for every phrase λ, every candidate symbol γ
and the groundings Φ of λ's child phrases, p(φ = true | γ, λ, Φ) = σ(Σ W[l, g]) over the
phrase's language features l and the candidate's grounding features g; W is fitted by
L2-regularised maximum likelihood over all (phrase, candidate) pairs with L-BFGS, children
taken from the annotation. Inference goes bottom-up and keeps, per phrase, the best grounding
sets (the argmax set plus the sets that flip its least certain decisions), as
:class:`nlu_server.dcg.DCG` does.

Nothing is fixed in advance: the candidate space of a world is enumerated from a *schema* read
off the training annotations (each symbol kind with, per argument, either "a world object" or
the values seen there, plus the world's object types where an argument held object types).

Grounding features of γ: its kind; each plain argument's value; each object argument's type and
colour, whether it is the only object of its type, its distance rank among objects of its type
(from the object of type ``robot``, when positions differ); and how γ relates to the children's
groundings Φ: equal to one of them, an object argument that a child symbol of kind k refers to,
a value that a child symbol of kind k holds, no child groundings at all. Language features:
phrase type, each word (and POS + word), child phrase types. Words seen in at most one training
example and object types grounded in at most one also fire a shared ``RARE`` feature, so an
unseen word (``mallet``) can still be tied to an object type never seen in training.
"""
from __future__ import annotations

import itertools
import random
import time
from collections import Counter, defaultdict
from dataclasses import dataclass, field

import numpy as np
import scipy.optimize
import scipy.sparse as sp

try:  # L-BFGS-B's BLAS calls are tiny: threads only spin on a busy machine (as in nlu_server.dcg)
    from threadpoolctl import threadpool_limits
except ImportError:  # pragma: no cover - optional
    threadpool_limits = None

from nlu_server.h2sl_corpus import SPACE, H2Example, Symbol
from nlu_server.tree import Phrase

RARE = "RARE"
MAX_CANDIDATES = 20000  # per world; a schema that would enumerate more is cut (and reported)


def _one_blas_thread():
    import contextlib

    return threadpool_limits(limits=1, user_api="blas") if threadpool_limits else contextlib.nullcontext()


# --- schema and candidates -------------------------------------------------------------------
@dataclass
class Schema:
    """Per symbol kind: its arity, and per argument the set of plain values seen (``None`` for an
    object argument) plus whether world object types belong to that argument's domain."""

    kinds: dict[str, list[tuple[set[str] | None, bool]]] = field(default_factory=dict)
    by_phrase: dict[str, set[str]] = field(default_factory=dict)  # phrase type -> kinds seen grounding it

    @staticmethod
    def learn(examples: list[H2Example]) -> "Schema":
        seen: dict[tuple[str, int], list[tuple[tuple[str, ...], set[str]]]] = defaultdict(list)
        by_phrase: dict[str, set[str]] = defaultdict(set)
        for ex in examples:
            types = {o.type for o in ex.objects}
            for p in ex.tree.postorder():
                for s in p.groundings[SPACE]:
                    seen[(s.kind, len(s.args))].append((s.args, types))
                    by_phrase[p.label].add(s.kind)
        arity = Counter()
        for (k, n), v in seen.items():
            arity[(k, n)] += len(v)
        kinds: dict[str, list[tuple[set[str] | None, bool]]] = {}
        for (k, n), _ in sorted(arity.items(), key=lambda t: -t[1]):
            if k in kinds:
                continue  # keep the most frequent arity of a kind
            pos = []
            for j in range(n):
                vals = [a[j] for a, _ in seen[(k, n)]]
                if any(v.startswith("@") for v in vals):
                    pos.append((None, "na" in vals))
                else:
                    typed = any(a[j] in t for a, t in seen[(k, n)])
                    pos.append((set(vals), typed))
            kinds[k] = pos
        return Schema(kinds, dict(by_phrase))

    def candidates(self, ex: H2Example) -> dict[str, list[Symbol]]:
        """Candidates of every kind over the example's world, by kind."""
        types = sorted({o.type for o in ex.objects})
        refs = ["@" + o.id for o in ex.objects]
        out: dict[str, list[Symbol]] = {}
        total = 0
        for k, pos in self.kinds.items():
            doms = []
            for vals, flag in pos:
                if vals is None:
                    doms.append(refs + (["na"] if flag else []))
                else:
                    doms.append(sorted(vals | (set(types) if flag else set())))
            n = int(np.prod([len(d) for d in doms])) if doms else 1
            if total + n > MAX_CANDIDATES:
                continue
            out[k] = [Symbol(k, tuple(a)) for a in itertools.product(*doms)]
            total += n
        return out

    def for_phrase(self, cands: dict[str, list[Symbol]], label: str) -> list[Symbol]:
        """The candidates of the kinds that ground this phrase type in training (all kinds for a
        phrase type training never saw), as H2SL's symbol dictionary restricts them."""
        kinds = self.by_phrase.get(label, cands.keys())
        return [s for k in cands if k in kinds for s in cands[k]]


# --- features --------------------------------------------------------------------------------
def _ranks(ex: H2Example) -> dict[str, tuple[int, int, int]]:
    """object id -> (the object, objects of its type, rank nearest-first, rank farthest-first) from the robot;
    ranks 0 where the distances do not tell the objects apart."""
    origin = next((o.position for o in ex.objects if o.type == "robot"), np.zeros(3))
    by_type: dict[str, list] = defaultdict(list)
    for o in ex.objects:
        by_type[o.type].append(o)
    out = {}
    for objs in by_type.values():
        d = np.array([float(np.linalg.norm(o.position - origin)) for o in objs])
        distinct = len(np.unique(np.round(d, 6))) == len(d)
        order = np.argsort(d, kind="stable")
        for r, i in enumerate(order):
            out[objs[i].id] = (objs[i], len(objs), r + 1 if distinct else 0, len(objs) - r if distinct else 0)
    return out


@dataclass
class ChildContext:
    """What the grounding features need of a phrase's child groundings Φ, computed once per phrase."""

    child: frozenset[Symbol]
    refs: dict[str, set[str]]  # object id -> kinds of the child symbols that name it
    vals: dict[str, set[str]]  # plain value -> kinds of the child symbols that hold it

    @staticmethod
    def of(child: frozenset[Symbol]) -> "ChildContext":
        refs: dict[str, set[str]] = defaultdict(set)
        vals: dict[str, set[str]] = defaultdict(set)
        for c in child:
            for a in c.args:
                (refs[a[1:]] if a.startswith("@") else vals[a]).add(c.kind)
        return ChildContext(child, dict(refs), dict(vals))


def grounding_features(sym: Symbol, ctx: ChildContext, ranks) -> list[str]:
    k = sym.kind
    f = [f"k={k}"]
    if not ctx.child:
        f.append(f"{k}:no_child")
    elif sym in ctx.child:
        f.append(f"{k}:eq_child")
    for j, a in enumerate(sym.args):
        if a.startswith("@"):
            o, n, near, far = ranks[a[1:]]
            f += [f"{k}.{j}.type={o.type}", f"{k}.{j}.color={o.color}"]
            if n == 1:
                f.append(f"{k}.{j}.unique")
            if near:
                f += [f"{k}.{j}.near={min(near, 4)}", f"{k}.{j}.far={min(far, 4)}"]
            kinds = ctx.refs.get(o.id)
            if kinds:
                f += [f"{k}.{j}.in_child:{ck}" for ck in kinds]
            elif ctx.child:
                f.append(f"{k}.{j}.not_in_child")
        else:
            f.append(f"{k}.{j}={a}")
            kinds = ctx.vals.get(a)
            if kinds:
                f += [f"{k}.{j}.val_in_child:{ck}" for ck in kinds]
    return f


def language_features(p: Phrase) -> list[str]:
    f = ["bias", f"pt={p.label}"]
    for pos, w in p.words:
        f += [f"w={w}", f"pw={pos}:{w}"]
    f += [f"cpt={c.label}" for c in p.children]
    f.append(f"nkids={len(p.children)}")
    return f


def _type_features(feats: list[str]) -> list[tuple[int, str]]:
    return [(i, s.rsplit("=", 1)[1]) for i, s in enumerate(feats) if ".type=" in s]


# --- the model -------------------------------------------------------------------------------
@dataclass
class Entry:
    score: float
    syms: frozenset[Symbol]
    kids: tuple["Entry", ...] = ()


@dataclass
class Prediction:
    root: frozenset[Symbol]
    phrases: dict[int, frozenset[Symbol]]  # id(phrase) -> set
    seconds: float


class H2SLDCG:
    def __init__(self, beam: int = 4, flips: int = 3, prune: float = 4.6, l2: float = 0.1, max_iter: int = 200,
                 cache: dict | None = None):
        self.cache = cache  # grounding features by (example, phrase, child set, symbol): shared across CV folds
        self.beam, self.flips, self.prune, self.l2, self.max_iter = beam, flips, prune, l2, max_iter
        self.schema = Schema()
        self.lang: dict[str, int] = {}
        self.gfeat: dict[str, int] = {}
        self.rare_words: set[str] = set()
        self.known_words: set[str] = set()
        self.rare_types: set[str] = set()
        self.seen_types: set[str] = set()
        self.W = np.zeros((0, 0))

    # vocabularies that depend on the training set
    def _lang_idx(self, p: Phrase) -> list[int]:
        out = []
        for s in language_features(p):
            if s in self.lang:
                out.append(self.lang[s])
            if s.startswith(("w=", "pw=")):
                w = s.rsplit(":", 1)[-1] if s.startswith("pw=") else s[2:]
                if w in self.rare_words or w not in self.known_words:
                    r = (s.rsplit(":", 1)[0] + ":" + RARE) if s.startswith("pw=") else "w=" + RARE
                    if r in self.lang:
                        out.append(self.lang[r])
        return out

    def _lang_names(self, p: Phrase) -> list[str]:
        out = []
        for s in language_features(p):
            out.append(s)
            if s.startswith(("w=", "pw=")):
                w = s.rsplit(":", 1)[-1] if s.startswith("pw=") else s[2:]
                if w in self.rare_words:
                    out.append((s.rsplit(":", 1)[0] + ":" + RARE) if s.startswith("pw=") else "w=" + RARE)
        return out

    def _g_names(self, sym, ctx, ranks, key=None) -> list[str]:
        if key is not None and self.cache is not None:
            f = self.cache.get(key)
            if f is None:
                f = self.cache[key] = grounding_features(sym, ctx, ranks)
        else:
            f = grounding_features(sym, ctx, ranks)
        return f + [f[i].rsplit("=", 1)[0] + "=" + RARE for i, t in _type_features(f)
                    if t in self.rare_types or t not in self.seen_types]

    # --- training -------------------------------------------------------------------------
    def fit(self, examples: list[H2Example]) -> dict:
        t0 = time.perf_counter()
        self.schema = Schema.learn(examples)
        df = Counter(w for ex in examples for w in {w for _, w in ex.tree.leaves()})
        self.known_words = set(df)
        self.rare_words = {w for w, n in df.items() if n <= 1}
        tdf = Counter(t for ex in examples for t in {ex.object(o).type for p in ex.tree.postorder()
                                                       for s in p.groundings[SPACE] for o in s.objects()})
        self.rare_types = {t for t, n in tdf.items() if n <= 1}
        self.seen_types = set(tdf) | {o.type for ex in examples for o in ex.objects}
        lang: dict[str, int] = {}
        gfeat: dict[str, int] = {}
        lang_sets: dict[tuple[int, ...], int] = {}
        groups: dict[tuple[int, tuple[int, ...]], list[int]] = {}  # (language set, features) -> [pos, neg]
        n_factors = n_ph = 0
        for ex in examples:
            cands = self.schema.candidates(ex)
            ranks = _ranks(ex)
            for p in ex.tree.postorder():
                gold = set(p.groundings[SPACE])
                child = frozenset(s for c in p.children for s in c.groundings[SPACE])
                ctx = ChildContext.of(child)
                u = lang_sets.setdefault(tuple(sorted({lang.setdefault(s, len(lang)) for s in self._lang_names(p)})),
                                         len(lang_sets))
                pc = self.schema.for_phrase(cands, p.label)
                for s in pc + sorted(gold - set(pc), key=str):
                    key = (u, tuple(sorted({gfeat.setdefault(g, len(gfeat)) for g in self._g_names(s, ctx, ranks, (ex.id, id(p), child, s))})))
                    groups.setdefault(key, [0, 0])[0 if s in gold else 1] += 1
                    n_factors += 1
                n_ph += 1
        self.lang, self.gfeat = lang, gfeat
        NL, NG, NU = len(lang), len(gfeat), len(lang_sets)
        keys = list(groups)
        pos = np.array([groups[k][0] for k in keys], float)
        tot = pos + np.array([groups[k][1] for k in keys], float)
        row = np.concatenate([np.full(len(k[1]), i) for i, k in enumerate(keys)])
        col = np.concatenate([np.array(k[1], int) for k in keys])
        u_of = np.array([k[0] for k in keys])
        lr = [u for ls, u in lang_sets.items() for _ in ls]
        lc = [li for ls in lang_sets for li in ls]
        Lmat = sp.csr_matrix((np.ones(len(lr)), (lr, lc)), shape=(NU, NL))
        key = u_of[row] * NG + col
        n_rows, l2 = len(keys), self.l2

        def loss_grad(x):
            W = x.reshape(NL, NG)
            WL = np.asarray(Lmat @ W)
            z = np.bincount(row, weights=WL.ravel()[key], minlength=n_rows)
            nll = float(np.sum(tot * np.logaddexp(0.0, z) - pos * z))
            r = tot / (1.0 + np.exp(-z)) - pos
            dWL = np.bincount(key, weights=r[row], minlength=NU * NG).reshape(NU, NG)
            g = np.asarray(Lmat.T @ dWL) + l2 * W
            return nll + 0.5 * l2 * float(np.sum(W * W)), g.ravel()

        with _one_blas_thread():
            res = scipy.optimize.minimize(loss_grad, np.zeros(NL * NG), jac=True, method="L-BFGS-B",
                                          options={"maxiter": self.max_iter})
        self.W = res.x.reshape(NL, NG)
        return {"examples": len(examples), "phrases": n_ph, "factors": n_factors, "distinct_factors": n_rows, "language_features": NL,
                "grounding_features": NG, "iterations": int(res.nit), "seconds": time.perf_counter() - t0}

    # --- inference ------------------------------------------------------------------------
    def _logits(self, p: Phrase, cands, child, ex, ranks) -> np.ndarray:
        w = self.W[self._lang_idx(p)].sum(axis=0)
        gf = self.gfeat
        ctx = ChildContext.of(child)
        return np.array([w[[gf[g] for g in self._g_names(s, ctx, ranks, (ex.id, id(p), child, s)) if g in gf]].sum()
                         for s in cands])

    def predict(self, ex: H2Example) -> Prediction:
        t0 = time.perf_counter()
        cands = self.schema.candidates(ex)
        ranks = _ranks(ex)
        beams: dict[int, list[Entry]] = {}
        cache: dict[tuple[int, frozenset], np.ndarray] = {}
        for p in ex.tree.postorder():
            pc = self.schema.for_phrase(cands, p.label)
            kid_beams = [beams[id(c)] for c in p.children]
            combos = (sorted(itertools.product(*kid_beams), key=lambda c: -sum(e.score for e in c))[: self.beam]
                      if kid_beams else [()])
            entries: list[Entry] = []
            for combo in combos:
                child = frozenset().union(*(e.syms for e in combo)) if combo else frozenset()
                if (id(p), child) not in cache:
                    cache[(id(p), child)] = self._logits(p, pc, child, ex, ranks)
                z = cache[(id(p), child)]
                base = sum(e.score for e in combo) + float(-np.logaddexp(0.0, -np.abs(z)).sum())
                entries += self._flips(z, base, pc, tuple(combo))
            entries.sort(key=lambda e: -e.score)
            top = entries[0].score
            beams[id(p)] = [e for e in entries[: self.beam] if e.score >= top - self.prune]
        best = beams[id(ex.tree)][0]
        phrases: dict[int, frozenset[Symbol]] = {}

        def walk(p: Phrase, e: Entry) -> None:
            phrases[id(p)] = e.syms
            for c, ce in zip(p.children, e.kids):
                walk(c, ce)

        walk(ex.tree, best)
        return Prediction(best.syms, phrases, time.perf_counter() - t0)

    def _flips(self, z, base, cands, combo) -> list[Entry]:
        on = z > 0
        out = [Entry(base, frozenset(c for c, b in zip(cands, on) if b), combo)]
        if self.beam <= 1:
            return out
        margin = np.abs(z)
        weak = np.flatnonzero(margin < self.prune)
        weak = weak[np.argsort(margin[weak])[: self.flips]]
        for r in range(1, len(weak) + 1):
            for sub in itertools.combinations(weak.tolist(), r):
                m = on.copy()
                m[list(sub)] ^= True
                out.append(Entry(base - float(margin[list(sub)].sum()),
                                 frozenset(c for c, b in zip(cands, m) if b), combo))
        out.sort(key=lambda e: -e.score)
        return out[: self.beam]


# --- evaluation ------------------------------------------------------------------------------
def score(model: H2SLDCG, examples: list[H2Example]) -> dict:
    root = tree = 0
    secs = []
    wrong = []
    for ex in examples:
        pr = model.predict(ex)
        secs.append(pr.seconds)
        ok_root = pr.root == ex.root()
        ok_tree = all(pr.phrases[id(p)] == frozenset(p.groundings[SPACE]) for p in ex.tree.postorder())
        root += ok_root
        tree += ok_tree
        if not ok_root:
            wrong.append(ex.id)
    n = max(1, len(examples))
    return {"n": len(examples), "root": root / n, "complete_tree": tree / n, "seconds": secs, "wrong_root": wrong}


def cross_validate(examples: list[H2Example], k: int = 5, seed: int = 0, **model_kw) -> dict:
    """k-fold cross-validation (examples shuffled with ``seed``, then dealt into k folds)."""
    if len(examples) < 2:
        raise ValueError(f"cross-validation needs at least 2 examples, got {len(examples)}")
    idx = list(range(len(examples)))
    random.Random(seed).shuffle(idx)
    k = max(2, min(k, len(idx)))
    folds = [idx[i::k] for i in range(k)]
    results, train_s = [], 0.0
    cache: dict = {}
    for f in folds:
        test = set(f)
        m = H2SLDCG(cache=cache, **model_kw)
        rep = m.fit([examples[i] for i in idx if i not in test])
        train_s += rep["seconds"]
        r = score(m, [examples[i] for i in f])
        r["train_seconds"] = rep["seconds"]
        r["iterations"] = rep["iterations"]
        results.append(r)
    secs = [s for r in results for s in r["seconds"]]
    n = len(examples)
    return {"k": k, "examples": n,
            "root": sum(r["root"] * r["n"] for r in results) / n,
            "complete_tree": sum(r["complete_tree"] * r["n"] for r in results) / n,
            "train_seconds": train_s,
            "seconds_per_example": {"median": float(np.median(secs)), "min": float(min(secs)), "max": float(max(secs))},
            "wrong_root": sorted(w for r in results for w in r["wrong_root"]),
            "folds": [{k2: v for k2, v in r.items() if k2 != "seconds"} for r in results]}
