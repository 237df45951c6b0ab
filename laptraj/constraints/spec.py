"""Constraints as written in a file, before they meet a trajectory.

Every value here is plain data (numbers and tuples) with ``where``, the
``file:line: entry`` that error messages name. Each kind of constraint keeps
what it read under its own name: ``Constraint.parts[kind]`` for a key of a
``constraints:`` entry, ``ConstraintSet.parts[kind]`` for a top-level key.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from laptraj._records import record


@record(frozen=True)
class Constraint:
    """One entry of ``constraints:``: a sample, and what holds there.

    ``position``/``offset``/``weight`` are the equality (or, with a
    tolerance, ball) target as in earlier versions; ``parts`` holds what the
    other kinds read from the entry (region, direction, ...), by kind name.
    """

    where: str
    index: int | None = None
    time: float | None = None
    position: tuple[float, ...] | None = None
    offset: tuple[float, ...] | None = None
    weight: float = 1.0
    parts: Mapping[str, Any] = dataclasses.field(default_factory=dict)


@record(frozen=True)
class ConstraintSet:
    """All constraints of one file, and the samples chosen for alignment."""

    source: str
    constraints: tuple[Constraint, ...]
    align: tuple[int, ...] | None = None
    align_where: str = ""
    #: Coordinate names of the positions (CSV form), matched by name.
    columns: tuple[str, ...] | None = None
    #: What the kinds read from top-level keys (obstacles, bounds, ...), by kind name.
    parts: Mapping[str, Any] = dataclasses.field(default_factory=dict)


def empty(source: str = "no constraints") -> ConstraintSet:
    """A set without constraints."""
    return ConstraintSet(source, ())
