"""``nlu-server bench command-variants``: every command of the command sets said again the ways people
wrap a command (a vocative, politeness, "right now", "go ahead and", another verb of going), and how
many of them then command something else than the command said plainly.

A wrapped command may be refused where the plain one grounds ("turn right now" may be "turn, right
now"), but it must never become another command: "turn left right now" turned right, "go ahead and
turn left" drove 1 m forward first, "robot, go to the first chair" went to the nearest chair — each
found this way (third blind check). A question is left out (wrapping changes what it asks).
"""
from __future__ import annotations

import re
from collections.abc import Callable

from experiments.commands import SETS, load_commands
from nlu_server.nlu import NLU
from nlu_server.places import SitePlaces
from shared.site import load_site, site_path
from shared.world import true_world


def _go_to(verb: str) -> Callable[[str], str]:
    return lambda t: re.sub(r"\bgo to\b", verb, t)


VARIANTS: dict[str, Callable[[str], str]] = {
    "please …": lambda t: "please " + t, "… please": lambda t: t + " please", "can you …": lambda t: "can you " + t,
    "hey robot, …": lambda t: "hey robot, " + t, "…, thanks": lambda t: t + ", thanks",
    "could you …?": lambda t: "could you " + t + "?", "ok …": lambda t: "ok " + t, "UPPER CASE": str.upper,
    "um …": lambda t: "um " + t, "… now": lambda t: t + " now", "robot, …": lambda t: "robot, " + t,
    "… asap": lambda t: t + " asap", "… if you can": lambda t: t + " if you can",
    "i need you to …": lambda t: "i need you to " + t, "would you mind …": lambda t: "would you mind " + t,
    "… right now": lambda t: t + " right now", "… for me please": lambda t: t + " for me please",
    "go ahead and …": lambda t: "go ahead and " + t, "alright …": lambda t: "alright " + t,
    "… immediately": lambda t: t + " immediately", "… buddy": lambda t: t + " buddy",
    "no commas": lambda t: t.replace(",", ""), "no 'the'": lambda t: re.sub(r"\bthe ", "", t),
    "drive to": _go_to("drive to"), "head over to": _go_to("head over to"), "navigate to": _go_to("navigate to"),
    "make your way to": _go_to("make your way to"), "& for and": lambda t: t.replace(" and ", " & "),
    "you …": lambda t: "you " + t, "… straight away": lambda t: t + " straight away", "just …": lambda t: "just " + t,
    "pls …": lambda t: "pls " + t, "… if possible": lambda t: t + " if possible", "walk to": _go_to("walk to"),
    "go over to": _go_to("go over to"), "… and that's it": lambda t: t + " and that's it",
    "… over": lambda t: t + " over", "hey you, …": lambda t: "hey you, " + t,
    "i'd appreciate it if you would …": lambda t: "i'd appreciate it if you would " + t,
    "Title Case": str.title, "then → after that": lambda t: t.replace(" then ", " after that "),
    "can you go ahead and …": lambda t: "can you go ahead and " + t, "robot, … right now": lambda t: "robot, " + t + " right now",
    "you … for me please": lambda t: "you " + t + " for me please",
}
QUESTION_STARTS = ("where", "what", "is ", "are ", "do ", "does", "can ", "could ", "would ", "how", "who", "why",
                   "which")


def goals(cmd: dict | None) -> list | None:
    """What a command makes the robot do, step by step: object ids, places, motions and their amounts."""
    if cmd is None:
        return None
    return [(s.get("target") or {}).get("id") or s.get("place") or (s["action"], s.get("distance_m"), s.get("angle_deg"))
            for s in cmd.get("steps") or [cmd]]


def run_variants(which: tuple[str, ...] = SETS, sites: tuple[str, ...] = ("site1", "site2"),
                 variants: dict[str, Callable[[str], str]] | None = None, nlu: NLU | None = None,
                 progress: bool = False) -> dict:
    """Per variant, the wrapped commands that command something else than the plain one (with examples)."""
    nlu = nlu or NLU.load()
    variants = variants or VARIANTS
    texts = sorted({d["text"] for w in which for d in load_commands(w)
                    if not d["text"].lower().startswith(QUESTION_STARTS)})
    changed: dict[str, list] = {name: [] for name in variants}
    said = 0
    for site in sites:
        st = load_site(site_path(site))
        world, places = true_world(st, st.start), SitePlaces(st)
        lines = texts
        if progress:
            from rich.progress import track

            lines = track(texts, description=f"{site}: {len(texts)} commands x {len(variants)} wrappings")
        for t in lines:
            plain = goals(nlu.understand(t, world, places)["command"])
            for name, wrap in variants.items():
                got = goals(nlu.understand(wrap(t), world, places)["command"])
                said += 1
                if got is not None and got != plain:
                    changed[name].append({"site": site, "text": t, "said": wrap(t), "plain": plain, "got": got})
    return {"commands": len(texts), "sites": list(sites), "said": said,
            "changed": sum(len(v) for v in changed.values()), "per_variant": changed}
