"""Why an answer from a pose along the route is not the true object (``bench tables --poses``).

Each pose row whose B answer is not the true target among the observable objects gets one
cause, checked in this order (the first that holds):

- ``judging``: the bench's own true target is wrong: the grounding model's pick among the
  observable objects is not the object the instruction's meaning picks there (class, colour,
  region, nearest/farthest by planar distance from the pose, or nearest to the landmark;
  computed from the site file alone, :func:`meaning_pick`);
- ``no_target``: nothing observable fits, and B answered anyway;
- ``missing``: the true target, or a relation's landmark, is not in B's world model (no object
  of its class within :data:`MATCH_M`): detector recall or the depth stage; ``detail`` says how
  far the nearest object of that class B has is;
- ``scene``: it is there, but B's world model gives it (or the object B picked instead) another
  place than the site's regions do: scene attribution;
- ``color``: the instruction names a colour, and B's world model gives the true target (or the
  object B picked instead) another one than the site file;
- ``false_positive``: B picked an object that is no true object;
- ``position``: with every B object moved to its true object's centre (place and colour) the grounding
  picks the true target: B's positions flip the nearest/farthest;
- ``grounding``: the right objects are there with the right places and still the grounding model
  picks another one in B's world model.

``margin_m``: the gap (m) between the true target and the next candidate the meaning allows
(distance from the pose, or from the landmark): a near tie when small.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from shared.vocabulary import COLORS
from shared.world import WorldModel, WorldObject

MATCH_M = 0.5  # a world-model object is a true object of its class within this distance (tables.identify)
CAUSES = ("judging", "no_target", "missing", "scene", "color", "false_positive", "position", "grounding")


def meaning_of(ins: dict) -> dict:
    """The meaning of a table instruction (a ``corpus/paper_instructions.json`` row, or a
    ``relation_instructions.json`` one with ``"relation": true``): the target's class, colour
    (when named), region, ``nearest``/``farthest`` from the robot (None: the only one), and for a
    relation row the landmark's class (the target is the candidate nearest to it)."""
    words = ins["text"].replace(",", " ").split()
    color = next((w for w in words if w in COLORS), None) if ins.get("color") else None
    landmark = ins["classes"][1] if ins.get("relation") and len(ins["classes"]) > 1 else None
    rel = None if landmark else "farthest" if "farthest" in words else "nearest" if "nearest" in words else None
    return {"cls": ins["classes"][0], "color": color, "region": ins["scenes"][0], "relation": rel, "landmark": landmark}


def meaning_pick(objects: list[WorldObject], meaning: dict, xy) -> tuple[str | None, float | None]:
    """The object ``meaning`` picks among ``objects`` (their ``scene`` = their true region) seen
    from ``xy``, and the margin (m) to the next candidate (None when it is the only one): by
    planar distance from ``xy`` (nearest/farthest), or from the landmark, which must be the only
    object of its class (else ``"ambiguous"``; None without one)."""
    cands = [o for o in objects if o.cls == meaning["cls"] and o.scene == meaning["region"]
             and (meaning["color"] is None or o.color == meaning["color"])]
    if not cands:
        return None, None
    origin, sign = np.asarray(xy, float), 1.0
    if meaning.get("landmark"):
        marks = [o for o in objects if o.cls == meaning["landmark"]]
        if len(marks) != 1:
            return (None, None) if not marks else ("ambiguous", 0.0)
        origin = np.asarray(marks[0].center[:2], float)
    elif meaning["relation"] == "farthest":
        sign = -1.0
    elif meaning["relation"] is None and len(cands) > 1:
        return "ambiguous", 0.0
    d = sign * np.array([float(np.hypot(*(np.asarray(o.center[:2], float) - origin))) for o in cands])
    order = np.argsort(d, kind="stable")
    margin = float(d[order[1]] - d[order[0]]) if len(cands) > 1 else None
    return cands[int(order[0])].id, margin


def true_id(cls: str, center, truth) -> str | None:
    """The true object (of ``truth``) a perceived object of class ``cls`` at ``center`` is: same
    class, nearest centre within MATCH_M; None when none is that near."""
    best, dist = None, MATCH_M
    for t in truth:
        if t.cls == cls:
            d = float(np.hypot(*(np.asarray(center[:2], float) - t.center[:2])))
            if d < dist:
                best, dist = t.id, d
    return best


def _match(world: WorldModel, truth: dict[str, WorldObject]) -> dict[int, str]:
    """World-model object index → the true object it is (:func:`true_id`)."""
    ids = {i: true_id(o.cls, o.center, truth.values()) for i, o in enumerate(world.objects)}
    return {i: t for i, t in ids.items() if t is not None}


