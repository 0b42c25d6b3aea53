"""Features of the DCG factors: language features of a phrase and grounding features of symbols.

A factor's feature vector for (φ, γ, λ, Φ_children, Υ) is the conjunction (outer product) of
the phrase's binary language features L(λ) and the candidate's binary grounding features
G(γ, Φ_children, Υ). Grounding features come in two parts, so that a phrase's factor over all
candidates is a sparse product:

* *static*: depend on the symbol and the world only (``object.cls=cup``, ``region=kitchen``),
  one sparse matrix per world (:attr:`Space.static`), computed once;
* *relational*: depend on the children's groundings Φ_children (``child_same``,
  ``object.in_C``, ``object.in_C&farthest`` — "o is the farthest object of the child set C",
  ``object.in_region``), one small dense block per child combination.

Each symbol space (scene, perception, grounding) is a :class:`Space`.
"""
from __future__ import annotations

import numpy as np

from nlu_server import symbols as sy
from nlu_server.tree import Phrase
from nlu_server.worldview import WorldArrays, extremes, landmark_pick
from shared.vocabulary import COLORS, OBJECT_CLASSES, SCENE_LABELS
from shared.world import WorldModel


def language_features(p: Phrase) -> list[str]:
    """Binary language features of a phrase: its type, its own words, its children's types and count."""
    if p._features is not None:
        return p._features
    kids = p.children
    feats = ["bias", f"type={p.label}", f"kids={min(len(kids), 3)}", f"{p.label}&kids={min(len(kids), 2)}"]
    feats += [f"word={w}" for _, w in p.words]
    feats += [f"kid={c.label}" for c in kids]
    p._features = list(dict.fromkeys(feats))
    return p._features


class Space:
    """A symbol space instantiated for one world: candidates, static features, relational features.

    The static features are stored as an index matrix ``static_idx`` (candidates × k) of
    feature columns, padded with ``-1``; a phrase's static scores are one gather-and-sum
    ``w[static_idx].sum(1)``, linear in the number of candidates.
    """

    STATIC: list[str] = []
    RELATIONAL: list[str] = []
    symbols: list[str]
    static_idx: np.ndarray

    @classmethod
    def feature_names(cls) -> list[str]:
        return cls.STATIC + cls.RELATIONAL

    def mask(self, syms) -> np.ndarray:
        m = np.zeros(len(self.symbols), bool)
        for s in syms:
            i = self.index.get(s)
            if i is not None:
                m[i] = True
        return m

    def static_scores(self, w_static: np.ndarray) -> np.ndarray:
        return np.append(w_static, 0.0)[self.static_idx].sum(axis=1)

    def static_coo(self) -> tuple[np.ndarray, np.ndarray]:
        """(row, column) of every active static feature (for training)."""
        r, c = np.nonzero(self.static_idx >= 0)
        return r, self.static_idx[r, c]

    def relational(self, child: np.ndarray) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError

    def relational_scores(self, child: np.ndarray, w: np.ndarray) -> np.ndarray:
        return self.relational(child) @ w

    def _build_static(self, rows: list[list[str]]) -> None:
        col = {n: i for i, n in enumerate(self.STATIC)}
        k = max(len(r) for r in rows)
        idx = np.full((len(rows), k), -1, dtype=np.int64)
        for i, names in enumerate(rows):
            for j, n in enumerate(names):
                idx[i, j] = col.get(n, -1)
        self.static_idx = idx
        self.index = {s: i for i, s in enumerate(self.symbols)}


class FixedSpace(Space):
    """A world-independent space (scene labels, classifiers): static = the symbol's identity.
    Built once per class and shared (it does not depend on the world)."""

    def __init__(self, symbols: list[str], kind_of):
        self.symbols = list(symbols)
        self._build_static([["bias", f"sym={s}", f"kind={kind_of(s)}"] for s in self.symbols])

    def relational(self, child: np.ndarray) -> np.ndarray:
        n = len(self.symbols)
        r = np.zeros((n, len(self.RELATIONAL)))
        r[:, 0] = child
        return r


class SceneSpace(FixedSpace):
    STATIC = ["bias"] + [f"sym={s}" for s in sy.SCENE_SPACE] + ["kind=scene"]
    RELATIONAL = ["child_same"]

    def __init__(self, world: WorldModel | None = None):
        super().__init__(list(sy.SCENE_SPACE), lambda s: "scene")


class PerceptionSpace(FixedSpace):
    STATIC = ["bias"] + [f"sym={s}" for s in sy.PERCEPTION_SPACE] + ["kind=detector", "kind=property"]
    RELATIONAL = ["child_same"] + [f"{s}&child_detector" for s in sy.PERCEPTION_SPACE]

    def __init__(self, world: WorldModel | None = None):
        super().__init__(list(sy.PERCEPTION_SPACE), lambda s: "detector" if s.startswith("detector(") else "property")
        self._n_det = sum(1 for s in self.symbols if s.startswith("detector("))

    def relational(self, child: np.ndarray) -> np.ndarray:
        n = len(self.symbols)
        r = np.zeros((n, len(self.RELATIONAL)))
        r[:, 0] = child
        if child[: self._n_det].any():
            r[np.arange(n), 1 + np.arange(n)] = 1.0
        return r


