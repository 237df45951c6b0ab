"""``position`` / ``offset`` (+ ``weight``, ``tolerance``): where a sample goes.

Without a tolerance an equality row (exact, or soft with a weight); with
``tolerance: r > 0`` a ball: the sample ends within ``r`` of the target.
"""

from __future__ import annotations

from typing import Any

from laptraj.constraints import values
from laptraj.constraints.kinds.base import Context, Kind
from laptraj.constraints.system import Ball
from laptraj.errors import ConstraintError, InputError


def _read(entry: dict[str, Any], where: str) -> dict[str, Any]:
    if "position" in entry and "offset" in entry:
        raise InputError(f"{where}: give exactly one of 'position' or 'offset'")
    if "position" not in entry and "offset" not in entry:
        key = "weight" if "weight" in entry else "tolerance"
        raise InputError(f"{where}: '{key}' needs a 'position' or an 'offset'")
    key = "position" if "position" in entry else "offset"
    out: dict[str, Any] = {key: values.coordinates(entry[key], f"{where}: {key}"), "weight": 1.0,
                           "tolerance": 0.0}
    if "weight" in entry:
        weight = values.number(entry["weight"], f"{where}: weight")
        if weight <= 0:
            raise InputError(f"{where}: weight must be positive, got {weight!r}")
        out["weight"] = weight
    if "tolerance" in entry:
        tolerance = values.number(entry["tolerance"], f"{where}: tolerance")
        if tolerance < 0:
            raise InputError(f"{where}: tolerance must be at least 0, got {tolerance!r}")
        values.beyond(tolerance, f"{where}: tolerance")
        if "weight" in entry and tolerance > 0:
            raise InputError(f"{where}: give 'weight' (a soft target) or 'tolerance' "
                             "(a ball), not both")
        out["tolerance"] = tolerance
    return out


def _compile(part: dict[str, Any], ctx: Context) -> None:
    c, i = ctx.constraint, ctx.sample
    assert c is not None
    vector = c.position if c.position is not None else c.offset
    assert vector is not None
    target = ctx.vector(vector, c.where)
    if c.offset is not None:
        target = ctx.trajectory.points[i] + target
    tolerance = part.get("tolerance", 0.0) if part else 0.0
    if tolerance > 0:
        ctx.builder.balls.append(Ball(i, target, tolerance, c.where))
        return
    chosen = ctx.builder.equalities
    if i in chosen:
        other, weight, where = chosen[i]
        what = "targets" if not (other == target).all() else "weights"
        if what == "targets" or weight != c.weight:
            raise ConstraintError(
                f"{c.where}: conflicts with {where.split(': ')[-1]}: both constrain "
                f"sample {i} but with different {what}"
            )
        return
    chosen[i] = (target, c.weight, c.where)


KIND = Kind(
    name="position",
    entry_keys=("position", "offset", "weight", "tolerance"),
    places=True,
    read=_read,
    compile=_compile,
)
