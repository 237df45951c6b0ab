"""Positional constraints: reading them and resolving them against a trajectory.

A constraints file (YAML) holds a list under ``constraints:``. Each entry
names one sample, by ``index`` (0-based; negative counts from the end, so
-1 is the last sample; ``start`` and ``end`` are accepted too) or by
``time`` (the nearest sample; needs a time column), and gives either an
absolute ``position`` or an ``offset`` from the sample's input position,
plus an optional ``weight`` (soft constraints). An optional top-level
``align: [indices]`` chooses the constrained samples that drive the
alignment (default: all).

A CSV form is accepted too: a header ``index,<coordinate columns>`` (and
optionally ``weight``), one absolute position per row.
"""

from __future__ import annotations

import dataclasses
import math
from typing import IO, Any

import numpy as np

from laptraj.errors import ConstraintError, InputError
from laptraj.io.yamlfile import line_of, load_yaml
from laptraj.trajectory import Trajectory

_ENTRY_KEYS = {"index", "time", "position", "offset", "weight"}
_ALIASES = {"start": 0, "end": -1, "first": 0, "last": -1}


@dataclasses.dataclass(frozen=True)
class Constraint:
    """One constraint as written in a file."""

    where: str
    index: int | None = None
    time: float | None = None
    position: tuple[float, ...] | None = None
    offset: tuple[float, ...] | None = None
    weight: float = 1.0


@dataclasses.dataclass(frozen=True)
class ConstraintSet:
    """All constraints of one file, and the samples chosen for alignment."""

    source: str
    constraints: tuple[Constraint, ...]
    align: tuple[int, ...] | None = None
    align_where: str = ""
    #: Coordinate names of the positions (CSV form), matched by name.
    columns: tuple[str, ...] | None = None


@dataclasses.dataclass(frozen=True)
class Resolved:
    """Constraints as plain arrays for one trajectory.

    Attributes
    ----------
    indices : ndarray of int, shape (k,)
        Sorted, unique, non-negative sample indices.
    targets : ndarray, shape (k, d)
    weights : ndarray, shape (k,)
    align_mask : ndarray of bool, shape (k,)
    """

    indices: np.ndarray
    targets: np.ndarray
    weights: np.ndarray
    align_mask: np.ndarray


def empty(source: str = "no constraints") -> ConstraintSet:
    """A set without constraints."""
    return ConstraintSet(source, ())


def read_constraints(stream: IO[str], source: str, fmt: str = "yaml") -> ConstraintSet:
    """Read a constraints file (YAML, or CSV with ``fmt="csv"``)."""
    text = stream.read()
    if text.startswith("\ufeff"):
        text = text[1:]
    if not text.strip():
        raise InputError(f"{source}: the constraints file is empty")
    if fmt == "csv":
        return _read_csv(text, source)
    data = load_yaml(text, source)
    if isinstance(data, list):
        data = {"constraints": data}
    if not isinstance(data, dict) or "constraints" not in data:
        raise InputError(f"{source}: expected a mapping with a 'constraints' list")
    unknown = sorted(set(data) - {"constraints", "align"})
    if unknown:
        raise InputError(f"{line_of(data, source)}: unknown key {unknown[0]!r} "
                         "(expected constraints, align)")
    entries = data["constraints"]
    if not isinstance(entries, list):
        raise InputError(f"{line_of(data, source)}: 'constraints' must be a list")
    constraints = tuple(_entry(e, i, source, line_of(entries, source))
                        for i, e in enumerate(entries))
    align = None
    align_where = ""
    if "align" in data and data["align"] is not None:
        raw = data["align"]
        align_where = line_of(raw, source) if getattr(raw, "line", 0) else line_of(data, source)
        if not isinstance(raw, list) or not raw:
            raise InputError(f"{align_where}: 'align' must be a non-empty list of sample indices")
        align = tuple(_index(v, f"{align_where}: align") for v in raw)
    return ConstraintSet(source, constraints, align, align_where)