_BLOCK_REL = ["in_child_objects", "in_C", "in_C&nearest", "in_C&farthest", "in_C&child_sup",
              "matches_type", "matches_color", "in_region", "in_C&child_landmark", "in_C&landmark", "child_same"]
_PROP_KINDS = ["object_type", "color", "region", "spatial_relation", "ordinal", "goto", "stop"]
_REL_REL = ["landmark_ref", "child_same"]
GROUNDING_PROPERTIES: tuple[str, ...] = sy.PROPERTY_SPACE + sy.ORDINAL_SPACE + sy.GOTO_SPACE + (sy.STOP,)


class GroundingSpace(Space):
    """Γs for one world: ``object(o)`` and ``navigate(target=o)`` for every object,
    ``relative(r,o)`` for every landmark relation r and object o, then the properties.

    Every block is linear in the number of objects n (R·n relative symbols); the relational
    features of a phrase are computed against the landmarks its children grounded, never
    between all pairs of objects (:func:`nlu_server.worldview.landmark_pick`)."""

    STATIC = (["bias", "kind=object", "kind=navigate", "kind=relative"] + [f"kind={k}" for k in _PROP_KINDS]
              + [f"{b}.cls={c}" for b in ("object", "navigate") for c in OBJECT_CLASSES]
              + [f"{b}.color={c}" for b in ("object", "navigate") for c in COLORS]
              + [f"{b}.scene={s}" for b in ("object", "navigate") for s in SCENE_LABELS]
              + [f"relative.type={r}" for r in sy.LANDMARK_RELATIONS]
              + [f"sym={s}" for s in GROUNDING_PROPERTIES])
    RELATIONAL = ([f"{b}.{r}" for b in ("object", "navigate") for r in _BLOCK_REL]
                  + [f"relative.{r}" for r in _REL_REL]
                  + [f"{k}.child_same" for k in _PROP_KINDS] + ["goto.child_region"])

    def __init__(self, world: WorldModel):
        self.wa = wa = WorldArrays(world)
        n = wa.n
        self.n = n
        self.n_rel = len(sy.LANDMARK_RELATIONS)
        self.symbols = ([sy.obj(i) for i in wa.ids] + [sy.navigate(i) for i in wa.ids]
                        + [sy.relative(r, i) for r in sy.LANDMARK_RELATIONS for i in wa.ids]
                        + list(GROUNDING_PROPERTIES))
        self._props = list(GROUNDING_PROPERTIES)
        self._build_static_fast(world)
        # offsets of the blocks inside the candidate list
        self.sl_relative = slice(2 * n, (2 + self.n_rel) * n)
        o = self.sl_relative.stop
        self.p0 = o
        self.sl_type = slice(o, o + len(OBJECT_CLASSES))
        self.sl_color = slice(self.sl_type.stop, self.sl_type.stop + len(COLORS))
        self.sl_region = slice(self.sl_color.stop, self.sl_color.stop + len(SCENE_LABELS))
        self.sl_rel = slice(self.sl_region.stop, self.sl_region.stop + len(sy.RELATIONS))
        self.sl_ord = slice(self.sl_rel.stop, self.sl_rel.stop + len(sy.ORDINALS))
        self.sl_goto = slice(self.sl_ord.stop, self.sl_ord.stop + len(sy.GOTO_SPACE))
        self.sl_stop = slice(self.sl_goto.stop, self.sl_goto.stop + 1)
        self._prop_kind_col = np.concatenate([np.full(s.stop - s.start, k) for k, s in
                                              enumerate([self.sl_type, self.sl_color, self.sl_region, self.sl_rel,
                                                         self.sl_ord, self.sl_goto, self.sl_stop])])
        self._goto_region_col = len(self.RELATIONAL) - 1

    def _build_static_fast(self, world: WorldModel) -> None:
        """Vectorised static index matrix (linear in the number of objects)."""
        col = {nm: i for i, nm in enumerate(self.STATIC)}
        wa, n = self.wa, self.n
        blocks = []
        for b in ("object", "navigate"):
            blk = np.full((n, 5), -1, dtype=np.int64)
            blk[:, 0] = col["bias"]
            blk[:, 1] = col[f"kind={b}"]
            blk[:, 2] = np.where(wa.cls >= 0, col[f"{b}.cls={OBJECT_CLASSES[0]}"] + wa.cls, -1)
            blk[:, 3] = np.where(wa.color >= 0, col[f"{b}.color={COLORS[0]}"] + wa.color, -1)
            blk[:, 4] = np.where(wa.scene >= 0, col[f"{b}.scene={SCENE_LABELS[0]}"] + wa.scene, -1)
            blocks.append(blk)
        for r in sy.LANDMARK_RELATIONS:
            blk = np.full((n, 5), -1, dtype=np.int64)
            blk[:, 0] = col["bias"]
            blk[:, 1] = col["kind=relative"]
            blk[:, 2] = col[f"relative.type={r}"]
            blocks.append(blk)
        blocks.append(_property_static(col))
        self.static_idx = np.concatenate(blocks)
        self.index = {s: i for i, s in enumerate(self.symbols)}

    def child_relatives(self, child: np.ndarray) -> list[tuple[str, str]]:
        rel = child[self.sl_relative]
        if not rel.any():
            return []
        n, ids = self.n, self.wa.ids
        return [(sy.LANDMARK_RELATIONS[k // n], ids[k % n]) for k in np.flatnonzero(rel)]

    def _columns(self, child: np.ndarray):
        """The relational feature columns of the object block (shared by object and navigate rows),
        and the landmark-reference column of the relative block."""
        n, wa = self.n, self.wa
        objs = child[:n]
        types, colors, regions, rels = child[self.sl_type], child[self.sl_color], child[self.sl_region], child[self.sl_rel]
        ords = child[self.sl_ord]
        k = sy.ORDINALS[int(np.flatnonzero(ords)[0])] if ords.any() else 1
        relatives = self.child_relatives(child)
        any_obj, any_type = objs.any(), types.any()
        zero = np.zeros(n, bool)
        m_type = np.append(types, False)[wa.cls] if any_type else zero
        m_color = np.append(colors, False)[wa.color] if colors.any() else zero
        m_region = np.append(regions, False)[wa.scene] if regions.any() else zero
        if any_obj or any_type:
            C = objs.copy() if any_obj else np.ones(n, bool)
            if any_type:
                C &= m_type
            if colors.any():
                C &= m_color
            if regions.any():
                C &= m_region
        else:
            C = zero
        if rels.any() or k > 1:
            near, far = extremes(C, wa.dist, k)
        else:
            near = far = zero
        land = landmark_pick(C, wa, relatives, k) if relatives and C.any() else zero
        cols = [objs, C, C & near if rels[0] else zero, C & far if rels[1] else zero, C if rels.any() else zero,
                m_type, m_color, m_region, C if relatives else zero, land]
        if relatives:
            ref = land
        elif rels.any():
            ref = (C & near if rels[0] else zero) | (C & far if rels[1] else zero)
        else:
            ref = C
        return cols, ref

    def relational(self, child: np.ndarray) -> np.ndarray:
        """Dense relational feature matrix (candidates × relational features), for training."""
        n = self.n
        R = np.zeros((len(self.symbols), len(self.RELATIONAL)))
        cols, ref = self._columns(child)
        nb = len(_BLOCK_REL)
        for off, c0 in ((0, 0), (n, nb)):
            for k, c in enumerate(cols):
                R[off:off + n, c0 + k] = c
            R[off:off + n, c0 + nb - 1] = child[off:off + n]
        r0 = 2 * nb
        sl = self.sl_relative
        R[sl, r0] = np.tile(ref, self.n_rel)
        R[sl, r0 + 1] = child[sl]
        p0 = self.p0
        R[np.arange(p0, len(self.symbols)), r0 + len(_REL_REL) + self._prop_kind_col] = child[p0:]
        R[self.sl_goto, self._goto_region_col] = child[self.sl_region]  # goto(l) when a child grounds region(l)
        return R

    def relational_scores(self, child: np.ndarray, w: np.ndarray) -> np.ndarray:
        """``relational(child) @ w`` without building the matrix: a few vector operations, O(n)."""
        n = self.n
        out = np.empty(len(self.symbols))
        cols, ref = self._columns(child)
        nb = len(_BLOCK_REL)
        M = np.stack(cols, axis=1).astype(float) if n else np.zeros((0, nb - 1))  # n × (nb - 1)
        for off, c0 in ((0, 0), (n, nb)):
            out[off:off + n] = M @ w[c0:c0 + nb - 1] + child[off:off + n] * w[c0 + nb - 1]
        r0 = 2 * nb
        sl = self.sl_relative
        out[sl] = np.tile(ref * w[r0], self.n_rel) + child[sl] * w[r0 + 1]
        p0 = self.p0
        out[p0:] = child[p0:] * w[r0 + len(_REL_REL) + self._prop_kind_col]
        out[self.sl_goto] += child[self.sl_region] * w[self._goto_region_col]
        return out


_PROP_STATIC: np.ndarray | None = None


def _property_static(col: dict[str, int]) -> np.ndarray:
    global _PROP_STATIC
    if _PROP_STATIC is None:
        rows = np.full((len(GROUNDING_PROPERTIES), 5), -1, dtype=np.int64)
        for k, s in enumerate(GROUNDING_PROPERTIES):
            rows[k, :3] = [col["bias"], col[f"kind={sy.split(s)[0]}"], col[f"sym={s}"]]
        _PROP_STATIC = rows
    return _PROP_STATIC


SPACES: dict[str, type[Space]] = {"scene": SceneSpace, "perception": PerceptionSpace, "grounding": GroundingSpace}
