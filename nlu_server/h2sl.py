"""Reader (and writer) for corpora in the XML format of the original C++ DCG (H2SL).

One file per example::

    <root>
      <instruction text="go to the farthest cup in the kitchen"/>
      <world>
        <robot position="0.0,0.0,0.0"/>                                   (x, y, yaw; optional)
        <object id="o1" object_type="cup" object_color="blue" position="3.1,2.0,0.4" scene="kitchen"/>
      </world>
      <phrase type="S">                      (or the phrase type as the element name: <S>)
        <grounding_set><navigate target="o1"/></grounding_set>
        <phrase type="VP">
          <VB text="go" order="0"/>           (a word: its POS as the element name; or <word pos= text= order=/>)
          ...
    </root>

Grounding elements: ``<object id/>``, ``<object_type type/>``, ``<color color/>``,
``<region scene/>``, ``<spatial_relation type/>``, ``<navigate target/>`` (a ``value``
attribute works for each) or ``<grounding symbol="object_type(cup)"/>``. Words are put in
sentence order by ``order``. The scene and perception annotations are derived on reading,
as for the native corpus. :class:`H2SLError` names the file and the problem.

This is the project's own variant (it maps onto the project's object classes, to hand the
native corpus to H2SL users and back). H2SL's *own* corpora, as its branches write them (any
object, relation and constraint types), are read by :mod:`nlu_server.h2sl_corpus` and learned by
:mod:`nlu_server.h2sl_dcg`; :func:`read_dir` points there when it is given such a directory.
"""
from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from nlu_server import symbols as sy
from nlu_server.derivation import derive
from nlu_server.examples import Example
from nlu_server.h2sl_corpus import is_h2sl_corpus
from nlu_server.tree import Phrase
from shared.geometry import Pose2D
from shared.vocabulary import OBJECT_CLASSES
from shared.world import WorldModel, WorldObject

PHRASE_TAGS = {"S", "SQ", "SBAR", "VP", "NP", "PP", "ADJP", "ADVP", "INTJ", "PRT", "WHNP"}


class H2SLError(ValueError):
    """An H2SL file is unreadable or inconsistent."""


def _floats(s: str | None, n_min: int, what: str) -> list[float]:
    try:
        v = [float(x) for x in (s or "").replace(" ", "").split(",") if x]
    except ValueError:
        raise H2SLError(f"{what} must be comma-separated numbers, got {s!r}") from None
    if len(v) < n_min:
        raise H2SLError(f"{what} needs at least {n_min} numbers, got {s!r}")
    return v


def _attr(e: ET.Element, *names: str) -> str | None:
    for n in names:
        if n in e.attrib:
            return e.attrib[n]
    return None


def _world(w: ET.Element | None) -> WorldModel:
    if w is None:
        raise H2SLError("no <world> element")
    pose = Pose2D(0.0, 0.0, 0.0)
    objs = []
    for e in w:
        tag = e.tag.lower()
        if tag == "robot":
            p = _floats(_attr(e, "position", "pose"), 2, "robot position")
            pose = Pose2D(p[0], p[1], p[2] if len(p) > 2 else 0.0)
        elif tag == "object":
            oid = _attr(e, "id", "name")
            cls = _attr(e, "object_type", "type")
            if not oid or not cls:
                raise H2SLError(f"world object needs id and object_type: {ET.tostring(e, encoding='unicode').strip()}")
            if cls not in OBJECT_CLASSES:
                raise H2SLError(f"world object {oid}: unknown object_type {cls!r}")
            p = _floats(_attr(e, "position"), 2, f"position of {oid}")
            objs.append(WorldObject(id=oid, cls=cls, center=np.array((p + [0.0])[:3]),
                                    color=_attr(e, "object_color", "color"), scene=_attr(e, "scene", "region")))
    return WorldModel(objects=objs, robot_pose=pose)


_GROUNDING = {
    "object": (("id", "value"), sy.obj),
    "object_type": (("type", "object_type", "value"), sy.object_type),
    "color": (("color", "object_color", "value"), sy.color),
    "region": (("scene", "region", "label", "value"), sy.region),
    "spatial_relation": (("type", "relation", "value"), sy.relation),
    "navigate": (("target", "id", "value"), sy.navigate),
}


def _grounding_set(g: ET.Element) -> list[str]:
    out = []
    for e in g:
        tag = e.tag.lower()
        if tag == "grounding":
            s = _attr(e, "symbol")
            if not s:
                raise H2SLError("<grounding> needs a symbol attribute")
            sy.split(s)
            out.append(s)
        elif tag in _GROUNDING:
            names, make = _GROUNDING[tag]
            v = _attr(e, *names)
            if v is None:
                raise H2SLError(f"<{e.tag}> needs one of the attributes {', '.join(names)}")
            out.append(make(v))
        else:
            raise H2SLError(f"unknown grounding element <{e.tag}>")
    return out


