"""``closed: true``: the path is a loop (the first and last sample are neighbours)."""

from __future__ import annotations

from typing import Any

from laptraj.constraints.kinds.base import Context, Kind
from laptraj.errors import ConstraintError, InputError
from laptraj.io.yamlfile import line_of


def _read(data: dict[str, Any], source: str) -> tuple[bool, str]:
    value = data["closed"]
    where = line_of(data, source)
    if not isinstance(value, bool):
        raise InputError(f"{where}: closed: expected true or false, got {value!r}")
    return value, where


def _compile(part: tuple[bool, str], ctx: Context) -> None:
    closed, where = part
    n = len(ctx.trajectory.points)
    if closed and n < 3:
        raise ConstraintError(f"{where}: closed: a loop needs at least 3 samples, the "
                              f"trajectory has {n}")
    ctx.builder.closed = closed


KIND = Kind(name="closed", top_keys=("closed",), read=_read, compile=_compile)
