"""The four perception modes of the paper's Tables 1–2, one enum for the whole system.

A mode decides which world model the perception workers are asked for:

- ``b`` (table name ``B``): every scene label, every classifier (the exhaustive world model Υ);
- ``of`` (``OF``): observation filtering, the instruction's scene labels, every classifier;
- ``ap`` (``AP``): adaptive perception, every label, the instruction's classifiers;
- ``of+ap`` (``OF+AP``): both (the compact world model Υ*).

The enum's values are the lower-case names that travel in an instruction request
(``InstructRequest.mode``) and that the command lines accept; the upper-case table names
head the paper's tables, the benchmark reports and the perception worker's bench.
"""
from __future__ import annotations

from enum import StrEnum
from typing import Literal


class Mode(StrEnum):
    B = "b"
    OF = "of"
    AP = "ap"
    OF_AP = "of+ap"

    @property
    def table_name(self) -> str:
        """The paper's spelling: ``B``, ``OF``, ``AP`` or ``OF+AP``."""
        return self.value.upper()

    @property
    def filters_observations(self) -> bool:
        """Whether only the observations under the instruction's scene labels are used (OF)."""
        return self in (Mode.OF, Mode.OF_AP)

    @property
    def adapts_perception(self) -> bool:
        """Whether only the instruction's classifiers are run (AP)."""
        return self in (Mode.AP, Mode.OF_AP)

    @classmethod
    def parse(cls, name: str | Mode) -> Mode:
        """The mode called ``name`` on the wire and on command lines (``of+ap``); a
        :class:`ValueError` that lists the names for anything else."""
        return _lookup(name, {m.value: m for m in cls})

    @classmethod
    def from_table_name(cls, name: str | Mode) -> Mode:
        """The mode whose table name is ``name`` (``OF+AP``); a :class:`ValueError` that lists
        the table names for anything else."""
        return _lookup(name, {m.table_name: m for m in cls})


def _lookup(name: str | Mode, by_name: dict[str, Mode]) -> Mode:
    if isinstance(name, Mode):
        return name
    if isinstance(name, str) and name in by_name:
        return by_name[name]
    raise ValueError(f"unknown mode {name!r}; expected one of {', '.join(by_name)}")


WIRE_NAMES: tuple[str, ...] = tuple(m.value for m in Mode)
TABLE_NAMES: tuple[str, ...] = tuple(m.table_name for m in Mode)

#: The type of a message's mode field: exactly the wire names, as plain strings.
ModeName = Literal[WIRE_NAMES]  # type: ignore[valid-type]