def _pick(nlu, text: str, world: WorldModel) -> str | None:
    """The id of the world-model object the grounding model sends the robot to (None: none)."""
    g = nlu.understand(text, world)
    return g["command"]["target"]["id"] if g.get("command") and g["command"].get("target") else None


def miss_cause(nlu, text: str, meaning: dict, b_world: WorldModel, b_target: str | None,
               truth: list[WorldObject], observable: set[str], want_obs: str | None, pose) -> dict:
    """The cause of one miss (module docstring). ``b_world``: the world model B grounded in;
    ``b_target``: the id (in ``b_world``) of B's target, None when it refused; ``truth``: the
    site's true objects in the map frame with their true regions as ``scene``; ``pose``: the
    row's map-frame robot pose."""
    by_id = {t.id: t for t in truth}
    seen = [t for t in truth if t.id in observable]
    meant, margin = meaning_pick(seen, meaning, (pose.x, pose.y))
    match = _match(b_world, by_id)
    index = {o.id: i for i, o in enumerate(b_world.objects)}
    b_pick = match.get(index.get(b_target, -1))
    out = {"cause": None, "object": want_obs, "detail": "", "margin_m": None if margin is None else round(margin, 3),
           "meaning_target": meant, "b_target": b_pick}
    if meant != want_obs:
        out.update(cause="judging", detail=f"the grounding model picks {want_obs} among the observable objects, "
                                           f"the meaning {meant}")
        return out
    if want_obs is None:
        out.update(cause="no_target", object=b_pick, detail="no observable object fits; B answered")
        return out
    have = {tid: i for i, tid in match.items()}
    want = by_id[want_obs]
    mark = next((t for t in seen if meaning.get("landmark") and t.cls == meaning["landmark"]), None)
    if mark is not None and mark.id not in have:
        same = [o for o in b_world.objects if o.cls == mark.cls]
        out.update(cause="missing", object=mark.id, detail=(
            f"the landmark {mark.id} is not in B's world model" + (f" ({len(same)} other {mark.cls})" if same else "")))
        return out
    if want_obs not in have:
        same = [float(np.hypot(*(np.asarray(o.center[:2], float) - want.center[:2])))
                for o in b_world.objects if o.cls == want.cls]
        out.update(cause="missing", detail=(f"nearest {want.cls} in B's world model {min(same):.2f} m away"
                                            if same else f"no {want.cls} in B's world model"))
        return out
    got = b_world.objects[have[want_obs]]
    if got.scene != want.scene:
        out.update(cause="scene", detail=f"{want_obs} (in the {want.scene}) labelled {got.scene}")
        return out
    if b_pick is not None and by_id[b_pick].scene != b_world.objects[have[b_pick]].scene:
        out.update(cause="scene", object=b_pick, detail=f"B's pick {b_pick} (in the {by_id[b_pick].scene}) "
                                                        f"labelled {b_world.objects[have[b_pick]].scene}")
        return out
    if meaning["color"] and got.color != want.color:
        out.update(cause="color", detail=f"{want_obs} ({want.color}) has colour {got.color} in B's world model")
        return out
    if meaning["color"] and b_pick is not None and b_world.objects[have[b_pick]].color != by_id[b_pick].color:
        out.update(cause="color", object=b_pick, detail=f"B's pick {b_pick} ({by_id[b_pick].color}) has colour "
                                                        f"{b_world.objects[have[b_pick]].color} in B's world model")
        return out
    if b_target is not None and b_pick is None:
        out.update(cause="false_positive", object=b_target, detail="B's target is no true object")
        return out
    moved = WorldModel(objects=[replace(o, center=np.array([*by_id[match[i]].center[:2], o.center[2]]),
                                        scene=by_id[match[i]].scene, color=by_id[match[i]].color) if i in match else o
                                for i, o in enumerate(b_world.objects)], robot_pose=b_world.robot_pose)
    again = match.get(index.get(_pick(nlu, text, moved), -1))
    if again == want_obs:
        out.update(cause="position", detail=f"with true positions B's world model gives {want_obs}")
    else:
        out.update(cause="grounding", detail=f"with true positions B's world model still gives {again or '-'}")
    return out


def cause_counts(rows: list[dict]) -> dict:
    """Per cause: how many rows missed for it, and the objects it names (with counts)."""
    out: dict[str, dict] = {}
    for r in rows:
        c = r.get("miss")
        if not c:
            continue
        e = out.setdefault(c["cause"], {"n": 0, "objects": {}})
        e["n"] += 1
        key = c["object"] or "-"
        e["objects"][key] = e["objects"].get(key, 0) + 1
    return dict(sorted(out.items(), key=lambda kv: CAUSES.index(kv[0]) if kv[0] in CAUSES else 99))
