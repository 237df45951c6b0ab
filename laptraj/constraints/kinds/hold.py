"""``hold: {until: INDEX}`` or ``hold: {until_time: T}``: an executed prefix.

Samples ``0..k`` have been executed and stay exactly as recorded. So that the
edited rest continues the executed motion smoothly, the differential
coordinates (eq 2) of samples ``k`` and ``k + 1`` are met exactly too; with
``p[k-1]`` and ``p[k]`` fixed that pins ``p[k+1]`` and ``p[k+2]`` to the
recording (for either umbrella weighting), so the hold compiles to equality
rows on samples ``0..min(k + 2, n - 1)`` at their recorded positions. They
never drive ``align``: with a hold, ``align`` is skipped (a similarity would
move the executed samples), and laplace needs hard constraints.

``System.extra["hold"]`` is a :class:`Hold` (the last executed sample ``k``,
the last pinned sample, and where the file says it).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from laptraj._records import record
from laptraj.constraints import values
from laptraj.constraints.kinds.base import Context, Kind
from laptraj.errors import ConstraintError, InputError, excerpt
from laptraj.io.yamlfile import line_of

#: Samples after the last executed one whose positions the junction pins.
JUNCTION = 2


@record(frozen=True)
class Hold:
    """An executed prefix: samples ``0..until`` executed, ``0..pinned`` kept exactly."""

    until: int
    pinned: int
    where: str


def _read(data: dict[str, Any], source: str) -> tuple:
    raw = data["hold"]
    where = f"{line_of(raw, source) if getattr(raw, 'line', 0) else line_of(data, source)}: hold"
    if not isinstance(raw, dict) or len(raw) != 1 or next(iter(raw)) not in (
            "until", "until_time"):
        raise InputError(f"{where}: expected {{until: INDEX}} or {{until_time: T}}")
    key, value = next(iter(raw.items()))
    if key == "until":
        return ("index", values.index(value, f"{where}: until"), where)
    return ("time", values.number(value, f"{where}: until_time"), where)


def last_executed(how: str, value: float, times, n: int, where: str) -> int:
    """The last executed sample for ``until`` (an index) or ``until_time`` (a time)."""
    if how == "index":
        k = int(value) + n if value < 0 else int(value)
        if not 0 <= k < n:
            raise ConstraintError(f"{where}: until {excerpt(int(value))} is out of range for {n} "
                                  f"samples (valid: 0..{n - 1} or -{n}..-1)")
        return k
    if times is None:
        raise ConstraintError(f"{where}: until_time needs a time column (t or time) in the "
                              "trajectory; use until instead")
    if not np.isfinite(value):
        raise ConstraintError(f"{where}: until_time must be a finite number, got {value!r}")
    if value > times[-1]:
        raise ConstraintError(f"{where}: until_time {value!r} is after the last sample's time "
                              f"{float(times[-1])!r}")
    if value < times[0]:
        raise ConstraintError(f"{where}: until_time {value!r} is before the first sample's "
                              f"time {float(times[0])!r}")
    return int(np.searchsorted(times, value, side="right")) - 1


def _compile(part: tuple, ctx: Context) -> None:
    how, value, where = part
    traj = ctx.trajectory
    k = last_executed(how, value, traj.times, traj.n, where)
    pinned = min(k + JUNCTION, traj.n - 1)
    chosen = ctx.builder.equalities
    for i in range(pinned + 1):
        recorded = traj.points[i]
        if i in chosen:
            other, _, other_where = chosen[i]
            if not np.array_equal(other, recorded):
                what = "executed" if i <= k else "at the junction of the executed part"
                raise ConstraintError(
                    f"{other_where}: moves sample {i}, which the hold keeps as recorded "
                    f"({what}; {where.split(': ')[0]})")
        chosen[i] = (np.array(recorded, dtype=float), 1.0, f"{where}: sample {i}")
    ctx.builder.extra["hold"] = Hold(k, pinned, where)


def _check(system, ctx: Context) -> None:
    """A tolerance ball, region or direction cannot move a sample the hold keeps."""
    hold = system.extra.get("hold")
    if hold is None:
        return
    for what, blocks, last in (("tolerance", system.balls, hold.pinned),
                               ("region", system.regions, hold.pinned),
                               ("direction", system.directions, hold.pinned - 1)):
        for block in blocks:
            if block.index <= last:
                raise ConstraintError(
                    f"{block.where}: a {what} on sample {block.index}, which the hold keeps as "
                    f"recorded (samples 0..{hold.pinned}; {hold.where.split(': ')[0]})")


KIND = Kind(name="hold", top_keys=("hold",), read=_read, compile=_compile, check=_check)
