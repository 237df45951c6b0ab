"""Trajectory files: CSV and YAML readers and writers on text streams.

CSV: a header row of column names, then one row per sample. An optional
time column is named ``t`` or ``time``. Lines starting with ``#`` and blank
lines are skipped; a UTF-8 byte-order mark is accepted.

YAML: a mapping with ``columns: [x, y, ...]``, ``points: [[...], ...]`` and
optionally ``t: [...]``.
"""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Sequence
from typing import IO

import numpy as np

from laptraj.errors import InputError
from laptraj.io.yamlfile import line_of, load_yaml
from laptraj.trajectory import TIME_COLUMNS, Trajectory

FORMATS = ("csv", "yaml")

# Headers may be long (many columns); the csv module's default limit is 131072.
csv.field_size_limit(2**31 - 1)
_EXTENSIONS = {".csv": "csv", ".yaml": "yaml", ".yml": "yaml"}


def format_from_name(name: str, given: str | None = None) -> str:
    """The file format: ``given`` if set, else from the extension, else CSV."""
    if given:
        if given not in FORMATS:
            raise InputError(f"unknown format {given!r}; expected one of {', '.join(FORMATS)}")
        return given
    ext = os.path.splitext(name)[1].lower()
    return _EXTENSIONS.get(ext, "csv")


def read_trajectory(stream: IO[str], source: str, fmt: str = "csv", **layout) -> Trajectory:
    """Read a trajectory from a text stream.

    Parameters
    ----------
    stream : text stream
    source : str
        Name used in error messages (a path, or ``<stdin>``).
    fmt : {"csv", "yaml"}
    **layout
        ``orientation`` and ``normalize``, passed to :meth:`Trajectory.from_table`.
    """
    text = stream.read()
    if text.startswith("\ufeff"):
        text = text[1:]
    if not text.strip():
        raise InputError(f"{source}: the file is empty")
    if fmt == "yaml":
        return _read_yaml(text, source, **layout)
    return _read_csv(text, source, **layout)


# ------------------------------------------------------------------- CSV


def _read_csv(text: str, source: str, **layout) -> Trajectory:
    lines = text.splitlines()
    header_at = next(
        (i for i, line in enumerate(lines) if line.strip() and not line.lstrip().startswith("#")),
        None,
    )
    if header_at is None:
        raise InputError(f"{source}: no header row (the file has only comments)")
    columns = [c.strip() for c in next(csv.reader([lines[header_at]]))]
    _check_header(columns, source, header_at + 1)
    body = lines[header_at + 1:]
    if not any(line.strip() and not line.lstrip().startswith("#") for line in body):
        raise InputError(f"{source}: header only, no samples")
    table = _parse_fast(body, len(columns))
    if table is None:
        table = _parse_slow(body, columns, source, header_at + 2)
    _check_time_order(columns, table, body, source, header_at + 2)

    def row_source(i: int) -> str:
        rows = (header_at + 2 + k for k, line in enumerate(body)
                if line.strip() and not line.lstrip().startswith("#"))
        return f"{source}:{next(r for k, r in enumerate(rows) if k == i)}"

    return Trajectory.from_table(columns, table, source, row_source=row_source, **layout)


def _check_time_order(columns, table, body, source, first_line) -> None:
    """Name the line of the first sample whose time does not increase."""
    names = [c for c in columns if c in TIME_COLUMNS]
    if len(names) != 1:
        return
    times = table[:, columns.index(names[0])]
    bad = np.flatnonzero(np.diff(times) <= 0)
    if not bad.size:
        return
    i = int(bad[0]) + 1
    rows = (first_line + k for k, line in enumerate(body)
            if line.strip() and not line.lstrip().startswith("#"))
    line = next(r for k, r in enumerate(rows) if k == i)
    raise InputError(
        f"{source}:{line}: time must increase strictly, got {names[0]} = {float(times[i])!r} "
        f"after {float(times[i - 1])!r}"
    )


def _check_header(columns: list[str], source: str, line: int) -> None:
    for j, name in enumerate(columns):
        if not name:
            raise InputError(f"{source}:{line}: column {j + 1} of the header has no name")
        try:
            float(name)
        except ValueError:
            continue
        raise InputError(
            f"{source}:{line}: the first row must name the columns (e.g. x,y,z), got {name!r}"
        )


def _parse_fast(body: list[str], width: int) -> np.ndarray | None:
    """All rows with numpy's C parser; None when anything is unusual."""
    try:
        table = np.loadtxt(io.StringIO("\n".join(body)), delimiter=",", comments="#",
                           ndmin=2, dtype=float)
    except ValueError:
        return None
    if table.shape[1] != width or not np.all(np.isfinite(table)):
        return None
    return table


def _parse_slow(body: list[str], columns: list[str], source: str, first_line: int) -> np.ndarray:
    """Row by row, to report the exact line and column of a bad cell."""
    rows = []
    for offset, line in enumerate(body):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        number = first_line + offset
        cells = line.split("#", 1)[0].split(",")
        if len(cells) != len(columns):
            raise InputError(
                f"{source}:{number}: expected {len(columns)} values, got {len(cells)}"
            )
        row = []
        for name, cell in zip(columns, cells, strict=True):
            try:
                value = float(cell)
            except ValueError:
                raise InputError(
                    f"{source}:{number}: column {name!r}: not a number: {cell.strip()!r}"
                ) from None
            if not math.isfinite(value):
                raise InputError(
                    f"{source}:{number}: column {name!r}: not a finite number: {cell.strip()!r}"
                )
            row.append(value)
        rows.append(row)
    return np.array(rows, dtype=float).reshape(len(rows), len(columns))


# ------------------------------------------------------------------ YAML


