"""Velocity and acceleration limits, and the continuous motions they apply to.

Both time parameterizations produce a :class:`Motion`: a trajectory that can
be evaluated at any time, smooth between known break times, on which the
peak velocity and acceleration are searched segment by segment. Stretching
time uniformly by ``r`` scales velocity by ``1/r`` and acceleration by
``1/r**2`` (positions are unchanged), so the shortest stretch that meets the
limits is exact and cheap: ``r = max(max|v| / vmax, sqrt(max|a| / amax))``.

This module also holds the path preprocessing both methods share: merging
consecutive duplicate samples and cumulative arc length.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np

from laptraj._validate import unique_sorted
from laptraj.errors import InputError, LaptrajWarning, SolverError

#: A limit counts as exceeded when a peak is more than this fraction above it.
TOLERANCE = 0.01

#: Consecutive samples closer than this fraction of the path's extent are
#: duplicates (a robot at standstill records identical samples).
DUPLICATE_FRACTION = 1e-12

Evaluator = Callable[[np.ndarray, tuple[int, ...]], tuple[np.ndarray, ...]]


class LimitRepairWarning(LaptrajWarning):
    """A trajectory exceeded a limit by more than 1% and was repaired.

    The repair is a toppra run on a finer grid where it exceeded, or a
    uniform time stretch of the whole motion.
    """


# --- limits ---------------------------------------------------------------------------------


def parse_limits(value: Any, dof: int, name: str) -> np.ndarray | None:
    """Validate a velocity or acceleration limit.

    Parameters
    ----------
    value : None, float or sequence of float
        One limit for every axis or one per axis.
    dof : int
        Number of axes ``d``.
    name : str
        Parameter name used in error messages (``vmax``, ``amax``).

    Returns
    -------
    ndarray, shape (d,) or None
        The per-axis limits, or ``None`` when ``value`` is ``None``.

    Raises
    ------
    InputError
        On a wrong number of values or a zero, negative or non-finite value.
    """
    if value is None:
        return None
    try:
        limits = np.atleast_1d(np.asarray(value, dtype=float))
    except (TypeError, ValueError):
        raise InputError(f"`{name}` must be a number or a list of numbers, got {value!r}") from None
    if limits.ndim != 1 or limits.size not in (1, dof):
        raise InputError(f"`{name}` needs 1 value or {dof} (one per axis), got {limits.size}")
    bad = np.flatnonzero(~(np.isfinite(limits) & (limits > 0)))
    if bad.size:
        axis = f" (axis {bad[0]})" if limits.size > 1 else ""
        raise InputError(f"`{name}` must be positive and finite, got {limits[bad[0]]:g}{axis}")
    return np.broadcast_to(limits, (dof,)).copy()


def peak_rates(velocities: np.ndarray, accelerations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-axis peaks ``max |v|`` and ``max |a|``.

    Parameters
    ----------
    velocities, accelerations : ndarray, shape (m, d)

    Returns
    -------
    vpeak, apeak : ndarray, shape (d,)
    """
    return np.abs(velocities).max(axis=0), np.abs(accelerations).max(axis=0)


def limit_ratios(
    vpeak: np.ndarray, apeak: np.ndarray, vmax: np.ndarray | None, amax: np.ndarray | None
) -> dict[str, np.ndarray]:
    """Peak over limit, per axis, for each limit that is set.

    Returns
    -------
    dict
        ``{"vmax": ndarray (d,), "amax": ndarray (d,)}`` for the limits given.
    """
    ratios = {}
    if vmax is not None:
        ratios["vmax"] = vpeak / vmax
    if amax is not None:
        ratios["amax"] = apeak / amax
    return ratios


def stretch_factor(
    vpeak: np.ndarray, apeak: np.ndarray, vmax: np.ndarray | None, amax: np.ndarray | None
) -> float:
    """The uniform time stretch that brings the peaks exactly to the limits.

    ``r = max(max(vpeak / vmax), sqrt(max(apeak / amax)))``; ``r < 1``
    means the motion could be faster.
    """
    ratios = limit_ratios(vpeak, apeak, vmax, amax)
    factors = [ratios["vmax"].max()] if "vmax" in ratios else []
    if "amax" in ratios:
        factors.append(math.sqrt(ratios["amax"].max()))
    return float(max(factors))


