"""``orientation: [q]`` / ``orientation: keep`` / ``rotate: {axis, angle}``.

Orientation constraints of a pose trajectory (one with orientation columns),
met exactly by ``laplace`` and ``shear``:

- ``orientation: [a, b, c, d]``: an absolute unit quaternion, in the file's
  convention (x, y, z, w unless ``--orientation`` gave the scalar first);
  its norm must be 1 within 1e-6;
- ``orientation: keep``: hold the recorded orientation;
- ``rotate: {axis: [ux, uy, uz], angle: a}``: the recorded orientation turned
  by ``a`` radians about ``axis``, given in the world frame (the frame of the
  positions): ``R' = Rot(axis, a) R``.

An entry may also give a position, or stand alone (the sample's position is
then free). The compiled constraints are in ``System.extra["orientation"]``:
``(sample, quaternion x, y, z, w, where)`` tuples.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from laptraj.constraints import values
from laptraj.constraints.kinds.base import Context, Kind
from laptraj.errors import ConstraintError, InputError

NAME = "orientation"


def _read(entry: dict[str, Any], where: str) -> tuple[str, Any]:
    if "orientation" in entry and "rotate" in entry:
        raise InputError(f"{where}: give 'orientation' or 'rotate', not both")
    if "rotate" in entry:
        spec = values.mapping(entry["rotate"], ("axis", "angle"), f"{where}: rotate")
        axis = values.vector(spec["axis"], f"{where}: rotate: axis")
        if len(axis) != 3:
            raise InputError(f"{where}: rotate: axis must have 3 components, got {len(axis)}")
        norm = math.sqrt(sum(a * a for a in axis))
        largest = max(abs(a) for a in axis)
        if largest and not 0 < norm < math.inf:  # squares under- or overflowed
            norm = largest * math.sqrt(sum((a / largest) ** 2 for a in axis))
        if not norm > 0:
            raise InputError(f"{where}: rotate: axis must not be the zero vector")
        angle = values.number(spec["angle"], f"{where}: rotate: angle")
        if abs(angle) > math.tau:  # the same rotation; 1e300 rad would overflow below
            angle = math.remainder(angle, math.tau)
        return "rotate", tuple(angle * a / norm for a in axis)
    value = entry["orientation"]
    if value == "keep":
        return "keep", None
    if not isinstance(value, list):
        raise InputError(f"{where}: orientation must be a list of 4 quaternion components "
                         f"or 'keep', got {value!r}")
    q = values.vector(value, f"{where}: orientation")
    if len(q) != 4:
        raise InputError(f"{where}: orientation must have 4 quaternion components, got {len(q)}")
    norm = math.sqrt(sum(c * c for c in q))
    if abs(norm - 1.0) > 1e-6:
        raise InputError(f"{where}: orientation has norm {norm:.9g}, expected a unit "
                         "quaternion (norm 1 within 1e-6)")
    return "absolute", q


def _compile(part: tuple[str, Any], ctx: Context) -> None:
    from laptraj import orientation as ori

    c, i, trajectory = ctx.constraint, ctx.sample, ctx.trajectory
    assert c is not None
    if trajectory.orientation is None:
        raise ConstraintError(f"{c.where}: an orientation constraint needs orientation columns "
                              "in the trajectory (qx, qy, qz, qw, or --orientation COLS)")
    kind, value = part
    recorded = trajectory.orientation[i]
    if kind == "keep":
        target = recorded
    elif kind == "rotate":
        target = ori.multiply(ori.exp(np.array(value)), recorded)
    else:
        q = np.array(value, dtype=float)
        if trajectory.orientation_scalar_first:
            q = np.roll(q, -1)
        target = q / np.linalg.norm(q)
    entries = ctx.builder.extra.setdefault(NAME, [])
    for j, other, where in entries:
        if j == i:
            if ori.angle_between(other, target) > 1e-12:
                raise ConstraintError(f"{c.where}: conflicts with {where.split(': ')[-1]}: "
                                      f"both constrain the orientation of sample {i} "
                                      "differently")
            return
    entries.append((i, target, c.where))


KIND = Kind(name=NAME, entry_keys=("orientation", "rotate"), read=_read, compile=_compile)