def _read_yaml(text: str, source: str, **layout) -> Trajectory:
    data = load_yaml(text, source)
    if not isinstance(data, dict):
        kind = "a list" if isinstance(data, list) else type(data).__name__
        raise InputError(f"{source}: expected a mapping with 'columns' and 'points', got {kind}")
    unknown = sorted(set(data) - {"columns", "points", "t", "time"})
    if unknown:
        raise InputError(f"{line_of(data, source)}: unknown key {unknown[0]!r} "
                         "(expected columns, points, t)")
    columns = data.get("columns")
    if not isinstance(columns, list) or not columns or \
            not all(isinstance(c, str) and c for c in columns):
        raise InputError(f"{line_of(data, source)}: 'columns' must be a list of names")
    if any(c in TIME_COLUMNS for c in columns):
        raise InputError(f"{line_of(columns, source)}: give times under 't', not in 'columns'")
    if "t" in data and "time" in data:
        raise InputError(f"{line_of(data, source)}: give times under 't' or 'time', not both")
    points = data.get("points")
    if not isinstance(points, list) or not points:
        raise InputError(f"{line_of(data, source)}: 'points' must be a non-empty list of rows")
    table = np.empty((len(points), len(columns)))
    for i, row in enumerate(points):
        where = line_of(row, source) if getattr(row, "line", 0) else line_of(points, source)
        if not isinstance(row, list) or len(row) != len(columns):
            got = len(row) if isinstance(row, list) else type(row).__name__
            raise InputError(f"{where}: points[{i}]: expected {len(columns)} values, got {got}")
        for j, value in enumerate(row):
            table[i, j] = _number(value, f"{where}: points[{i}][{j}]")
    times_key = "t" if "t" in data else ("time" if "time" in data else None)
    names = list(columns)
    if times_key is not None:
        times = data[times_key]
        if not isinstance(times, list) or len(times) != len(points):
            raise InputError(f"{line_of(data, source)}: '{times_key}' must list one time "
                             f"per point ({len(points)})")
        tcol = np.array([_number(v, f"{line_of(times, source)}: {times_key}[{i}]")
                         for i, v in enumerate(times)])
        table = np.column_stack([tcol, table])
        names = [times_key, *columns]

    def row_source(i: int) -> str:
        row = points[i]
        return line_of(row, source) if getattr(row, "line", 0) else f"{source}: points[{i}]"

    return Trajectory.from_table(names, table, source, row_source=row_source, **layout)


def _number(value, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"{where}: expected a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise InputError(f"{where}: expected a finite number, got {value!r}")
    return value


# --------------------------------------------------------------- writing


def number_formatter(precision: int | None):
    """A function turning a float into its deterministic text form."""
    if precision is None:
        return repr
    if precision < 1:
        raise InputError(f"precision must be at least 1, got {precision}")
    spec = f".{precision}g"

    def fmt(value: float) -> str:
        text = format(value, spec)
        return "0" if text == "-0" else text

    return fmt


def write_table(stream: IO[str], columns: Sequence[str], table: np.ndarray, fmt: str = "csv",
                precision: int | None = None, times_key: str | None = None,
                exact: Sequence[str] = ()) -> None:
    """Write a table of floats with a header, as CSV or YAML.

    ``times_key`` names the time column: it is always written exactly (never
    rounded by ``precision``), and in YAML it goes under its own key instead
    of inside ``points``. The ``exact`` columns (quaternions, which must stay
    unit) are never rounded either.
    """
    number = number_formatter(precision)
    table = np.asarray(table, dtype=float)
    if fmt == "yaml":
        _write_yaml(stream, list(columns), table, number, times_key, exact)
        return
    header = io.StringIO()
    csv.writer(header, lineterminator="\n").writerow(columns)
    stream.write(header.getvalue())
    formats = [repr if c == times_key or c in exact else number for c in columns]
    for row in table.tolist():
        stream.write(",".join([f(v) for f, v in zip(formats, row, strict=True)]) + "\n")


def _yaml_number(number):
    """YAML 1.1 reads ``1e-09`` (no dot) as text: write ``1.0e-09``."""

    def fmt(value: float) -> str:
        text = number(value)
        if "e" in text and "." not in text:
            mantissa, exponent = text.split("e")
            text = f"{mantissa}.0e{exponent}"
        return text

    return fmt


def _write_yaml(stream, columns, table, number, times_key, exact=()) -> None:
    number = _yaml_number(number)
    exact_number = _yaml_number(repr)
    if times_key is not None and times_key in columns:
        j = columns.index(times_key)
        times = table[:, j]
        table = np.delete(table, j, axis=1)
        columns = [c for c in columns if c != times_key]
        stream.write(f"columns: [{', '.join(_yaml_name(c) for c in columns)}]\n")
        stream.write(f"{times_key}: [{', '.join(map(exact_number, times.tolist()))}]\n")
    else:
        stream.write(f"columns: [{', '.join(_yaml_name(c) for c in columns)}]\n")
    stream.write("points:\n")
    formats = [exact_number if c in exact else number for c in columns]
    for row in table.tolist():
        stream.write(f"- [{', '.join(f(v) for f, v in zip(formats, row, strict=True))}]\n")


def _yaml_name(name: str) -> str:
    import json

    import yaml

    plain = name.replace("_", "").isalnum() and not name[0].isdigit()
    return name if plain and yaml.safe_load(name) == name else json.dumps(name)


def write_trajectory(stream: IO[str], trajectory: Trajectory, fmt: str = "csv",
                     precision: int | None = None) -> None:
    """Write a trajectory with its original column names and order."""
    write_table(stream, trajectory.columns, trajectory.table(), fmt, precision,
                times_key=trajectory.time_column, exact=trajectory.orientation_columns or ())
