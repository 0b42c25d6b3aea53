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
import scipy.sparse as sp

from nlu_server import symbols as sy
from nlu_server.tree import Phrase
from nlu_server.worldview import CLS_INDEX, COLOR_INDEX, SCENE_INDEX, WorldArrays, extremes
from shared.vocabulary import COLORS, OBJECT_CLASSES, PROPERTY_CLASSIFIERS, SCENE_LABELS
from shared.world import WorldModel


def language_features(p: Phrase) -> list[str]:
    """Binary language features of a phrase: its type, its own words, its children's types and count."""
    kids = p.children
    feats = ["bias", f"type={p.label}", f"kids={min(len(kids), 3)}", f"{p.label}&kids={min(len(kids), 2)}"]
    feats += [f"word={w}" for _, w in p.words]
    feats += [f"kid={c.label}" for c in kids]
    return list(dict.fromkeys(feats))


class Space:
    """A symbol space instantiated for one world: candidates, static features, relational features."""

    STATIC: list[str] = []
    RELATIONAL: list[str] = []
    symbols: list[str]
    static: sp.csr_matrix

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

    def relational(self, child: np.ndarray) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError

    def _build_static(self, rows: list[list[str]]) -> None:
        col = {n: i for i, n in enumerate(self.STATIC)}
        r, c = [], []
        for i, names in enumerate(rows):
            for n in names:
                j = col.get(n)
                if j is not None:
                    r.append(i)
                    c.append(j)
        self.static = sp.csr_matrix((np.ones(len(r)), (r, c)), shape=(len(rows), len(self.STATIC)))
        self.index = {s: i for i, s in enumerate(self.symbols)}


class FixedSpace(Space):
    """A world-independent space (scene labels, classifiers): static = the symbol's identity."""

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
              "matches_type", "matches_color", "in_region", "child_same"]
_PROP_KINDS = ["object_type", "color", "region", "spatial_relation"]


class GroundingSpace(Space):
    """Γs for one world: ``object(o)`` and ``navigate(target=o)`` for every object, then the properties."""

    STATIC = (["bias", "kind=object", "kind=navigate"] + [f"kind={k}" for k in _PROP_KINDS]
              + [f"{b}.cls={c}" for b in ("object", "navigate") for c in OBJECT_CLASSES]
              + [f"{b}.color={c}" for b in ("object", "navigate") for c in COLORS]
              + [f"{b}.scene={s}" for b in ("object", "navigate") for s in SCENE_LABELS]
              + [f"sym={s}" for s in sy.PROPERTY_SPACE])
    RELATIONAL = ([f"{b}.{r}" for b in ("object", "navigate") for r in _BLOCK_REL]
                  + [f"{k}.child_same" for k in _PROP_KINDS])

    def __init__(self, world: WorldModel):
        self.wa = wa = WorldArrays(world)
        n = wa.n
        self.n = n
        self.symbols = [sy.obj(i) for i in wa.ids] + [sy.navigate(i) for i in wa.ids] + list(sy.PROPERTY_SPACE)
        self._props = list(sy.PROPERTY_SPACE)
        self._build_static_fast(world)
        # offsets of the property blocks inside the candidate list
        o = 2 * n
        self.sl_type = slice(o, o + len(OBJECT_CLASSES))
        self.sl_color = slice(self.sl_type.stop, self.sl_type.stop + len(COLORS))
        self.sl_region = slice(self.sl_color.stop, self.sl_color.stop + len(SCENE_LABELS))
        self.sl_rel = slice(self.sl_region.stop, self.sl_region.stop + len(sy.RELATIONS))
        self._prop_kind_col = np.concatenate([np.full(s.stop - s.start, k) for k, s in
                                              enumerate([self.sl_type, self.sl_color, self.sl_region, self.sl_rel])])

    def _build_static_fast(self, world: WorldModel) -> None:
        """Vectorised static matrix (linear in the number of objects)."""
        col = {nm: i for i, nm in enumerate(self.STATIC)}
        wa, n = self.wa, self.n
        rows, cols = [], []
        for b, off in (("object", 0), ("navigate", n)):
            idx = np.arange(n) + off
            rows += [idx, idx, idx]
            cols += [np.full(n, col["bias"]), np.full(n, col[f"kind={b}"]),
                     np.array([col[f"{b}.cls={OBJECT_CLASSES[c]}"] if c >= 0 else col["bias"] for c in wa.cls], int)]
            has_c = wa.color >= 0
            rows.append(idx[has_c])
            cols.append(col[f"{b}.color={COLORS[0]}"] + wa.color[has_c])
            has_s = wa.scene >= 0
            rows.append(idx[has_s])
            cols.append(col[f"{b}.scene={SCENE_LABELS[0]}"] + wa.scene[has_s])
        for k, s in enumerate(self._props):
            i = 2 * n + k
            kind = sy.split(s)[0]
            rows.append(np.array([i, i, i]))
            cols.append(np.array([col["bias"], col[f"kind={kind}"], col[f"sym={s}"]]))
        r = np.concatenate(rows) if rows else np.zeros(0, int)
        c = np.concatenate(cols) if cols else np.zeros(0, int)
        self.static = sp.csr_matrix((np.ones(len(r)), (r, c)), shape=(len(self.symbols), len(self.STATIC)))
        self.index = {s: i for i, s in enumerate(self.symbols)}

    def relational(self, child: np.ndarray) -> np.ndarray:
        n, wa = self.n, self.wa
        R = np.zeros((len(self.symbols), len(self.RELATIONAL)))
        objs = child[:n]
        types, colors, regions, rels = child[self.sl_type], child[self.sl_color], child[self.sl_region], child[self.sl_rel]
        any_obj, any_type = objs.any(), types.any()
        m_type = np.append(types, False)[wa.cls] if any_type else np.zeros(n, bool)
        m_color = np.append(colors, False)[wa.color] if colors.any() else np.zeros(n, bool)
        m_region = np.append(regions, False)[wa.scene] if regions.any() else np.zeros(n, bool)
        if any_obj or any_type:
            C = objs.copy() if any_obj else np.ones(n, bool)
            if any_type:
                C &= m_type
            if colors.any():
                C &= m_color
            if regions.any():
                C &= m_region
        else:
            C = np.zeros(n, bool)
        near, far = extremes(C, wa.dist)
        sup = rels.any()
        block = np.stack([objs, C, C & near & bool(rels[0]), C & far & bool(rels[1]), C & sup,
                          m_type, m_color, m_region], axis=1).astype(float)
        nb = len(_BLOCK_REL)
        R[:n, :nb - 1] = block
        R[:n, nb - 1] = child[:n]
        R[n:2 * n, nb:2 * nb - 1] = block
        R[n:2 * n, 2 * nb - 1] = child[n:2 * n]
        props = child[2 * n:]
        R[np.arange(2 * n, len(self.symbols)), 2 * nb + self._prop_kind_col] = props
        return R


SPACES: dict[str, type[Space]] = {"scene": SceneSpace, "perception": PerceptionSpace, "grounding": GroundingSpace}
