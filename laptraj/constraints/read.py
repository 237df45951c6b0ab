"""Reading a constraints file (YAML or CSV) into a :class:`ConstraintSet`.

The YAML form is a mapping; ``constraints:`` lists entries, each naming one
sample by ``index`` (0-based; negative counts from the end; ``start`` and
``end`` too) or ``time`` (the nearest sample; needs a time column), plus the
keys of the kinds (:mod:`laptraj.constraints.kinds`): ``position`` or
``offset`` (with ``weight`` or ``tolerance``), ``region``, ``direction``.
Top-level keys: ``align: [indices]`` (the constrained samples that drive the
alignment), ``obstacles``, ``clearance``, ``bounds``, ``closed``.

The CSV form: a header ``index,<coordinate columns>`` (and optionally
``weight``), one absolute position per row.
"""

from __future__ import annotations

import math
from typing import IO, Any

from laptraj.constraints import values
from laptraj.constraints.kinds import KINDS
from laptraj.constraints.spec import Constraint, ConstraintSet
from laptraj.errors import InputError, excerpt
from laptraj.io.text import parse_number
from laptraj.io.yamlfile import key_line_of, line_of, load_yaml


def _entry_keys() -> set[str]:
    return {"index", "time"} | {k for kind in KINDS.values() for k in kind.entry_keys}


def _top_keys() -> list[str]:
    keys = ["constraints", "align"]
    for kind in KINDS.values():
        keys += [k for k in kind.top_keys if k not in keys]
    return keys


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
    top = _top_keys()
    if not isinstance(data, dict) or not set(data) & (set(top) - {"align"}):
        raise InputError(f"{source}: expected a mapping with a 'constraints' list")
    values.known_keys(data, top, line_of(data, source),
                      key_where=lambda key: key_line_of(data, key, source))
    entries = data.get("constraints")
    if entries is None:
        entries = []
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
        align = tuple(values.index(v, f"{align_where}: align") for v in raw)
    parts = {kind.name: kind.read(data, source) for kind in KINDS.values()
             if kind.read is not None and set(kind.top_keys) & set(data)}
    return ConstraintSet(source, constraints, align, align_where, parts=parts)


def _entry(entry: Any, i: int, source: str, list_where: str) -> Constraint:
    where = f"{line_of(entry, source) if getattr(entry, 'line', 0) else list_where}: " \
        f"constraints[{i}]"
    if not isinstance(entry, dict):
        raise InputError(f"{where}: expected a mapping with index/time and position/offset")
    known = _entry_keys()
    values.known_keys(entry, sorted(known), where)
    if ("index" in entry) == ("time" in entry):
        raise InputError(f"{where}: give exactly one of 'index' or 'time'")
    present = [kind for kind in KINDS.values() if set(kind.entry_keys) & set(entry)]
    if not present:
        raise InputError(f"{where}: give exactly one of 'position' or 'offset' (or a 'region'; "
                         "a 'direction' may stand alone)")
    placing = [kind.name for kind in present if kind.places]
    if len(placing) > 1:
        raise InputError(f"{where}: give one of {' or '.join(map(repr, placing))}, not both")
    index = values.index(entry["index"], f"{where}: index") if "index" in entry else None
    time = values.number(entry["time"], f"{where}: time") if "time" in entry else None
    parts = {kind.name: kind.read(entry, where) for kind in present if kind.read is not None}
    position = parts.get("position", {})
    return Constraint(
        where=where,
        index=index,
        time=time,
        position=position.get("position"),
        offset=position.get("offset"),
        weight=position.get("weight", 1.0),
        parts=parts,
    )


def _read_csv(text: str, source: str) -> ConstraintSet:
    lines = [(i + 1, line) for i, line in enumerate(text.splitlines())
             if line.strip() and not line.lstrip().startswith("#")]
    if not lines:
        raise InputError(f"{source}: no header row")
    header_line, header = lines[0]
    names = [c.strip() for c in header.split(",")]
    repeated = next((c for j, c in enumerate(names) if c in names[:j]), None)
    if repeated is not None:
        raise InputError(f"{source}:{header_line}: column {excerpt(repeated)} appears more "
                         "than once")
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
        index = values.index(_csv_value(cells[names.index("index")], where, "index"),
                             f"{where}: index")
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
    if name == "index" and cell in values.ALIASES:
        return cell
    value = parse_number(cell)  # decimal only, as in trajectory CSV: not 1_000 or 0x10
    if value is None:
        raise InputError(f"{where}: column {name!r}: not a number: {excerpt(cell)}")
    if not math.isfinite(value):
        raise InputError(f"{where}: column {name!r}: not a finite number: {excerpt(cell)}")
    if name not in ("index", "weight"):
        values.beyond(value, f"{where}: column {name!r}")
    if name == "index":
        if not value.is_integer():
            raise InputError(f"{where}: index must be a whole number, got {excerpt(cell)}")
        return int(value)
    return value
