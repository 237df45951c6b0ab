"""``bounds: {min, max}``: every sample stays inside (the workspace)."""

from __future__ import annotations

from typing import Any

import numpy as np

from laptraj.constraints import values
from laptraj.constraints.kinds.base import Context, Kind
from laptraj.constraints.system import Box
from laptraj.errors import ConstraintError
from laptraj.io.yamlfile import line_of


def _read(data: dict[str, Any], source: str) -> tuple:
    raw = data["bounds"]
    where = f"{line_of(raw, source) if getattr(raw, 'line', 0) else line_of(data, source)}: bounds"
    return (*values.box(raw, where), where)


def _compile(part: tuple, ctx: Context) -> None:
    lo = ctx.vector(part[0], f"{part[2]}: min")
    hi = ctx.vector(part[1], f"{part[2]}: max")
    ctx.builder.bounds = Box(-1, lo, hi, part[2])


def _check(system, ctx: Context) -> None:
    b = system.bounds
    if b is None:
        return
    for i, target, where in ((i, t, w) for i, (t, _, w) in sorted(ctx.builder.equalities.items())):
        if np.any(target < b.lo) or np.any(target > b.hi):
            raise ConstraintError(f"{where}: the target of sample {i} is outside the bounds "
                                  f"({b.where.split(': ')[0]})")
    for box in system.regions:
        if np.any(box.lo > b.hi) or np.any(box.hi < b.lo):
            raise ConstraintError(f"{box.where}: the region does not meet the bounds "
                                  f"({b.where.split(': ')[0]})")


KIND = Kind(name="bounds", top_keys=("bounds",), read=_read, compile=_compile, check=_check)