def _entry(entry: Any, i: int, source: str, list_where: str) -> Constraint:
    where = f"{line_of(entry, source) if getattr(entry, 'line', 0) else list_where}: " \
        f"constraints[{i}]"
    if not isinstance(entry, dict):
        raise InputError(f"{where}: expected a mapping with index/time and position/offset")
    unknown = sorted(set(entry) - _ENTRY_KEYS)
    if unknown:
        raise InputError(f"{where}: unknown key {unknown[0]!r} "
                         f"(expected {', '.join(sorted(_ENTRY_KEYS))})")
    if ("index" in entry) == ("time" in entry):
        raise InputError(f"{where}: give exactly one of 'index' or 'time'")
    if ("position" in entry) == ("offset" in entry):
        raise InputError(f"{where}: give exactly one of 'position' or 'offset'")
    index = _index(entry["index"], f"{where}: index") if "index" in entry else None
    time = _number(entry["time"], f"{where}: time") if "time" in entry else None
    vector_key = "position" if "position" in entry else "offset"
    vector = _vector(entry[vector_key], f"{where}: {vector_key}")
    weight = 1.0
    if "weight" in entry:
        weight = _number(entry["weight"], f"{where}: weight")
        if weight <= 0:
            raise InputError(f"{where}: weight must be positive, got {weight!r}")
    return Constraint(
        where=where,
        index=index,
        time=time,
        position=vector if vector_key == "position" else None,
        offset=vector if vector_key == "offset" else None,
        weight=weight,
    )


def _index(value: Any, where: str) -> int:
    if isinstance(value, str) and value in _ALIASES:
        return _ALIASES[value]
    if isinstance(value, bool) or not isinstance(value, int):
        if isinstance(value, float) and value.is_integer():
            return int(value)
        raise InputError(f"{where}: expected a whole sample number (or start/end), got {value!r}")
    return value


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"{where}: expected a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise InputError(f"{where}: expected a finite number, got {value!r}")
    return value


def _vector(value: Any, where: str) -> tuple[float, ...]:
    if not isinstance(value, list) or not value:
        raise InputError(f"{where}: expected a list of coordinates, got {value!r}")
    return tuple(_number(v, f"{where}[{j}]") for j, v in enumerate(value))


def _read_csv(text: str, source: str) -> ConstraintSet:
    lines = [(i + 1, line) for i, line in enumerate(text.splitlines())
             if line.strip() and not line.lstrip().startswith("#")]
    if not lines:
        raise InputError(f"{source}: no header row")
    header_line, header = lines[0]
    names = [c.strip() for c in header.split(",")]
    if "index" not in names:
        raise InputError(f"{source}:{header_line}: a CSV constraints file needs a header "
                         "'index,<coordinate columns>'")
    coords = [j for j, c in enumerate(names) if c not in ("index", "weight")]
    if not coords:
        raise InputError(f"{source}:{header_line}: no coordinate columns after 'index'")
    out = []
    for number, line in lines[1:]:
        where = f"{source}:{number}"
        cells = [c.strip() for c in line.split(",")]
        if len(cells) != len(names):
            raise InputError(f"{where}: expected {len(names)} values, got {len(cells)}")
        index = _index(_csv_value(cells[names.index("index")], where, "index"), f"{where}: index")
        weight = 1.0
        if "weight" in names:
            weight = _csv_value(cells[names.index("weight")], where, "weight")
            if weight <= 0:
                raise InputError(f"{where}: weight must be positive, got {weight!r}")
        position = tuple(_csv_value(cells[j], where, names[j]) for j in coords)
        out.append(Constraint(where=where, index=index, position=position, weight=weight))
    return ConstraintSet(source, tuple(out), align_where=f"{source}:{header_line}",
                         columns=tuple(names[j] for j in coords))


def _csv_value(cell: str, where: str, name: str) -> Any:
    if name == "index" and cell in _ALIASES:
        return cell
    try:
        value = float(cell)
    except ValueError:
        raise InputError(f"{where}: column {name!r}: not a number: {cell!r}") from None
    if not math.isfinite(value):
        raise InputError(f"{where}: column {name!r}: not a finite number: {cell!r}")
    if name == "index":
        if not value.is_integer():
            raise InputError(f"{where}: index must be a whole number, got {cell!r}")
        return int(value)
    return value


