"""``nlu-server bench commands``: commands in the styles people use, each with its expected outcome
on each site (issue 27), and how the NLU answers them.

The sets are ``corpus/commands/tune.jsonl`` (what the boundary was developed against) and
``corpus/commands/heldout.jsonl`` (written before it was first run, kept apart from all tuning).
A line is ``{"kind", "text", "both" | "site1" | "site2": expected}``; an expected outcome is one of

- ``{"obj": {"cls", "color", "region", "rel", "ordinal", "landmark": [rel, cls, color]}}``: a trip to
  the object that meaning picks in the site's true objects from its start pose (computed here from
  the site file with :func:`nlu_server.worldview.referents`, never with the models; where several
  fit and nothing singles one out, the documented policy: the nearest);
- ``{"place": label}``, ``{"stop": true}``, ``{"motion": {"action", "distance_m" | "angle_deg"}}``,
  ``{"plan": [expected, …]}``;
- ``{"refuse": code | [codes], "names": word}``: no command, a reason with that code (one of them)
  whose sentence names ``word``; ``"answer": {"obj": …}`` also wants a where-question answered with
  that object.

Each answer is one of: **right ground** (the expected command), **right refusal** (no command, the
expected code, naming what it should), **wrong command** (a command that was not asked for: a
refusal or another command expected), **unclear refusal** (no command where one was expected, or a
refusal with another code or not naming its word).
"""
from __future__ import annotations

import json
import math
from collections import defaultdict
from pathlib import Path

import numpy as np

from nlu_server import symbols as sy
from nlu_server.derivation import compact_world
from nlu_server.nlu import NLU
from nlu_server.places import SitePlaces
from nlu_server.worldview import Constraints, WorldArrays, referents
from shared.geometry import Pose2D
from shared.site import load_site, site_path
from shared.world import WorldModel, true_world

COMMANDS_DIR = Path(__file__).resolve().parent.parent / "corpus" / "commands"
SETS = ("tune", "heldout", "blind", "open", "blind2", "blind3")
OUTCOMES = ("right ground", "right refusal", "wrong command", "unclear refusal")


def load_commands(which: str) -> list[dict]:
    path = COMMANDS_DIR / f"{which}.jsonl"
    return [json.loads(ln) for ln in path.read_text().splitlines() if ln.strip() and not ln.startswith("//")]


def expected_for(line: dict, site: str) -> dict:
    e = line.get(site, line.get("both"))
    if e is None:
        raise ValueError(f"command {line['text']!r} has no expected outcome for {site}")
    return e


def _pick(world, spec: dict) -> str | None:
    """The object id a target spec picks (None: nothing fits; 'ambiguous' for an unsingled landmark)."""
    wa = WorldArrays(world)
    c = Constraints(types={spec["cls"]})
    if spec.get("color"):
        c.colors.add(spec["color"])
    if spec.get("region"):
        c.regions.add(spec["region"])
    if spec.get("ordinal"):
        c.ordinals.add(int(spec["ordinal"]))
    if spec.get("landmark"):
        rel, lcls, lcol = spec["landmark"]
        lm = _pick(world, {"cls": lcls, "color": lcol, "rel": "only"})
        if lm is None or lm == "ambiguous":
            return lm
        c.relatives.add((rel, lm))
    elif spec.get("rel") in ("nearest", "farthest"):
        c.relations.add(spec["rel"])
    mask = referents(c, wa)
    ids = [world.objects[i].id for i in np.flatnonzero(mask)]
    if not ids:
        return None
    if len(ids) == 1:
        return ids[0]
    if spec.get("rel") == "only":
        return "ambiguous"
    rp = world.robot_pose  # the policy for "the X" where several fit: the nearest
    return min(ids, key=lambda i: math.hypot(world.by_id(i).center[0] - rp.x, world.by_id(i).center[1] - rp.y))


def _matches(got: dict | None, want: dict, world) -> bool:
    if got is None:
        return False
    if "plan" in want:  # each step's "the X" from where the robot is by then (the same policy)
        if got.get("action") != "plan" or len(got["steps"]) != len(want["plan"]):
            return False
        here = world
        for g, w in zip(got["steps"], want["plan"]):
            if not _matches(g, w, here):
                return False
            at = (g.get("target") or {}).get("center") or g.get("goal")
            if at is not None:
                here = WorldModel(objects=world.objects, robot_pose=Pose2D(float(at[0]), float(at[1]), 0.0))
        return True
    if "stop" in want:
        return got.get("action") == "stop"
    if "place" in want:
        return got.get("action") == "navigate" and got.get("place") == want["place"]
    if "motion" in want:
        m = want["motion"]
        return all(got.get(k) == v for k, v in m.items())
    if "obj" in want:
        return got.get("action") == "navigate" and (got.get("target") or {}).get("id") == _pick(world, want["obj"])
    raise ValueError(f"unknown expected outcome {want}")


def judge(r: dict, want: dict, world) -> str:
    """One of :data:`OUTCOMES` for the NLU's answer ``r`` (``NLU.understand``) to an expected outcome."""
    cmd = r.get("command")
    if "refuse" in want:
        if cmd is not None:
            return "wrong command"
        codes = want["refuse"] if isinstance(want["refuse"], list) else [want["refuse"]]
        why = (r.get("no_match") or "").lower()
        ok = r.get("code") in codes and (not want.get("names") or want["names"].lower() in why)
        if ok and want.get("answer"):
            ok = _pick(world, want["answer"]["obj"]) in (r.get("answer") or "")
        return "right refusal" if ok else "unclear refusal"
    if cmd is None:
        return "unclear refusal"
    return "right ground" if _matches(cmd, want, world) else "wrong command"


