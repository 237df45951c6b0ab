"""``region: {min, max}``: the sample ends inside an axis-aligned box."""

from __future__ import annotations

from typing import Any

from laptraj.constraints import values
from laptraj.constraints.kinds.base import Context, Kind
from laptraj.constraints.system import Box


def _read(entry: dict[str, Any], where: str) -> tuple:
    return values.box(entry["region"], f"{where}: region")


def _compile(part: tuple, ctx: Context) -> None:
    c = ctx.constraint
    assert c is not None
    lo = ctx.vector(part[0], f"{c.where}: region min")
    hi = ctx.vector(part[1], f"{c.where}: region max")
    ctx.builder.regions.append(Box(ctx.sample, lo, hi, c.where))


KIND = Kind(name="region", entry_keys=("region",), places=True, read=_read, compile=_compile)
