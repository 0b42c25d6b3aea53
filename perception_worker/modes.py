"""The four perception modes of the paper's Tables 1–2 (:class:`shared.modes.Mode`) as
(z*, P*) for an instruction of the paper's tables.

- B: every classifier on every observation (``ALL_CLASSIFIERS``, all labels);
- OF: observation filtering only (the instruction's labels, every classifier);
- AP: adaptive perception only (all labels, the instruction's classifiers);
- OF+AP: both.

The instruction's classifiers (AP) are ``detector(<cls>)`` for its classes, ``pose`` (the
grounding needs positions), ``denoise`` and ``bbox`` (this pipeline's centre estimate needs
them: without ``denoise`` the background in the box pulls the centre away, without ``bbox``
the centre is the visible surface's, not the object's), and ``color`` only when the
instruction names a colour.
"""
from __future__ import annotations

import json
from pathlib import Path

from shared.modes import TABLE_NAMES, Mode
from shared.vocabulary import ALL_CLASSIFIERS, detector_symbol

MODES = TABLE_NAMES  # the modes by their table names, in the tables' order (the benchmarks iterate them)
PAPER_INSTRUCTIONS = Path(__file__).resolve().parent.parent / "corpus" / "paper_instructions.json"


def paper_instructions(site: str) -> list[dict]:
    return json.loads(PAPER_INSTRUCTIONS.read_text())[site]


def adaptive_classifiers(instruction: dict) -> list[str]:
    out = [detector_symbol(c) for c in instruction["classes"]] + ["denoise", "bbox", "pose"]
    return out + (["color"] if instruction.get("color") else [])


def request_for(instruction: dict, mode: str | Mode) -> tuple[list[str] | None, list[str]]:
    """(scenes or None for all, classifiers) of ``instruction`` under ``mode`` (its table
    name, ``OF+AP``, or a :class:`Mode`)."""
    mode = Mode.from_table_name(mode)
    scenes = list(instruction["scenes"]) if mode.filters_observations else None
    classifiers = adaptive_classifiers(instruction) if mode.adapts_perception else list(ALL_CLASSIFIERS)
    return scenes, classifiers
