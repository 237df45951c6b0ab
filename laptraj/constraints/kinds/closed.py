"""``closed: true``: the path is a loop (the first and last sample are neighbours)."""

from __future__ import annotations

from typing import Any

from laptraj.constraints.kinds.base import Context, Kind
from laptraj.errors import InputError
from laptraj.io.yamlfile import line_of


def _read(data: dict[str, Any], source: str) -> bool:
    value = data["closed"]
    if not isinstance(value, bool):
        raise InputError(f"{line_of(data, source)}: closed: expected true or false, "
                         f"got {value!r}")
    return value


def _compile(part: bool, ctx: Context) -> None:
    ctx.builder.closed = part


KIND = Kind(name="closed", top_keys=("closed",), read=_read, compile=_compile)