def worst_excess(
    vpeak: np.ndarray, apeak: np.ndarray, vmax: np.ndarray | None, amax: np.ndarray | None
) -> tuple[float, str]:
    """The largest relative excess over a limit, and a phrase naming the binding limit.

    Returns
    -------
    excess : float
        ``max(peak / limit) - 1`` over both limits and all axes (negative
        when every limit is met with room to spare).
    where : str
        The limit that needs the largest time stretch, e.g.
        ``"`amax` by 6.2% on axis 1"``.
    """
    ratios = limit_ratios(vpeak, apeak, vmax, amax)
    excess = max(float(ratio.max()) for ratio in ratios.values()) - 1

    def stretch_needed(name: str) -> float:
        return float(ratios[name].max()) ** (0.5 if name == "amax" else 1.0)

    name = max(ratios, key=stretch_needed)
    axis = int(np.argmax(ratios[name]))
    return excess, f"`{name}` by {100 * (ratios[name][axis] - 1):.1f}% on axis {axis}"


def require_within(
    velocities: np.ndarray,
    accelerations: np.ndarray,
    vmax: np.ndarray | None,
    amax: np.ndarray | None,
    label: str,
) -> None:
    """Raise :class:`SolverError` when sampled output exceeds a limit by more than 1%.

    Parameters
    ----------
    velocities, accelerations : ndarray, shape (m, d)
        The sampled output.
    vmax, amax : ndarray, shape (d,) or None
    label : str
        What produced the output, for the message.
    """
    if vmax is None and amax is None:
        return
    excess, where = worst_excess(*peak_rates(velocities, accelerations), vmax, amax)
    if excess > TOLERANCE:
        raise SolverError(
            f"the {label} trajectory still exceeds {where} after stretching its time; "
            "smooth or resample the path"
        )


