"""YAML trajectories: ``columns: [x, y, ...]``, ``points: [[...], ...]``, optional ``t: [...]``.

Numbers are YAML 1.2 numbers; the writer gives every float a dot before its
exponent (``1.0e-05``), since YAML 1.1 readers take ``1e-05`` for text.
"""

from __future__ import annotations

import json
import re
from typing import IO

import numpy as np

from laptraj._validate import number
from laptraj.errors import InputError
from laptraj.io.registry import Loaded, Output, ReadOptions
from laptraj.io.text import CHUNK_ROWS, number_formatter
from laptraj.io.yamlfile import key_line_of, line_of, load_yaml
from laptraj.trajectory import TIME_COLUMNS, Trajectory


def decode(data: bytes, source: str) -> str:
    """UTF-8 text of a file (a byte-order mark is dropped); InputError otherwise."""
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise InputError(f"{source}: not UTF-8 text") from None
    if not text.strip():
        raise InputError(f"{source}: the file is empty")
    return text


def read(stream: IO[bytes], source: str, options: ReadOptions) -> Loaded:
    """Read a YAML trajectory from a binary stream."""
    data = load_yaml(decode(stream.read(), source), source)
    return Loaded(from_data(data, source, **options.layout), "yaml")


def from_data(data, source: str, **layout) -> Trajectory:
    """The trajectory of loaded YAML data."""
    if not isinstance(data, dict):
        kind = "a list" if isinstance(data, list) else type(data).__name__
        raise InputError(f"{source}: expected a mapping with 'columns' and 'points', got {kind}")
    unknown = sorted(set(data) - {"columns", "points", "t", "time"}, key=str)
    if unknown:
        raise InputError(f"{key_line_of(data, unknown[0], source)}: unknown key {unknown[0]!r} "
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
    table = _rows(points, len(columns), source)
    times_key = "t" if "t" in data else ("time" if "time" in data else None)
    names = list(columns)
    if times_key is not None:
        times = data[times_key]
        if not isinstance(times, list) or len(times) != len(points):
            raise InputError(f"{line_of(data, source)}: '{times_key}' must list one time "
                             f"per point ({len(points)})")
        tcol = np.array([number(v, f"{line_of(times, source)}: {times_key}[{i}]")
                         for i, v in enumerate(times)])
        table = np.column_stack([tcol, table])
        names = [times_key, *columns]

    def row_source(i: int) -> str:
        row = points[i]
        return line_of(row, source) if getattr(row, "line", 0) else f"{source}: points[{i}]"

    return Trajectory.from_table(names, table, source, row_source=row_source, **layout)


def _rows(points: list, width: int, source: str) -> np.ndarray:
    """The ``points`` rows as an ``(n, width)`` table, every value checked."""
    table = np.empty((len(points), width))
    for i, row in enumerate(points):
        where = line_of(row, source) if getattr(row, "line", 0) else line_of(points, source)
        if not isinstance(row, list) or len(row) != width:
            got = len(row) if isinstance(row, list) else type(row).__name__
            raise InputError(f"{where}: points[{i}]: expected {width} values, got {got}")
        for j, value in enumerate(row):
            table[i, j] = number(value, f"{where}: points[{i}][{j}]")
    return table


_BARE_EXPONENT = re.compile(r"(?<![.\d])(-?\d+)e")


def yaml_number(number):
    """YAML 1.1 reads ``1e-09`` (no dot) as text: write ``1.0e-09``."""

    def fmt(value: float) -> str:
        text = number(value)
        if "e" in text and "." not in text:
            mantissa, exponent = text.split("e")
            text = f"{mantissa}.0e{exponent}"
        return text

    return fmt


def flow_rows(table: np.ndarray, precision: int | None, indent: str = "",
              exact: list[bool] | None = None) -> str:
    """``- [a, b]`` lines of a table's rows, numbers as YAML 1.2 floats.

    ``exact`` marks the columns never rounded by ``precision``.
    """
    table = np.asarray(table, dtype=float)
    if precision is None or (exact is not None and all(exact)):
        parts = []
        for i in range(0, len(table), CHUNK_ROWS):
            chunk = table[i:i + CHUNK_ROWS]
            text = str(chunk.tolist())[1:-1].replace("], [", f"]\n{indent}- [")
            text = _BARE_EXPONENT.sub(r"\1.0e", text)
            parts.append(f"{indent}- {text}\n")
        return "".join(parts)
    rounded, kept = yaml_number(number_formatter(precision)), yaml_number(repr)
    formats = [kept if e else rounded for e in (exact or [False] * table.shape[1])]
    return "".join(f"{indent}- [{', '.join(f(v) for f, v in zip(formats, row, strict=True))}]\n"
                   for row in table.tolist())


def flow_list(values, precision: int | None = None) -> str:
    """``[a, b, c]`` of numbers as YAML 1.2 floats."""
    fmt = yaml_number(number_formatter(precision))
    return f"[{', '.join(map(fmt, np.asarray(values, dtype=float).tolist()))}]"


def yaml_name(name: str) -> str:
    """A column name as a YAML scalar that reads back as that string."""
    import yaml

    plain = name.replace("_", "").isalnum() and not name[0].isdigit()
    return name if plain and yaml.safe_load(name) == name else json.dumps(name)


def write(stream: IO[bytes], output: Output, precision: int | None = None) -> None:
    """Write ``columns``, the time column under its own key, then ``points``."""
    columns, table, times_key = list(output.columns), output.table, output.times_key
    out = []
    if times_key is not None and times_key in columns:
        j = columns.index(times_key)
        times = table[:, j]
        table = np.delete(table, j, axis=1)
        columns = [c for c in columns if c != times_key]
        out.append(f"columns: [{', '.join(yaml_name(c) for c in columns)}]\n")
        out.append(f"{times_key}: {flow_list(times)}\n")
    else:
        out.append(f"columns: [{', '.join(yaml_name(c) for c in columns)}]\n")
    out.append("points:\n")
    stream.write("".join(out).encode("utf-8"))
    exact = [c in output.exact for c in columns]
    stream.write(flow_rows(table, precision, exact=exact).encode("utf-8"))
