"""Time parameterization: turn a path into a timed trajectory a robot can execute.

Two methods:

``quintic``
    The quintic spline through the samples (fifth-order polynomials between
    adjacent samples, seed paper section V), C2 (in fact C4) at every
    sample; see :mod:`laptraj.retime.quintic`.
``toppra``
    The time-optimal motion along a cubic-spline path through the samples
    under per-axis velocity and acceleration limits, computed by toppra;
    see :mod:`laptraj.retime.toppra_`.

Both start and end at rest (``boundary="rest"``, ramping from and to rest
where the recording moves at its ends) or with the recording's own
velocities there (``boundary="recorded"``); see
:mod:`laptraj.retime.boundary`. A closed path (``closed=True``) is timed
periodically instead, by ``quintic`` only (:mod:`laptraj.retime.periodic`).

The output is sampled every ``dt`` seconds, or at the samples themselves
(``at_knots``), and always checked against the limits it was given: a
trajectory exceeding a limit by more than 1% is stretched uniformly in time
until it does not (a :class:`~laptraj.retime.limits.LimitRepairWarning` says
so), and a :class:`~laptraj.errors.SolverError` is raised if that fails.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from laptraj._validate import check_points, check_scale, check_time_scale
from laptraj.errors import InputError
from laptraj.retime import limits
from laptraj.retime.boundary import BOUNDARIES, EndState, recorded_states
from laptraj.retime.limits import LimitRepairWarning, Motion
from laptraj.retime.quintic import quintic_motion

METHODS = ("quintic", "toppra")

#: Most rows a sampled output may have (guards against a tiny ``dt``).
MAX_ROWS = 10_000_000


@dataclasses.dataclass(frozen=True, eq=False)
class TimedTrajectory:
    """A trajectory sampled in time, with its derivatives.

    Attributes
    ----------
    t : ndarray, shape (m,)
        Strictly increasing sample times, in seconds.
    positions : ndarray, shape (m, d)
    velocities : ndarray, shape (m, d)
        First time derivative of the positions.
    accelerations : ndarray, shape (m, d)
        Second time derivative of the positions.
    """

    t: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            values = np.array(getattr(self, field.name), dtype=float)
            values.setflags(write=False)
            object.__setattr__(self, field.name, values)

    @property
    def duration(self) -> float:
        """Time from the first sample to the last, in seconds."""
        return float(self.t[-1] - self.t[0])

    def columns(self, names: Sequence[str]) -> tuple[list[str], np.ndarray]:
        """The output table: header and values.

        Columns are ``t``, the coordinate names, then ``v_<name>`` for each
        coordinate, then ``a_<name>`` for each coordinate; e.g. for names
        ``x, y``: ``t, x, y, v_x, v_y, a_x, a_y``.

        Parameters
        ----------
        names : sequence of str, length d
            The coordinate names.

        Returns
        -------
        header : list of str, length 1 + 3 d
        table : ndarray, shape (m, 1 + 3 d)

        Raises
        ------
        InputError
            When the number of names is not ``d`` or a column name repeats.
        """
        names = list(names)
        dof = self.positions.shape[1]
        if len(names) != dof:
            raise InputError(f"expected {dof} coordinate names, got {len(names)}")
        header = ["t", *names, *(f"v_{n}" for n in names), *(f"a_{n}" for n in names)]
        repeated = sorted({h for h in header if header.count(h) > 1})
        if repeated:
            raise InputError(f"output column names would repeat: {', '.join(repeated)}")
        table = np.column_stack([self.t, self.positions, self.velocities, self.accelerations])
        return header, table


def retime(
    points,
    times=None,
    *,
    method: str = "quintic",
    duration: float | None = None,
    dt: float = 0.01,
    vmax=None,
    amax=None,
    at_knots: bool = False,
    boundary: str = "rest",
    hold_until: int | None = None,
    recorded=None,
    closed: bool = False,
) -> TimedTrajectory:
    """Time-parameterize a path.

    Parameters
    ----------
    points : array-like, shape (n, d)
        The samples, ``n >= 2``, at least two distinct.
    times : array-like, shape (n,), optional
        The input's time column, strictly increasing. Used by ``quintic`` as
        knot times (and the output starts at ``times[0]``); ignored by
        ``toppra``.
    method : {"quintic", "toppra"}
    duration : float, optional
        ``quintic`` only: total duration in seconds. With a time column it
        rescales the column; without one, knot times follow the arc length
        (minimum-jerk time law) over this duration. If limits are also
        given and exceeded by more than 1%, the duration is stretched (with
        a warning). When omitted, the duration is the time column's, or,
        with limits, the shortest that respects them (the time column's
        timing stretched or compressed uniformly). Without a time column
        and without limits it is required.
    dt : float
        Output sampling period, in seconds; must be smaller than the
        duration (ignored with ``at_knots``). The last row is at the end
        time even when the duration is not a multiple of ``dt``.
    vmax, amax : float or sequence of float, optional
        Velocity and acceleration limits: one for every axis or one per axis,
        each positive and finite. ``toppra`` needs both.
    at_knots : bool
        Sample the output at the samples' times instead of every ``dt``
        (consecutive duplicate samples give one row when the knot times do
        not come from a time column).
    boundary : {"rest", "recorded"}
        ``rest``: zero velocity and acceleration at both ends; with a time
        column, each end where the recording still moves gets a
        minimum-jerk ramp to rest (the duration grows by half the ramp)
        that adds at most half the recording's peak acceleration, instead
        of a stop within one sample interval. ``recorded``: the recording's
        velocity (and, for ``quintic``, acceleration) at both ends, from the
        time column or, without one (``quintic`` only), from evenly spaced
        sample times; a uniform stretch to the limits or to ``duration``
        scales them with the rest of the motion.
    hold_until : int, optional
        Samples ``0..hold_until`` were executed at the times of the time
        column (no ``duration``): they keep their times, and the rest starts
        from the robot's velocity and acceleration there (``quintic``) or its
        speed (``toppra``, time-optimal from it); see
        :mod:`laptraj.retime.held`. Limits act on the rest only.
    recorded : array-like, shape (n, d), optional
        With ``hold_until``: the trajectory whose timing was executed
        (default ``points``).
    closed : bool
        The path is a loop (n >= 3, each sample once): one lap, periodic
        (:mod:`laptraj.retime.periodic`): the output ends at the first sample
        again with the velocity and acceleration it started with, and is
        continuous to the fourth derivative across the wrap. Without a time
        column the knots follow the arc length around the loop at constant
        parameter speed; with one, the closing segment gets the recording's
        mean speed. ``quintic`` only, with ``boundary="rest"`` (the default,
        not used: a lap neither starts nor ends at rest) and no hold.

    Returns
    -------
    TimedTrajectory
        ``quintic``: starting at ``times[0]`` (or 0). ``toppra``: starting
        at time 0, at the end speeds the boundary gives (along the path).
        Closed: the last row is the first sample again (``at_knots``: n + 1
        rows).

    Raises
    ------
    InputError
        On bad points, times, limits, ``dt``, ``duration`` or ``method``.
    SolverError
        When toppra fails, or the output cannot be brought within the limits.

    Warns
    -----
    LimitRepairWarning
        When the trajectory exceeded a limit by more than 1% and was
        repaired: toppra run again on a finer grid where it exceeded, or
        the whole motion stretched uniformly in time.
    """
    points, times = _validated_path(points, times)
    method, duration, dt = _validated_settings(method, duration, dt, at_knots)
    if boundary not in BOUNDARIES:
        raise InputError(f"unknown boundary {boundary!r}; expected one of: {', '.join(BOUNDARIES)}")
    dof = points.shape[1]
    vmax = limits.parse_limits(vmax, dof, "vmax")
    amax = limits.parse_limits(amax, dof, "amax")
    if closed:
        _check_closed(points, method, boundary, hold_until)
        motion = _motion(points, times, method, duration, vmax, amax, boundary, closed=True)
        return _sample_within_limits(motion, dt, at_knots, vmax, amax, method)
    if hold_until is not None:
        return _retime_held(points, times, method, duration, dt, vmax, amax, at_knots,
                            boundary, hold_until, recorded)
    motion = _motion(points, times, method, duration, vmax, amax, boundary)
    return _sample_within_limits(motion, dt, at_knots, vmax, amax, method)


def _check_closed(points, method, boundary, hold_until) -> None:
    """A loop is timed periodically: quintic, no recorded ends, no hold, 3 samples."""
    if len(points) < 3:
        raise InputError(f"a closed path (closed: true) needs at least 3 samples, "
                         f"got {len(points)}")
    if method == "toppra":
        raise InputError("the toppra method does not time a closed path (closed: true) "
                         "periodically (it starts and ends at fixed speeds); use the quintic "
                         "method (edit --retime quintic, retime --method quintic), which "
                         "gives one periodic lap")
    if boundary != "rest":
        raise InputError(f"boundary {boundary!r} does not apply to a closed path (closed: "
                         "true): one lap is timed periodically; leave out the boundary")
    if hold_until is not None:
        raise InputError("a hold (an executed prefix) is not supported on a closed path "
                         "(closed: true)")


def _retime_held(points, times, method, duration, dt, vmax, amax, at_knots, boundary,
                 hold, recorded) -> TimedTrajectory:
    """Retime after an executed prefix (:mod:`laptraj.retime.held`)."""
    from laptraj.constraints.kinds.hold import JUNCTION
    from laptraj.retime.held import held_motion, held_toppra_motion

    if isinstance(hold, bool) or not isinstance(hold, (int, np.integer)):
        raise InputError(f"`hold_until` must be a sample index, got {hold!r}")
    if duration is not None:
        raise InputError("a hold keeps the executed samples' times: leave out `duration`")
    if method == "quintic" and (vmax is not None or amax is not None):
        raise InputError("with a hold, velocity and acceleration limits need the toppra method "
                         "(a quintic rest slowed to limits would jolt at the last executed "
                         "sample); or leave out the limits")
    recorded = points if recorded is None else np.asarray(recorded, dtype=float)
    if recorded.shape != points.shape or not np.all(np.isfinite(recorded)):
        raise InputError(f"`recorded` must be finite with the shape of `points` "
                         f"{points.shape}, got {recorded.shape}")
    if method == "toppra":
        if vmax is None or amax is None:
            raise InputError("the toppra method needs both `vmax` and `amax`")
        motion = held_toppra_motion(points, times, int(hold), recorded, boundary, vmax, amax)
    else:
        motion = held_motion(points, times, int(hold), recorded, boundary, vmax, amax)
    timed = _sample(motion, dt, at_knots)
    if at_knots:  # the executed and the junction samples exactly as recorded
        positions = np.array(timed.positions)
        pinned = min(hold + JUNCTION, len(points) - 1) + 1
        positions[:pinned] = points[:pinned]
        timed = TimedTrajectory(timed.t, positions, timed.velocities, timed.accelerations)
    after = timed.t > times[hold]
    if (vmax is not None or amax is not None) and after.any():
        limits.require_within(timed.velocities[after], timed.accelerations[after], vmax, amax,
                              "quintic")
    return timed


def _validated_path(points, times) -> tuple[np.ndarray, np.ndarray | None]:
    """Check the samples and the time column; return them as float arrays."""
    points = check_points(points, copy=True)
    if len(points) < 2:
        raise InputError(f"retiming needs at least 2 samples, got {len(points)}")
    check_scale(points, "retimed", "retiming")
    if np.all(points == points[0]):
        raise InputError("the path has only one distinct point: there is nothing to retime")
    if times is None:
        return points, None
    times = np.array(times, dtype=float).reshape(-1)
    if len(times) != len(points):
        raise InputError(f"`times` has {len(times)} values for {len(points)} samples")
    bad = np.flatnonzero(~np.isfinite(times))
    if bad.size:
        raise InputError(f"`times` has a non-finite value in row {bad[0]}")
    steps = np.flatnonzero(np.diff(times) <= 0)
    if steps.size:
        i = steps[0] + 1
        raise InputError(
            f"`times` must be strictly increasing: row {i} (t={times[i]:g}) "
            f"does not come after row {i - 1} (t={times[i - 1]:g})"
        )
    check_time_scale(points, times, "retiming")
    return points, times


def _positive(value, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
        raise InputError(f"`{name}` must be a number, got {value!r}")
    if not (math.isfinite(value) and value > 0):
        raise InputError(f"`{name}` must be positive and finite, got {value:g}")
    return float(value)


def _validated_settings(method, duration, dt, at_knots) -> tuple[str, float | None, float]:
    """Check ``method``, ``duration`` and ``dt`` on their own and against each other."""
    if method not in METHODS:
        raise InputError(f"unknown retime method {method!r}; expected one of: {', '.join(METHODS)}")
    if duration is not None:
        duration = _positive(duration, "duration")
        if method == "toppra":
            raise InputError(
                "`duration` does not apply to the toppra method, which computes the "
                "shortest duration under `vmax` and `amax`"
            )
    dt = _positive(dt, "dt")
    if duration is not None and not at_knots:
        _check_dt(dt, duration)
    return method, duration, dt


def _check_dt(dt: float, duration: float) -> None:
    if dt >= duration:
        raise InputError(
            f"`dt` ({dt:g} s) must be smaller than the trajectory's duration ({duration:.6g} s)"
        )


def _motion(points, times, method, duration, vmax, amax, boundary, path_limits=(),
            closed=False) -> Motion:
    """Build the continuous motion and fit it to the limits.

    ``path_limits``: further toppra constraints (see
    :class:`laptraj.retime.toppra_.PathLimit`), toppra only. ``closed``: one
    periodic lap (quintic only, :mod:`laptraj.retime.periodic`).
    """
    has_limits = vmax is not None or amax is not None
    if method == "toppra":
        if vmax is None or amax is None:
            raise InputError("the toppra method needs both `vmax` and `amax`")
        from laptraj.retime.toppra_ import toppra_motion

        speeds = _recorded_speeds(points, times, vmax) if boundary == "recorded" else (0, 0)
        motion = toppra_motion(points, vmax, amax, start_speed=speeds[0], end_speed=speeds[1],
                               path_limits=path_limits)
        return limits.repair(motion, vmax, amax, "toppra")
    if duration is None and times is None and not has_limits:
        raise InputError(
            "the quintic method needs a `duration`, a time column, or `vmax`/`amax` limits"
        )
    if closed:
        from laptraj.retime.periodic import periodic_motion

        motion = periodic_motion(points, times, duration)
    else:
        motion = quintic_motion(points, times, duration, boundary)
    if not has_limits:
        return motion
    if duration is None:
        return limits.fit_to_limits(motion, vmax, amax)
    return limits.repair(motion, vmax, amax, "quintic")


def _recorded_speeds(points, times, vmax) -> tuple[float, float]:
    """The recording's speeds at both ends, checked against ``vmax``."""
    if times is None:
        raise InputError(
            "`boundary: recorded` with the toppra method needs a time column "
            "(the recording's speeds at its ends)"
        )
    states = recorded_states(times, points)
    for label, state in zip(("starts", "ends"), states, strict=True):
        over = np.abs(state.velocity) / vmax
        if over.max() > 1 + limits.TOLERANCE:
            axis = int(np.argmax(over))
            raise InputError(
                f"the recording {label} at {abs(state.velocity[axis]):.6g} on axis {axis}, "
                f"above `vmax` ({vmax[axis]:g}): toppra cannot keep it; use `boundary: rest`"
            )
    start, end = (float(np.linalg.norm(state.velocity)) for state in states)
    return start, end


