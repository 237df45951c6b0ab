"""Time-optimal parameterization under per-axis limits, with toppra (TOPP-RA).

The path is toppra's ``SplineInterpolator`` (a not-a-knot cubic spline)
through the distinct samples, parametrized by cumulative arc length, so the
path parameter is strictly increasing. toppra finds the fastest rest-to-rest
motion along it under ``|v_j| <= vmax_j`` and ``|a_j| <= amax_j`` and
returns it with the constant-acceleration parametrizer.

Two choices keep toppra's output within its limits and its numbers sane:

* Gridpoints (where toppra enforces the constraints) include every sample's
  path parameter, each interval between samples split in at least
  ``GRID_PER_INTERVAL`` (more on short paths, at least ``MIN_GRIDPOINTS``),
  and in more where the spline bends fast (:func:`stages_per_interval`).
  The cubic's second derivative, which drives the acceleration, is linear
  between samples and so peaks *at* samples: toppra's default grid misses
  those peaks. Measured on five LASA demos (1000 samples, metres, vmax 0.5,
  amax 2): default grid, acceleration up to 72x the limit; 2000 or 4000
  uniform gridpoints, up to 3.1x and 2.7x; samples and midpoints, at most
  1.006x at the gridpoints but up to 1.46x *between* them (LASA NShape,
  mid-stage). Inside a stage the acceleration is a quadratic in the path
  parameter whose curvature is set by the spline's third derivative, so
  gridpoints are added from it before solving: on 60 LASA demos (demos 0
  and 3 of every shape) one solve then stays within 1.0034x, with 0-7% more
  gridpoints and durations 0-0.3% shorter. Where a solution still exceeds a
  limit by more than 1%, those stages are split and toppra runs again,
  which costs less duration than stretching the whole motion.
* The problem is solved in units where the path length is 1 and the
  binding limit is about 1, since toppra's solver uses absolute tolerances
  (an ``amax`` of 1e-12 m/s^2 otherwise fails).

Limits on other quantities along the path (the angular velocity and
acceleration of a pose trajectory's orientation,
:mod:`laptraj.pose_timing`) enter toppra as further constraints through
``path_limits``: objects with the methods of :class:`PathLimit`. They are
enforced in the same solve, and checked and refined on the same grid, so
the motion is time-optimal under all the limits together.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import warnings
from collections.abc import Iterator, Sequence
from typing import Any, Protocol

import numpy as np

from laptraj.errors import InputError, SolverError
from laptraj.retime.limits import (
    TOLERANCE,
    LimitRepairWarning,
    Motion,
    arc_lengths,
    distinct_samples,
    worst_excess,
)

#: Gridpoints per interval between adjacent samples (at least).
GRID_PER_INTERVAL = 2
#: Gridpoints over the whole path (at least).
MIN_GRIDPOINTS = 1000
#: Acceleration allowed to bulge between gridpoints (fraction of the limit) by the grid rule.
BULGE_FRACTION = 0.005
#: Most gridpoints per sample interval the grid rule places.
MAX_GRID_PER_INTERVAL = 64
#: Grid refinements where the solution exceeds a limit between gridpoints (at most).
MAX_REFINEMENTS = 3
#: Each refined stage is split in this many.
REFINE_SPLIT = 4
#: Largest limit passed to toppra, in units where the binding limit is 1.
MAX_SOLVER_LIMIT = 1e12

#: What to change, by toppra return code name.
_ADVICE = {
    "FailUncontrollable": (
        "the path cannot be followed under these limits or is badly conditioned; "
        "smooth the path (sharp corners, near-duplicate samples) or change `vmax`/`amax`"
    ),
    "ErrForwardPassFail": (
        "numerical failure in toppra's forward pass; smooth or resample the path, "
        "or use `vmax`/`amax` of less different magnitudes across axes"
    ),
    "ErrShortPath": "the path is too short for toppra; check its units",
}
_DEFAULT_ADVICE = (
    "smooth or resample the path, or use `vmax`/`amax` of less different magnitudes across axes"
)


class PathLimit(Protocol):
    """A limit on a quantity along the path, enforced inside toppra.

    Methods receive the problem in solver units (:class:`_Problem`: its
    ``path_params``, ``time_unit``) and work on toppra's path parameter ``s``
    (arc length over the path length).
    """

    #: How messages name the limit (``"`wmax`/`alphamax`"``).
    label: str

    def time_scale(self, path_params: np.ndarray) -> float:
        """Seconds the limit alone needs at least (about): the solver's time unit is
        at least this, so that a binding limit is about 1 in solver units."""
        ...

    def constraints(self, problem: _Problem) -> list:
        """toppra constraints, in solver units."""
        ...

    def stage_ratios(self, problem: _Problem, grid: np.ndarray,
                     speeds: np.ndarray) -> np.ndarray:
        """Peak over limit in each grid stage, shape (N - 1,), for the solution
        with path velocities ``speeds`` (solver units) at the gridpoints ``grid``."""
        ...

    def bulge_rates(self, problem: _Problem) -> np.ndarray:
        """Per sample interval, shape (k - 1,), the quantity's third derivative in ``s``
        over its limit (solver units), for the grid rule of :func:`stages_per_interval`."""
        ...


def gridpoints(path_params: np.ndarray, stages: np.ndarray | None = None) -> np.ndarray:
    """toppra gridpoints: every sample's path parameter, each interval split evenly.

    Parameters
    ----------
    path_params : ndarray, shape (k,)
        Strictly increasing path parameters of the samples.
    stages : ndarray of int, shape (k - 1,), optional
        Stages per sample interval, e.g. from :func:`stages_per_interval`
        (raised to the default below where smaller).

    Returns
    -------
    ndarray, shape (sum(stages) + 1,)
        By default ``m = max(GRID_PER_INTERVAL, ceil((MIN_GRIDPOINTS - 1) /
        (k - 1)))`` stages per sample interval; every sample is a gridpoint.
    """
    widths = np.diff(path_params)
    base = max(GRID_PER_INTERVAL, -(-(MIN_GRIDPOINTS - 1) // len(widths)))
    counts = np.full(len(widths), base) if stages is None else np.maximum(stages, base)
    first = np.cumsum(counts) - counts
    offsets = np.arange(counts.sum()) - np.repeat(first, counts)
    inner = np.repeat(path_params[:-1], counts) + np.repeat(widths / counts, counts) * offsets
    return np.r_[inner, path_params[-1]]


def stages_per_interval(spline, vlim: np.ndarray, alim: np.ndarray,
                        extra_rates: np.ndarray | None = None) -> np.ndarray:
    """Stages per sample interval that keep the acceleration's bulge below ``BULGE_FRACTION``.

    Inside a toppra stage of width ``h`` the path acceleration ``u`` is
    constant and ``x = sd**2`` is linear (``x' = 2 u``), so on a cubic
    spline ``a_j = q_j'' x + q_j' u`` has ``a_j'' = 5 q_j''' u``: between
    two gridpoints where toppra enforces ``|a_j| <= alim_j`` it rises at
    most ``h**2 |a_j''| / 8`` above them. ``|u|`` is bounded before solving
    by ``sum_j |q_j'| alim_j`` (with the arc length as parameter ``u`` is
    about the tangential acceleration) and by each axis's own limit,
    ``(alim_j + |q_j''| x_max) / |q_j'|``, with ``x_max`` from the velocity
    limits.

    Parameters
    ----------
    spline : scipy.interpolate.CubicSpline
        The path in solver units (toppra's ``SplineInterpolator.cspl``).
    vlim, alim : ndarray, shape (d,)
        Limits in solver units.
    extra_rates : ndarray, shape (k - 1,), optional
        The same rate (third derivative in ``s`` over the limit) of other
        limited quantities along the path (:meth:`PathLimit.bulge_rates`),
        taken with the same bound on ``u``.

    Returns
    -------
    ndarray of int, shape (k - 1,)
        Between 1 and ``MAX_GRID_PER_INTERVAL``.
    """
    coeffs = spline.c.reshape(4, spline.c.shape[1], -1)  # (4, k - 1, d), also for one axis
    widths = np.diff(spline.x)[:, None]
    end_slopes = coeffs[2] + widths * (2 * coeffs[1] + 3 * widths * coeffs[0])
    slopes = np.maximum(np.abs(coeffs[2]), np.abs(end_slopes))
    bends = np.maximum(np.abs(2 * coeffs[1]), np.abs(2 * coeffs[1] + 6 * widths * coeffs[0]))
    with np.errstate(divide="ignore", invalid="ignore"):
        x_max = np.min(vlim**2 / slopes**2, axis=1, keepdims=True)
        own_limits = np.min((alim + bends * x_max) / slopes, axis=1)
        u_max = np.minimum((slopes * alim).sum(axis=1), own_limits)
        rates = np.max(np.abs(6 * coeffs[0]) / alim, axis=1)
        if extra_rates is not None:
            rates = np.maximum(rates, extra_rates)
        counts = widths[:, 0] * np.sqrt(0.625 * rates * u_max / BULGE_FRACTION)
    counts = np.nan_to_num(counts, nan=1.0, posinf=MAX_GRID_PER_INTERVAL)
    return np.clip(np.ceil(counts), 1, MAX_GRID_PER_INTERVAL).astype(int)


def toppra_motion(
    points: np.ndarray,
    vmax: np.ndarray,
    amax: np.ndarray,
    *,
    start_speed: float = 0.0,
    end_speed: float = 0.0,
    path_limits: Sequence[PathLimit] = (),
) -> Motion:
    """The time-optimal motion along the samples under per-axis limits.

    Where the solution exceeds a limit by more than 1% between gridpoints,
    the grid is refined there and toppra runs again (up to
    ``MAX_REFINEMENTS`` times), with a :class:`LimitRepairWarning`.

    Parameters
    ----------
    points : ndarray, shape (n, d)
        Validated samples (finite, at least two distinct); consecutive
        duplicates are merged.
    vmax, amax : ndarray, shape (d,)
        Validated positive limits.
    start_speed, end_speed : float
        Speed ``|v|`` (length per second) at the first and the last sample,
        along the path; 0 (the default) starts and ends at rest. They set
        toppra's ``sd_start`` and ``sd_end``.
    path_limits : sequence of PathLimit
        Further limits along the path, enforced by toppra with the others
        (and refined where exceeded between gridpoints, as they are).

    Returns
    -------
    Motion
        Starting at time 0 at the given speed (the acceleration at the ends
        is whatever is fastest).

    Raises
    ------
    SolverError
        When toppra fails (the message names its return code), e.g. when a
        start or end speed cannot be reached under the limits.
    """
    samples = points[distinct_samples(points)]
    lengths = arc_lengths(samples)
    problem = _Problem.scaled(samples, lengths, vmax, amax, (start_speed, end_speed),
                              tuple(path_limits))
    bulges = [limit.bulge_rates(problem) for limit in problem.path_limits]
    grid = gridpoints(problem.path_params, stages_per_interval(
        problem.spline.cspl, problem.vlim, problem.alim,
        np.max(bulges, axis=0) if bulges else None))
    for refinement in range(MAX_REFINEMENTS + 1):
        speeds = problem.path_speeds(grid)
        motion = problem.motion(grid, speeds)
        vpeaks, apeaks = motion.segment_peaks()
        over = np.maximum((vpeaks / vmax).max(axis=1), (apeaks / amax).max(axis=1))
        extra = [limit.stage_ratios(problem, grid, speeds) for limit in problem.path_limits]
        if refinement == 0:
            worst = max(range(len(extra)), key=lambda k: extra[k].max(), default=None)
            first = (vpeaks.max(axis=0), apeaks.max(axis=0), len(grid),
                     (0.0, "") if worst is None else (float(extra[worst].max()),
                                                      problem.path_limits[worst].label))
        for ratios in extra:
            over = np.maximum(over, ratios)
        if over.max() <= 1 + TOLERANCE or refinement == MAX_REFINEMENTS:
            break
        grid = refined_grid(grid, over > 1 + TOLERANCE)
    if refinement:
        excess, where = worst_excess(first[0], first[1], vmax, amax)
        if first[3][0] - 1 > excess:
            where = f"{first[3][1]} by {100 * (first[3][0] - 1):.1f}%"
        warnings.warn(
            f"toppra's solution exceeded {where} between its gridpoints; re-ran it with a "
            f"finer grid there ({len(grid)} gridpoints instead of {first[2]})",
            LimitRepairWarning,
            stacklevel=4,
        )
    return motion


def refined_grid(grid: np.ndarray, stages: np.ndarray) -> np.ndarray:
    """Split the flagged grid stages and their neighbours in ``REFINE_SPLIT`` each.

    Parameters
    ----------
    grid : ndarray, shape (N,)
    stages : ndarray of bool, shape (N - 1,)

    Returns
    -------
    ndarray, shape (M,)
        The finer, strictly increasing grid (a superset of ``grid``).
    """
    flagged = np.convolve(stages, np.ones(3), mode="same") > 0
    fractions = np.arange(1, REFINE_SPLIT) / REFINE_SPLIT
    inserted = grid[:-1][flagged, None] + np.diff(grid)[flagged, None] * fractions
    return np.sort(np.r_[grid, inserted.ravel()])


@dataclasses.dataclass(frozen=True)
class _Problem:
    """The toppra problem in solver units (path length 1, binding limit about 1)."""

    spline: Any  # toppra.SplineInterpolator through the waypoints
    path_params: np.ndarray  # (k,), arc length / length
    vlim: np.ndarray  # (d,)
    alim: np.ndarray  # (d,)
    speeds: tuple[float, float]  # path velocity at both ends, solver units
    origin: np.ndarray  # (d,)
    length: float  # metres (or the samples' unit) per solver unit
    time_unit: float  # seconds per solver unit
    path_limits: tuple = ()  # PathLimit objects

    @classmethod
    def scaled(cls, samples, lengths, vmax, amax, end_speeds=(0.0, 0.0),
               path_limits: tuple = ()) -> _Problem:
        length = float(lengths[-1])
        path_params = lengths / length
        floor = max((limit.time_scale(path_params) for limit in path_limits), default=0.0)
        time_unit, vlim, alim = _solver_units(length, vmax, amax, floor)
        spline = _spline(path_params, (samples - samples[0]) / length)
        # |v| = |q'(s)| sd (length / time_unit), and |q'| is only about 1 at the ends.
        slopes = np.linalg.norm(_column(spline(path_params[[0, -1]], 1)), axis=1)
        start, end = (
            float(speed) * time_unit / length / float(slope)
            for speed, slope in zip(end_speeds, slopes, strict=True)
        )
        return cls(spline, path_params, vlim, alim, (start, end), samples[0], length, time_unit,
                   path_limits)

    def constraints(self) -> list:
        """toppra's constraints on the path, in solver units."""
        import toppra.constraint

        return [
            toppra.constraint.JointVelocityConstraint(np.c_[-self.vlim, self.vlim]),
            toppra.constraint.JointAccelerationConstraint(np.c_[-self.alim, self.alim]),
            *(c for limit in self.path_limits for c in limit.constraints(self)),
        ]

    def solve(self, grid: np.ndarray) -> Motion:
        """Run toppra on ``grid``; the resulting motion in physical units."""
        return self.motion(grid, self.path_speeds(grid))

    def path_speeds(self, grid: np.ndarray) -> np.ndarray:
        """toppra's path velocities at the gridpoints, shape (N,), solver units."""
        return _parametrize(self.spline, self.constraints(), grid, self.speeds)

    def motion(self, grid: np.ndarray, speeds: np.ndarray) -> Motion:
        """The motion of path velocities ``speeds`` at ``grid``, in physical units."""
        path = self.spline
        stage_times = _stage_times(grid, speeds)
        knots = stage_times[np.searchsorted(grid, self.path_params)]
        return Motion(
            evaluate=_evaluator(path, grid, speeds, stage_times, self),
            nominal_breaks=stage_times * self.time_unit,
            nominal_knots=knots * self.time_unit,
            coarse_peaks=lambda: _stage_peaks(path, grid, speeds, self),
            path_state=_path_state(grid, speeds, stage_times, self.time_unit),
        )


def _solver_units(
    length: float, vmax: np.ndarray, amax: np.ndarray, floor: float = 0.0
) -> tuple[float, np.ndarray, np.ndarray]:
    """Time unit and limits in units where the path length and the binding limit are 1.

    ``floor`` (seconds) is the least time unit other limits along the path
    ask for (:meth:`PathLimit.time_scale`).

    Returns
    -------
    time_unit : float
        Seconds per solver time unit.
    vlim, alim : ndarray, shape (d,)
        The limits in solver units, at least 1, capped at ``MAX_SOLVER_LIMIT``.
    """
    with np.errstate(over="ignore"):
        time_unit = max(length / float(vmax.min()), math.sqrt(length / float(amax.min())),
                        floor)
        vlim = vmax * (time_unit / length)
        alim = amax * (time_unit / length) * time_unit
    if not math.isfinite(time_unit):
        raise InputError(
            f"`vmax`/`amax` are too small for a path of length {length:g}: "
            "the duration would overflow"
        )
    # A limit this far above the binding one never binds; capping keeps toppra finite.
    return time_unit, np.minimum(vlim, MAX_SOLVER_LIMIT), np.minimum(alim, MAX_SOLVER_LIMIT)


@contextlib.contextmanager
def _quiet_toppra() -> Iterator[None]:
    """Silence toppra's log messages and numpy's warnings: failures are checked instead."""
    logger = logging.getLogger("toppra")
    level = logger.level
    logger.setLevel(logging.CRITICAL + 1)
    try:
        with np.errstate(all="ignore"):
            yield
    finally:
        logger.setLevel(level)


def _spline(path_params: np.ndarray, waypoints: np.ndarray):
    """toppra's cubic-spline path through the waypoints."""
    # toppra costs ~1 s to import (scipy.interpolate, matplotlib): only retiming pays it.
    import toppra

    with _quiet_toppra():
        try:
            return toppra.SplineInterpolator(path_params, waypoints)
        except Exception as err:  # toppra reports bad input with asserts and ValueErrors
            raise SolverError(
                f"toppra raised {type(err).__name__} ({err}); {_DEFAULT_ADVICE}"
            ) from err


def _parametrize(path, constraints: list, grid: np.ndarray, end_speeds: tuple[float, float]):
    """Run toppra; return the path velocity at the gridpoints, shape (N,)."""
    import toppra.algorithm

    with _quiet_toppra():
        try:
            instance = toppra.algorithm.TOPPRA(
                constraints, path, gridpoints=grid, parametrizer="ParametrizeConstAccel"
            )
            trajectory = instance.compute_trajectory(*end_speeds)
        except Exception as err:  # toppra reports bad input with asserts and ValueErrors
            raise SolverError(
                f"toppra raised {type(err).__name__} ({err}); {_DEFAULT_ADVICE}"
            ) from err
    code = instance.problem_data.return_code
    speeds = instance.problem_data.sd_vec
    if trajectory is None or speeds is None:
        advice = _ADVICE.get(code.name, _DEFAULT_ADVICE)
        if any(end_speeds):
            advice = "the start or end speed may be out of reach under these limits; " + advice
        reason = str(code.value).split(": ", 1)[-1]
        raise SolverError(f"toppra failed with return code {code.name} ({reason}): {advice}")
    return np.asarray(speeds, dtype=float)


def _stage_times(grid: np.ndarray, speeds: np.ndarray) -> np.ndarray:
    """Time at each gridpoint under constant path acceleration per stage, shape (N,)."""
    with np.errstate(all="ignore"):
        durations = 2.0 * np.diff(grid) / (speeds[:-1] + speeds[1:])
    if not np.all(np.isfinite(durations) & (durations > 0)):
        raise SolverError(
            "toppra returned a motion that stops inside the path (zero path velocity); "
            + _DEFAULT_ADVICE
        )
    return np.r_[0.0, np.cumsum(durations)]


def _stage_state(grid, speeds, stage_times):
    """``state(scaled)``: toppra's path parameter ``s``, path velocity and path
    acceleration at solver times, each (m,), as ``toppra.ParametrizeConstAccel``
    computes them (which loops in Python over the requested times)."""
    path_accels = 0.5 * np.diff(speeds**2) / np.diff(grid)
    last = len(grid) - 2

    def state(scaled: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        stage = np.clip(np.searchsorted(stage_times, scaled, side="right") - 1, 0, last)
        elapsed = scaled - stage_times[stage]
        u = path_accels[stage]
        s = np.clip(grid[stage] + speeds[stage] * elapsed + 0.5 * u * elapsed**2,
                    grid[stage], grid[stage + 1])
        return s, np.maximum(speeds[stage] + u * elapsed, 0.0), u

    return state


def _path_state(grid, speeds, stage_times, time_unit: float):
    """``path_state(times)``: toppra's path parameter ``s`` and its first two time
    derivatives (per second) at nominal times, each shape (m,)."""
    state = _stage_state(grid, speeds, stage_times)

    def path_state(times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        s, sd, u = state(np.asarray(times, dtype=float) / time_unit)
        return s, sd / time_unit, u / time_unit**2

    return path_state


def _evaluator(path, grid, speeds, stage_times, problem: _Problem):
    """Vectorized evaluation of toppra's constant-acceleration parametrization,
    mapped back from the solver's units."""
    state = _stage_state(grid, speeds, stage_times)
    length, time_unit = problem.length, problem.time_unit
    rate_scales = {1: length / time_unit, 2: length / time_unit / time_unit}

    def evaluate(times: np.ndarray, orders: tuple[int, ...]) -> tuple[np.ndarray, ...]:
        s, sd, u = state(np.asarray(times, dtype=float) / time_unit)
        sd = sd[:, None]
        q_s = _column(path(s, 1)) if max(orders) > 0 else None
        results = []
        for order in orders:
            if order == 0:
                results.append(problem.origin + length * _column(path(s)))
            elif order == 1:
                results.append(rate_scales[1] * (q_s * sd))
            else:
                results.append(rate_scales[2] * (_column(path(s, 2)) * sd**2 + q_s * u[:, None]))
        return tuple(results)

    return evaluate


def _stage_peaks(path, grid, speeds, problem: _Problem) -> tuple[np.ndarray, np.ndarray]:
    """Per-stage peaks of ``|v|`` and ``|a|`` at both ends and the middle of each stage.

    With constant path acceleration ``u`` in a stage, the squared path
    velocity is linear in the path parameter, so the same formulas as
    :func:`_evaluator` can be evaluated at gridpoints and stage midpoints
    directly, with no time lookup; the acceleration is taken on both sides
    of every gridpoint, where ``u`` jumps.

    Returns
    -------
    vpeaks, apeaks : ndarray, shape (N - 1, d)
    """
    squared = speeds**2
    u = (0.5 * np.diff(squared) / np.diff(grid))[:, None]
    n = len(grid)
    where = np.r_[grid, 0.5 * (grid[:-1] + grid[1:])]
    q_s, q_ss = _column(path(where, 1)), _column(path(where, 2))
    x_ends = squared[:, None]
    x_mid = 0.5 * (x_ends[:-1] + x_ends[1:])
    speed = np.abs(q_s[:n]) * speeds[:, None]
    vpeaks = np.maximum(np.maximum(speed[:-1], speed[1:]), np.abs(q_s[n:]) * np.sqrt(x_mid))
    apeaks = np.maximum(
        np.abs(q_ss[: n - 1] * x_ends[:-1] + q_s[: n - 1] * u),
        np.abs(q_ss[1:n] * x_ends[1:] + q_s[1:n] * u),
    )
    apeaks = np.maximum(apeaks, np.abs(q_ss[n:] * x_mid + q_s[n:] * u))
    length, time_unit = problem.length, problem.time_unit
    return vpeaks * (length / time_unit), apeaks * (length / time_unit / time_unit)


def _column(values: np.ndarray) -> np.ndarray:
    """toppra returns shape (m,) for a one-axis path: make it (m, 1)."""
    values = np.asarray(values, dtype=float)
    return values[:, None] if values.ndim == 1 else values
