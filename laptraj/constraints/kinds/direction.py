"""``direction: [u]``: the path leaves the sample along ``u``.

``p[i+1] - p[i]`` must be a non-negative multiple of ``u`` (for the last
sample of a closed path, ``p[0] - p[n-1]``).
"""

from __future__ import annotations

from typing import Any

from laptraj.constraints import values
from laptraj.constraints.kinds.base import Context, Kind
from laptraj.constraints.system import Direction
from laptraj.errors import ConstraintError, InputError


def _read(entry: dict[str, Any], where: str) -> tuple[float, ...]:
    u = values.vector(entry["direction"], f"{where}: direction")
    if not any(u):  # compared, not normed: 1e-300 or 1e308 components are a direction
        raise InputError(f"{where}: direction must not be the zero vector, got {list(u)!r}")
    return u


def _compile(part: tuple[float, ...], ctx: Context) -> None:
    c = ctx.constraint
    assert c is not None
    u = ctx.vector(part, f"{c.where}: direction")
    u = u / abs(u).max()
    ctx.builder.directions.append(Direction(ctx.sample, u / float(u @ u) ** 0.5, c.where))


def _check(system, ctx: Context) -> None:
    n = ctx.trajectory.n
    for dr in system.directions:
        if dr.index == n - 1 and not system.closed:
            raise ConstraintError(f"{dr.where}: direction at the last sample: the path does "
                                  "not leave it (give it at an earlier sample, or closed: true)")


KIND = Kind(name="direction", entry_keys=("direction",), read=_read, compile=_compile,
            check=_check)