def resolve(constraints: ConstraintSet, trajectory: Trajectory) -> Resolved:
    """Turn constraints into sorted index and target arrays for ``trajectory``.

    Raises
    ------
    ConstraintError
        Index out of range, a time without a time column, a dimension that
        does not match, or two constraints moving one sample to different
        places.
    """
    n, d = trajectory.n, trajectory.d
    order = _column_order(constraints, trajectory)
    chosen: dict[int, tuple[np.ndarray, float, str]] = {}
    for c in constraints.constraints:
        i = _sample(c, trajectory)
        vector = c.position if c.position is not None else c.offset
        assert vector is not None
        if order is not None:
            vector = tuple(vector[j] for j in order)
        if len(vector) != d:
            raise ConstraintError(
                f"{c.where}: has {len(vector)} coordinates, the trajectory has {d} "
                f"({', '.join(trajectory.coordinate_columns)})"
            )
        target = np.array(vector, dtype=float)
        if c.offset is not None:
            target = trajectory.points[i] + target
        if i in chosen:
            other, weight, where = chosen[i]
            what = "targets" if not np.array_equal(other, target) else "weights"
            if what == "targets" or weight != c.weight:
                raise ConstraintError(
                    f"{c.where}: conflicts with {where.split(': ')[-1]}: both constrain "
                    f"sample {i} but with different {what}"
                )
            continue
        chosen[i] = (target, c.weight, c.where)
    indices = np.array(sorted(chosen), dtype=np.intp)
    targets = np.array([chosen[i][0] for i in indices], dtype=float).reshape(len(indices), d)
    weights = np.array([chosen[i][1] for i in indices], dtype=float)
    mask = np.ones(len(indices), dtype=bool)
    if constraints.align is not None:
        wanted = set()
        for raw in constraints.align:
            i = raw + n if raw < 0 else raw
            if not 0 <= i < n or i not in chosen:
                raise ConstraintError(
                    f"{constraints.align_where}: align lists sample {raw}, which has no "
                    "constraint (align chooses among the constrained samples)"
                )
            wanted.add(i)
        mask = np.isin(indices, sorted(wanted))
    if not np.all(np.isfinite(targets)):
        raise ConstraintError(f"{constraints.source}: constraint targets are not finite")
    return Resolved(indices, targets, weights, mask)


def _column_order(constraints: ConstraintSet, trajectory: Trajectory) -> list[int] | None:
    """Positions of the trajectory's coordinates among the file's columns."""
    if constraints.columns is None:
        return None
    names = trajectory.coordinate_columns
    where = constraints.align_where or constraints.source
    for column in constraints.columns:
        if column not in names:
            raise ConstraintError(f"{where}: column {column!r} is not a coordinate of the "
                                  f"trajectory ({', '.join(names)})")
    for name in names:
        if name not in constraints.columns:
            raise ConstraintError(f"{where}: no column for the trajectory's coordinate {name!r}")
    return [constraints.columns.index(name) for name in names]


def _sample(c: Constraint, trajectory: Trajectory) -> int:
    n = trajectory.n
    if c.index is not None:
        i = c.index + n if c.index < 0 else c.index
        if not 0 <= i < n:
            raise ConstraintError(
                f"{c.where}: index {c.index} is out of range for {n} samples "
                f"(valid: 0..{n - 1} or -{n}..-1)"
            )
        return i
    if trajectory.times is None:
        raise ConstraintError(f"{c.where}: 'time' needs a time column (t or time) in the "
                              "trajectory; use 'index' instead")
    times = trajectory.times
    if not times[0] <= c.time <= times[-1]:
        raise ConstraintError(
            f"{c.where}: time {c.time!r} is outside the trajectory's times "
            f"[{float(times[0])!r}, {float(times[-1])!r}]"
        )
    return int(np.argmin(np.abs(times - c.time)))
