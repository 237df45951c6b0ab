"""Resolving a :class:`ConstraintSet` against a trajectory: the canonical form."""

from __future__ import annotations

import numpy as np

from laptraj.constraints.kinds import KINDS, Context
from laptraj.constraints.spec import Constraint, ConstraintSet
from laptraj.constraints.system import Builder, System
from laptraj.errors import ConstraintError, excerpt
from laptraj.trajectory import Trajectory


def resolve(constraints: ConstraintSet, trajectory: Trajectory) -> System:
    """Compile every constraint of ``constraints`` for ``trajectory``.

    Raises
    ------
    ConstraintError
        Index out of range, a time without a time column, a dimension that
        does not match, two constraints moving one sample to different
        places, a target no point clear of the obstacles can meet, ...
    """
    n = trajectory.n
    ctx = Context(Builder(n, trajectory.d), trajectory, _column_order(constraints, trajectory))
    for c in constraints.constraints:
        ctx.constraint, ctx.sample = c, _sample(c, trajectory)
        if not c.parts and (c.position is not None or c.offset is not None):
            compile_position = KINDS["position"].compile
            assert compile_position is not None  # the position kind always compiles
            compile_position(None, ctx)  # built in code, without parts
        for name, part in c.parts.items():
            compile_ = KINDS[name].compile
            if compile_ is not None:
                compile_(part, ctx)
    ctx.constraint, ctx.sample = None, -1
    for name, part in constraints.parts.items():
        compile_ = KINDS[name].compile
        if compile_ is not None:
            compile_(part, ctx)
    # align fits exact targets and the centres of tolerance balls: a list chooses among them
    balls = [b.index for b in ctx.builder.balls]
    chosen = set(ctx.builder.equalities) | set(balls)
    wanted = set()
    for raw in constraints.align or ():
        i = raw + n if raw < 0 else raw
        if not 0 <= i < n or i not in chosen:
            raise ConstraintError(
                f"{constraints.align_where}: align lists sample {raw}, which has no target "
                "(align chooses among the samples with a position or offset, tolerance balls "
                "included)"
            )
        wanted.add(i)

    def align_mask(indices: np.ndarray) -> np.ndarray:
        if constraints.align is None:
            return np.ones(len(indices), dtype=bool)
        return np.isin(indices, sorted(wanted))

    ball_mask = None if constraints.align is None else tuple(i in wanted for i in balls)
    system = ctx.builder.build(align_mask, ball_mask)
    if not np.all(np.isfinite(system.targets)):
        raise ConstraintError(f"{constraints.source}: constraint targets are not finite")
    for kind in KINDS.values():
        if kind.check is not None:
            kind.check(system, ctx)
    return system


def _column_order(constraints: ConstraintSet, trajectory: Trajectory) -> list[int] | None:
    """Positions of the trajectory's coordinates among the file's columns."""
    if constraints.columns is None:
        return None
    names = trajectory.coordinate_columns
    where = constraints.align_where or constraints.source
    for column in constraints.columns:
        if column not in names:
            raise ConstraintError(f"{where}: column {column!r} is not a coordinate of the "
                                  f"trajectory ({', '.join(names)})")
    for name in names:
        if name not in constraints.columns:
            raise ConstraintError(f"{where}: no column for the trajectory's coordinate {name!r}")
    return [constraints.columns.index(name) for name in names]


def _sample(c: Constraint, trajectory: Trajectory) -> int:
    n = trajectory.n
    if c.index is not None:
        i = c.index + n if c.index < 0 else c.index
        if not 0 <= i < n:
            raise ConstraintError(
                f"{c.where}: index {excerpt(c.index)} is out of range for {n} samples "
                f"(valid: 0..{n - 1} or -{n}..-1)"
            )
        return i
    if trajectory.times is None:
        raise ConstraintError(f"{c.where}: 'time' needs a time column (t or time) in the "
                              "trajectory; use 'index' instead")
    times = trajectory.times
    if not times[0] <= c.time <= times[-1]:
        raise ConstraintError(
            f"{c.where}: time {c.time!r} is outside the trajectory's times "
            f"[{float(times[0])!r}, {float(times[-1])!r}]"
        )
    return int(np.argmin(np.abs(times - c.time)))
