"""Symbols of the three symbol spaces (docs/architecture.md, "The three DCGs"), written as strings.

* scene semantics Γz: ``scene(<label>)``
* perception Γp: ``detector(<class>)``, ``color``, ``pose``, ``bbox``, ``denoise``
* grounding Γs: ``object(<id>)``, ``object_type(<cls>)``, ``color(<c>)``, ``region(<scene>)``,
  ``spatial_relation(nearest|farthest)``, ``navigate(target=<id>)``

A symbol is a plain string so corpora, JSON replies and logs show it as it is; these helpers
build and take them apart.
"""
from __future__ import annotations

import re

from shared.vocabulary import ALL_CLASSIFIERS, COLORS, OBJECT_CLASSES, SCENE_LABELS

RELATIONS: tuple[str, ...] = ("nearest", "farthest")

_SYM = re.compile(r"^([a-z_]+)(?:\((.*)\))?$")


def scene(label: str) -> str:
    return f"scene({label})"


def obj(oid: str) -> str:
    return f"object({oid})"


def object_type(cls: str) -> str:
    return f"object_type({cls})"


def color(c: str) -> str:
    return f"color({c})"


def region(label: str) -> str:
    return f"region({label})"


def relation(r: str) -> str:
    return f"spatial_relation({r})"


def navigate(oid: str) -> str:
    return f"navigate(target={oid})"


def split(sym: str) -> tuple[str, str | None]:
    """``"object_type(cup)"`` → ``("object_type", "cup")``; ``"navigate(target=o7)"`` → ``("navigate", "o7")``."""
    m = _SYM.match(sym.strip())
    if not m:
        raise ValueError(f"not a symbol: {sym!r}")
    kind, arg = m.group(1), m.group(2)
    if arg is not None and arg.startswith("target="):
        arg = arg[len("target="):]
    return kind, arg


SCENE_SPACE: tuple[str, ...] = tuple(scene(l) for l in SCENE_LABELS)
PERCEPTION_SPACE: tuple[str, ...] = ALL_CLASSIFIERS
PROPERTY_SPACE: tuple[str, ...] = (
    tuple(object_type(c) for c in OBJECT_CLASSES)
    + tuple(color(c) for c in COLORS)
    + tuple(region(l) for l in SCENE_LABELS)
    + tuple(relation(r) for r in RELATIONS)
)
"""The world-independent part of Γs (the object and navigate symbols depend on the world)."""