# --- motions --------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, eq=False)
class Motion:
    """A continuous trajectory, piecewise smooth, uniformly stretchable in time.

    Attributes
    ----------
    evaluate : callable
        ``evaluate(times, orders)``: for nominal times, shape (m,), inside
        ``[breaks[0], breaks[-1]]``, the derivatives of the given orders
        (0 positions, 1 velocities, 2 accelerations), each of shape (m, d).
    nominal_breaks : ndarray, shape (b,)
        Nominal times between which the motion is smooth (spline knots,
        solver stages); peaks are searched segment by segment.
    nominal_knots : ndarray, shape (k,)
        Nominal times at which the motion passes the (distinct) input samples.
    smooth_breaks : bool
        Whether velocity and acceleration are continuous across the breaks
        (then each segment's left limit at its end need not be probed).
    coarse_peaks : callable or None
        ``coarse_peaks()`` returns per-segment peaks ``(vpeaks, apeaks)``,
        each (b - 1, d), at probe points of the producer's choice, faster
        than the generic coarse search; ``None`` for the generic one.
    stretch : float
        Uniform time stretch applied so far; it keeps ``breaks[0]`` fixed.
    path_state : callable or None
        ``path_state(times)``: for nominal times, the path parameter the
        motion is at and its first two time derivatives, each (m,) (toppra's
        motions; None for others).
    """

    evaluate: Evaluator
    nominal_breaks: np.ndarray
    nominal_knots: np.ndarray
    smooth_breaks: bool = False
    coarse_peaks: Callable[[], tuple[np.ndarray, np.ndarray]] | None = None
    stretch: float = 1.0
    path_state: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None
    #: Nominal segment peaks once measured; shared by stretched copies.
    memo: dict = dataclasses.field(default_factory=dict, repr=False)

    @property
    def start(self) -> float:
        """Time of the first sample."""
        return float(self.nominal_breaks[0])

    @property
    def nominal_duration(self) -> float:
        """Duration before stretching."""
        return float(self.nominal_breaks[-1] - self.nominal_breaks[0])

    @property
    def duration(self) -> float:
        """Duration after stretching."""
        return self.nominal_duration * self.stretch

    @property
    def knot_times(self) -> np.ndarray:
        """Times at which the motion passes the samples, shape (k,)."""
        times = self.start + (self.nominal_knots - self.start) * self.stretch
        times[-1] = self.start + self.duration  # exact end, whatever the rounding
        return times

    def at(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Positions, velocities and accelerations at ``times``, each (m, d)."""
        nominal = self.start + (np.asarray(times, dtype=float) - self.start) / self.stretch
        nominal = np.clip(nominal, self.start, self.nominal_breaks[-1])
        positions, velocities, accelerations = self.evaluate(nominal, (0, 1, 2))
        return positions, velocities / self.stretch, accelerations / self.stretch / self.stretch

    def segment_peaks(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-segment, per-axis ``max |v|`` and ``max |a|`` (nominal), each (b - 1, d)."""
        if "segment_peaks" not in self.memo:
            coarse = None if self.coarse_peaks is None else self.coarse_peaks()
            self.memo["segment_peaks"] = segment_peaks(
                self.evaluate, self.nominal_breaks, not self.smooth_breaks, coarse
            )
        return self.memo["segment_peaks"]

    def peaks(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-axis ``max |v|`` and ``max |a|``, each (d,)."""
        vpeaks, apeaks = self.segment_peaks()
        return vpeaks.max(axis=0) / self.stretch, apeaks.max(axis=0) / self.stretch / self.stretch

    def stretched(self, factor: float) -> Motion:
        """The same path, with time stretched by ``factor`` (> 1 is slower)."""
        return dataclasses.replace(self, stretch=self.stretch * factor)


#: Coarse probes per segment (at least, counting the left limit), and over the
#: whole motion (at least).
COARSE_PER_SEGMENT = 3
COARSE_TOTAL = 4000
#: Just below 1: the left limit at a segment's end (toppra's acceleration jumps there).
LEFT_LIMIT = 1 - 1e-9
#: Where they are then looked for in the segments that may hold the peak.
FINE_FRACTIONS = np.linspace(0.0, LEFT_LIMIT, 17)
#: A segment may hold the peak when its coarse peak is this close to the largest.
CANDIDATE_FRACTION = 0.95
#: At most this many segments per axis and per quantity are searched finely.
MAX_CANDIDATES = 32


def segment_peaks(
    evaluate: Evaluator,
    breaks: np.ndarray,
    left_limits: bool = True,
    coarse: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Per-segment peaks of ``|v|`` and ``|a|``: a coarse search, then a fine one.

    Velocity and acceleration are smooth inside a segment, so a peak between
    coarse probes is close to them in value: for each axis and quantity, the
    segments (at most ``MAX_CANDIDATES``) whose coarse peak is within
    ``CANDIDATE_FRACTION`` of the largest are searched again with
    ``FINE_FRACTIONS``.

    Parameters
    ----------
    evaluate : callable
        As :attr:`Motion.evaluate`.
    breaks : ndarray, shape (b,)
    left_limits : bool
        Probe each segment just before its end too (where the derivatives
        may jump); otherwise the start of the next segment stands for it.
    coarse : (ndarray, ndarray), optional
        Coarse per-segment peaks, each (b - 1, d), measured by the caller.

    Returns
    -------
    vpeaks, apeaks : ndarray, shape (b - 1, d)
    """
    starts, widths = breaks[:-1], np.diff(breaks)
    if coarse is None:
        vpeaks, apeaks = _coarse_peaks(evaluate, breaks, left_limits)
    else:
        vpeaks, apeaks = (np.array(peaks, dtype=float) for peaks in coarse)
    candidates = unique_sorted(np.concatenate([_candidates(vpeaks), _candidates(apeaks)]))
    vfine, afine = _probe(evaluate, starts[candidates], widths[candidates], FINE_FRACTIONS)
    vpeaks[candidates] = np.maximum(vpeaks[candidates], vfine)
    apeaks[candidates] = np.maximum(apeaks[candidates], afine)
    return vpeaks, apeaks


def _coarse_peaks(
    evaluate: Evaluator, breaks: np.ndarray, left_limits: bool
) -> tuple[np.ndarray, np.ndarray]:
    """Per-segment peaks over evenly spaced probes, each (b - 1, d)."""
    starts, widths = breaks[:-1], np.diff(breaks)
    per_segment = max(COARSE_PER_SEGMENT, -(-COARSE_TOTAL // len(starts)))
    if left_limits:
        fractions = np.r_[np.arange(per_segment - 1) / (per_segment - 1), LEFT_LIMIT]
    else:
        fractions = np.arange(per_segment) / per_segment
    vpeaks, apeaks = _probe(evaluate, starts, widths, fractions)
    if not left_limits:  # the very end has no next segment
        vend, aend = (np.abs(x) for x in evaluate(breaks[-1:], (1, 2)))
        vpeaks[-1], apeaks[-1] = np.maximum(vpeaks[-1], vend[0]), np.maximum(apeaks[-1], aend[0])
    return vpeaks, apeaks


def _candidates(peaks: np.ndarray) -> np.ndarray:
    """Segments whose coarse peak, shape (s, d), is near the largest on some axis."""
    count = min(MAX_CANDIDATES, len(peaks))
    top = np.argpartition(peaks, len(peaks) - count, axis=0)[-count:]  # (count, d)
    near = np.take_along_axis(peaks, top, axis=0) >= CANDIDATE_FRACTION * peaks.max(axis=0)
    return unique_sorted(top[near])


def _probe(evaluate, starts, widths, fractions) -> tuple[np.ndarray, np.ndarray]:
    """Per-segment ``max |v|`` and ``max |a|`` over the given fractions, each (s, d)."""
    times = (starts[:, None] + widths[:, None] * fractions).ravel()
    velocities, accelerations = evaluate(times, (1, 2))
    shape = (len(starts), len(fractions), -1)
    return (
        np.abs(velocities).reshape(shape).max(axis=1),
        np.abs(accelerations).reshape(shape).max(axis=1),
    )


def fit_to_limits(motion: Motion, vmax: np.ndarray | None, amax: np.ndarray | None) -> Motion:
    """Stretch (or compress) ``motion`` to the shortest duration within the limits."""
    return motion.stretched(stretch_factor(*motion.peaks(), vmax, amax))


def repair(
    motion: Motion,
    vmax: np.ndarray | None,
    amax: np.ndarray | None,
    label: str,
    peaks: tuple[np.ndarray, np.ndarray] | None = None,
) -> Motion:
    """Stretch ``motion`` when it exceeds a limit by more than 1%, with a warning.

    Parameters
    ----------
    motion : Motion
    vmax, amax : ndarray, shape (d,) or None
    label : str
        What produced the motion, for the warning.
    peaks : (ndarray, ndarray), optional
        Measured ``(vpeak, apeak)``, shape (d,) each (e.g. on the sampled
        output); searched on the motion segment by segment when omitted.

    Returns
    -------
    Motion
        ``motion`` itself when within the limits, else its stretched copy.
    """
    if vmax is None and amax is None:
        return motion
    vpeak, apeak = motion.peaks() if peaks is None else peaks
    excess, where = worst_excess(vpeak, apeak, vmax, amax)
    if excess <= TOLERANCE:
        return motion
    factor = stretch_factor(vpeak, apeak, vmax, amax)
    repaired = motion.stretched(factor)
    warnings.warn(
        f"the {label} trajectory exceeded {where}; stretched its time uniformly by "
        f"{100 * (factor - 1):.1f}% (duration {motion.duration:.6g} s -> "
        f"{repaired.duration:.6g} s) to respect the limits",
        LimitRepairWarning,
        stacklevel=4,
    )
    return repaired


# --- path preprocessing ---------------------------------------------------------------------


def distinct_samples(points: np.ndarray) -> np.ndarray:
    """Indices of the samples left after merging consecutive duplicates.

    A sample is dropped when it is closer to its predecessor than
    ``DUPLICATE_FRACTION`` times the path's extent (bounding-box diagonal);
    the last sample is always kept (in place of a duplicate just before
    it), so the path keeps both ends.

    Parameters
    ----------
    points : ndarray, shape (n, d)

    Returns
    -------
    ndarray of int, shape (k,)
        Increasing indices, starting at 0 and ending at ``n - 1``.

    Raises
    ------
    InputError
        When all samples are equal (a path of one distinct point).
    """
    extent = float(np.linalg.norm(np.ptp(points, axis=0)))
    steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
    keep = np.flatnonzero(np.r_[True, steps > DUPLICATE_FRACTION * extent])
    if extent == 0 or keep.size < 2:
        raise InputError("the path has only one distinct point: there is nothing to retime")
    keep[-1] = len(points) - 1
    return keep


def arc_lengths(points: np.ndarray) -> np.ndarray:
    """Cumulative arc length along the samples.

    Parameters
    ----------
    points : ndarray, shape (n, d)

    Returns
    -------
    ndarray, shape (n,)
        Starts at 0.
    """
    return np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))]