def _same_under_of_ap(nlu: NLU, text: str, r: dict, world, places) -> bool | None:
    """For a trip to objects: does the compact world Υ*(z*, P*) give the same command as the whole
    one (B)? (None for anything else.) The policy for "the X" must not depend on the mode."""
    cmd = r.get("command")
    if cmd is None or not any(s.get("target") for s in (cmd.get("steps") or [cmd])):
        return None
    parsed = nlu.parse(text)
    scenes, classifiers = nlu.infer_scenes(parsed), nlu.infer_classifiers(parsed)
    small = compact_world(world, [sy.scene(s) for s in scenes], classifiers)
    return _goals(nlu.ground(parsed, small, places).command) == _goals(cmd)


def _goals(cmd: dict | None) -> list | None:
    """A command's goals: object ids and places, in order (what the robot drives to)."""
    if cmd is None:
        return None
    return [(s.get("target") or {}).get("id") or s.get("place") or s.get("action") for s in (cmd.get("steps") or [cmd])]


def run_commands(which: str = "all", sites: tuple[str, ...] = ("site1", "site2"), nlu: NLU | None = None) -> dict:
    """Every command of the set(s) on every site: per kind, how many of each outcome; the issue's
    numbers (commands not asked for, groundable requests refused, refused actions naming the action)."""
    nlu = nlu or NLU.load()
    lines = [(w, d) for w in (SETS if which == "all" else (which,)) for d in load_commands(w)]
    per: dict[str, dict[str, dict[str, int]]] = defaultdict(lambda: defaultdict(lambda: dict.fromkeys(OUTCOMES, 0)))
    rows = []
    actions = named = 0
    for site in sites:
        st = load_site(site_path(site))
        world, places = true_world(st, st.start), SitePlaces(st)
        for w, d in lines:
            want = expected_for(d, site)
            r = nlu.understand(d["text"], world, places)
            out = judge(r, want, world)
            per[w][d["kind"]][out] += 1
            if want.get("refuse") == "unsupported_action":
                actions += 1
                named += r.get("code") == "unsupported_action" and bool(want.get("names")) and \
                    want["names"].lower() in (r.get("no_match") or "").lower()
            rows.append({"set": w, "site": site, "kind": d["kind"], "text": d["text"], "expected": want,
                         "outcome": out, "code": r.get("code"), "command": r.get("command"),
                         "no_match": r.get("no_match"), "seconds": r["timings"]["total"],
                         "same_under_of_ap": _same_under_of_ap(nlu, d["text"], r, world, places)})
    totals = {w: {o: sum(k[o] for k in per[w].values()) for o in OUTCOMES} for w in per}
    trips = [r for r in rows if r["same_under_of_ap"] is not None]
    secs = sorted(r["seconds"] for r in rows)
    return {"sites": list(sites), "sets": {w: {"kinds": {k: dict(v) for k, v in per[w].items()}, "total": totals[w]}
                                           for w in per},
            "numbers": {"commands_not_asked_for": sum(r["outcome"] == "wrong command" for r in rows),  # answers
                        "groundable_refused": len({r["text"] for r in rows if r["outcome"] == "unclear refusal"
                                                   and "refuse" not in r["expected"]}),
                        "groundable_refused_answers": sum(r["outcome"] == "unclear refusal"
                                                          and "refuse" not in r["expected"] for r in rows),
                        "refused_actions_naming_the_action": f"{named}/{actions}",
                        "same_command_under_of_ap": f"{sum(r['same_under_of_ap'] for r in trips)}/{len(trips)}",
                        "lines": len(lines), "answers": len(rows),
                        "latency_ms_median": round(1e3 * secs[len(secs) // 2], 3) if secs else None},
            "rows": rows}


def plot_commands(report: dict, path: Path) -> Path:
    """Per kind and set, the four outcomes as stacked bars (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = {"right ground": "#2e7d32", "right refusal": "#81c784", "wrong command": "#c62828",
               "unclear refusal": "#f9a825"}
    sets = list(report["sets"])
    fig, axes = plt.subplots(1, len(sets), figsize=(6.5 * len(sets), 5.5), squeeze=False)
    for ax, w in zip(axes[0], sets):
        kinds = sorted(report["sets"][w]["kinds"])
        left = np.zeros(len(kinds))
        for o in OUTCOMES:
            v = np.array([report["sets"][w]["kinds"][k][o] for k in kinds], float)
            ax.barh(kinds, v, left=left, color=colours[o], label=o)
            left += v
        t = report["sets"][w]["total"]
        ax.set_title(f"{w}: {sum(t.values())} answers ({', '.join(report['sites'])}); "
                     f"{t['wrong command']} wrong, {t['unclear refusal']} unclear")
        ax.set_xlabel("answers")
        ax.invert_yaxis()
    axes[0][0].legend(loc="lower right")
    fig.suptitle("nlu-server bench commands: people's commands, expected outcome per site")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

