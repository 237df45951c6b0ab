"""Checked reading of the numbers, vectors and boxes of a constraints file.

Every function raises :class:`InputError` with ``where`` (``file:line:
entry: key``) in front of the problem.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from laptraj._validate import MAX_COORDINATE, number
from laptraj.errors import InputError, excerpt

ALIASES = {"start": 0, "end": -1, "first": 0, "last": -1}


def index(value: Any, where: str) -> int:
    """A sample number (negative counts from the end; start/end/first/last)."""
    if isinstance(value, str) and value in ALIASES:
        return ALIASES[value]
    if isinstance(value, bool) or not isinstance(value, int):
        if isinstance(value, float) and value.is_integer():
            return int(value)
        raise InputError(f"{where}: expected a whole sample number (or start/end), "
                         f"got {excerpt(value)}")
    return value


def nonnegative(value: Any, where: str) -> float:
    """A finite number >= 0."""
    out = number(value, where)
    if out < 0:
        raise InputError(f"{where}: must be at least 0, got {out!r}")
    return out


def vector(value: Any, where: str) -> tuple[float, ...]:
    """A non-empty list of finite numbers."""
    if not isinstance(value, list) or not value:
        raise InputError(f"{where}: expected a list of coordinates, got {excerpt(value)}")
    return tuple(number(v, f"{where}[{j}]") for j, v in enumerate(value))


def coordinates(value: Any, where: str) -> tuple[float, ...]:
    """A point of the file: a :func:`vector` within +-:data:`MAX_COORDINATE`.

    Larger coordinates overflow the solvers' squared distances; they are
    refused here, naming the entry, rather than when a stage meets them.
    """
    out = vector(value, where)
    for j, v in enumerate(out):
        beyond(v, f"{where}[{j}]")
    return out


def length(value: Any, where: str) -> float:
    """A distance of the file (a radius, a tolerance, a clearance): a number >= 0 within
    :data:`MAX_COORDINATE`."""
    out = nonnegative(value, where)
    beyond(out, where)
    return out


def beyond(value: float, where: str) -> None:
    """Refuse a coordinate or distance larger than :data:`MAX_COORDINATE` in magnitude."""
    if abs(value) > MAX_COORDINATE:
        raise InputError(f"{where}: {value!r} is out of range: coordinates and distances within "
                         f"+-{MAX_COORDINATE:.0e} are accepted (squared distances overflow "
                         "beyond): rescale the units")


def known_keys(value: dict[str, Any], keys: Sequence[str], where: str = "",
               key_where: Callable[[Any], str] | None = None) -> None:
    """Refuse a key of ``value`` that is not in ``keys``, naming the first (sorted);
    ``key_where(key)``, when given, says where (else ``where``)."""
    unknown = sorted(set(value) - set(keys), key=str)  # keys of any type (1, null)
    if unknown:
        where = key_where(unknown[0]) if key_where is not None else where
        at = f"{where}: " if where else ""
        raise InputError(f"{at}unknown key {unknown[0]!r} (expected {', '.join(keys)})")


def mapping(value: Any, keys: tuple[str, ...], where: str) -> dict[str, Any]:
    """A mapping with exactly ``keys``."""
    if not isinstance(value, dict):
        raise InputError(f"{where}: expected a mapping with {', '.join(keys)}, "
                         f"got {excerpt(value)}")
    known_keys(value, keys, where)
    missing = [k for k in keys if k not in value]
    if missing:
        raise InputError(f"{where}: missing {missing[0]!r} (expected {', '.join(keys)})")
    return value


def box(value: Any, where: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """``{min: [...], max: [...]}`` with equal lengths and min <= max."""
    value = mapping(value, ("min", "max"), where)
    lo = coordinates(value["min"], f"{where}: min")
    hi = coordinates(value["max"], f"{where}: max")
    if len(lo) != len(hi):
        raise InputError(f"{where}: min has {len(lo)} coordinates but max has {len(hi)}")
    for j, (a, b) in enumerate(zip(lo, hi, strict=True)):
        if a > b:
            raise InputError(f"{where}: min[{j}] = {a!r} is greater than max[{j}] = {b!r}")
    return lo, hi


def check_dimension(length: int, d: int, where: str, columns: tuple[str, ...]) -> None:
    """Raise ConstraintError when a vector's length is not the trajectory's dimension."""
    from laptraj.errors import ConstraintError

    if length != d:
        raise ConstraintError(f"{where}: has {length} coordinates, the trajectory has {d} "
                              f"({', '.join(columns)})")