def _phrase(e: ET.Element) -> tuple[Phrase, int]:
    label = e.attrib.get("type") if e.tag.lower() == "phrase" else e.tag
    if not label:
        raise H2SLError("<phrase> needs a type attribute")
    items: list[tuple[int, object]] = []
    groundings: list[str] = []
    for c in e:
        if c.tag.lower() == "grounding_set":
            groundings += _grounding_set(c)
        elif c.tag.lower() == "phrase" or c.tag in PHRASE_TAGS:
            p, first = _phrase(c)
            items.append((first, p))
        else:
            text = _attr(c, "text")
            pos = _attr(c, "pos") if c.tag.lower() == "word" else c.tag
            order = _attr(c, "order", "time")
            if text is None or pos is None or order is None:
                raise H2SLError(f"a word needs POS, text and order: {ET.tostring(c, encoding='unicode').strip()}")
            items.append((int(order), (pos, text.lower())))
    if not items:
        raise H2SLError(f"phrase {label} has no words and no children")
    items.sort(key=lambda t: t[0])
    return Phrase(label, [i for _, i in items], {"grounding": groundings}), items[0][0]


def read_file(path: str | Path) -> Example:
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError) as e:
        raise H2SLError(f"{path}: not readable XML: {e}") from None
    try:
        instr = root.find("instruction")
        world = _world(root.find("world"))
        top = [c for c in root if c.tag.lower() == "phrase" or c.tag in PHRASE_TAGS]
        if len(top) != 1:
            raise H2SLError(f"expected one top phrase, found {len(top)}")
        tree, _ = _phrase(top[0])
        ids = {o.id for o in world.objects}
        for p in tree.postorder():
            for s in p.groundings["grounding"]:
                kind, arg = sy.split(s)
                if kind in ("object", "navigate") and arg not in ids:
                    raise H2SLError(f"grounding {s} names an object not in the world")
        text = instr.attrib.get("text") if instr is not None else tree.text()
        derive(tree, world)
    except H2SLError as e:
        raise H2SLError(f"{path}: {e}") from None
    return Example(id=path.stem, text=text or tree.text(), tree=tree, world=world)


def read_dir(directory: str | Path) -> list[Example]:
    d = Path(directory)
    if not d.is_dir():
        raise H2SLError(f"not a directory: {d}")
    files = sorted(d.glob("*.xml"))
    if not files:
        raise H2SLError(f"no *.xml files in {d}")
    if is_h2sl_corpus(d):
        raise H2SLError(f"{d} holds H2SL's own corpus files (object types {_types(files)} …), not this reader's "
                        "format: read them with nlu_server.h2sl_corpus (`nlu-server evaluate --h2sl DIR` does)")
    return [read_file(f) for f in files]


def _types(files: list[Path]) -> str:
    types: list[str] = []
    for f in files[:5]:
        try:
            w = ET.parse(f).getroot().find("world")
        except (ET.ParseError, OSError):
            continue
        for o in [] if w is None else w.iter("object"):
            t = o.attrib.get("object_type", o.attrib.get("type"))
            if t and t not in types:
                types.append(t)
    return ", ".join(types[:6]) or "unknown"


# --- writer (to hand the native corpus to H2SL users, and to make fixtures) ------------------
def _sym_element(s: str) -> ET.Element:
    kind, arg = sy.split(s)
    attr = {"object": "id", "object_type": "type", "color": "color", "region": "scene",
            "spatial_relation": "type", "navigate": "target"}[kind]
    return ET.Element(kind, {attr: arg})


def to_xml(ex: Example) -> str:
    root = ET.Element("root")
    ET.SubElement(root, "instruction", {"text": ex.text})
    w = ET.SubElement(root, "world")
    p = ex.world.robot_pose
    ET.SubElement(w, "robot", {"position": f"{p.x:.3f},{p.y:.3f},{p.yaw:.3f}"})
    for o in ex.world.objects:
        ET.SubElement(w, "object", {"id": o.id, "object_type": o.cls, "object_color": o.color or "",
                                    "position": ",".join(f"{float(v):.2f}" for v in o.center), "scene": o.scene or ""})
    counter = [0]

    def add(parent: ET.Element, ph: Phrase) -> None:
        e = ET.SubElement(parent, "phrase", {"type": ph.label})
        g = ET.SubElement(e, "grounding_set")
        for s in ph.groundings.get("grounding", []):
            g.append(_sym_element(s))
        for i in ph.items:
            if isinstance(i, Phrase):
                add(e, i)
            else:
                ET.SubElement(e, i[0] if i[0].isalpha() else "word", {"text": i[1], "order": str(counter[0])}
                              | ({} if i[0].isalpha() else {"pos": i[0]}))
                counter[0] += 1

    add(root, ex.tree)
    ET.indent(root)
    return ET.tostring(root, encoding="unicode") + "\n"