def _sample_times(motion: Motion, dt: float, at_knots: bool) -> np.ndarray:
    """Output times: the knots, or every ``dt`` from the start plus the end time."""
    duration = motion.duration
    if not math.isfinite(duration):
        raise InputError("`vmax`/`amax` are too small for this path: the duration would overflow")
    if at_knots:
        return motion.knot_times
    _check_dt(dt, duration)
    steps = math.floor(duration / dt * (1 + 1e-12))
    if steps + 2 > MAX_ROWS:
        raise InputError(
            f"sampling {duration:.6g} s every {dt:g} s gives more than {MAX_ROWS} rows; "
            "increase `dt`"
        )
    offsets = dt * np.arange(steps + 1)
    if duration - offsets[-1] > 1e-9 * dt:
        offsets = np.r_[offsets, duration]
    else:
        offsets[-1] = duration
    return motion.start + offsets


def _sample(motion: Motion, dt: float, at_knots: bool) -> TimedTrajectory:
    times = _sample_times(motion, dt, at_knots)
    return TimedTrajectory(times, *motion.at(times))


def _sample_within_limits(motion, dt, at_knots, vmax, amax, label) -> TimedTrajectory:
    """Sample the motion; if the samples exceed a limit, stretch once more, else fail."""
    timed = _sample(motion, dt, at_knots)
    if vmax is None and amax is None:
        return timed
    peaks = limits.peak_rates(timed.velocities, timed.accelerations)
    repaired = limits.repair(motion, vmax, amax, label, peaks=peaks)
    if repaired is not motion:
        timed = _sample(repaired, dt, at_knots)
        limits.require_within(timed.velocities, timed.accelerations, vmax, amax, label)
    return timed


__all__ = ["BOUNDARIES", "METHODS", "EndState", "LimitRepairWarning", "TimedTrajectory", "retime"]
