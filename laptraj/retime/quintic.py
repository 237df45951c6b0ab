"""Quintic-spline timing: fifth-order polynomials between adjacent samples.

The seed paper interpolates the edited samples with fifth-order polynomials
(section V). Here the polynomials form the interpolating *quintic spline*
through the samples at their knot times, with zero velocity and zero
acceleration at both ends: one polynomial of degree 5 per pair of adjacent
samples, continuous up to the fourth derivative at every interior sample
(so C2, as required, and more). Among all C2 interpolants with these end
conditions it minimizes the integrated squared jerk, the minimum-jerk
interpolant. It is found by one banded solve of size ``n + 4`` with all
``d`` coordinates at once (:func:`scipy.interpolate.make_interp_spline`).

Knot times come from the input's time column when there is one (optionally
rescaled to a duration). Otherwise they follow the arc length along the
samples with the minimum-jerk time law ``s / L = 10 tau^3 - 15 tau^4 +
6 tau^5`` (``tau = t / T``), which starts and ends at rest. Constant speed
along the arc length cannot: the motion would have to stop within the first
and last sample interval, with accelerations of the order of
``speed / interval`` (measured on LASA demos: peaks 1e3 to 1e4 times the
median acceleration, against 10 to 200 times with the time law).
"""

from __future__ import annotations

import numpy as np

from laptraj.retime.limits import Motion, arc_lengths, distinct_samples


def minimum_jerk_inverse(fractions: np.ndarray) -> np.ndarray:
    """Invert the minimum-jerk time law ``u = 10 tau^3 - 15 tau^4 + 6 tau^5``.

    Parameters
    ----------
    fractions : ndarray, shape (k,)
        Values ``u`` in ``[0, 1]`` (fractions of the path length).

    Returns
    -------
    ndarray, shape (k,)
        ``tau`` in ``[0, 1]`` with ``u(tau) = fractions``, to about 1e-15.
    """
    # The law is odd about (1/2, 1/2): solve on the lower half only, where
    # u = tau^3 g(tau) with 4 <= g <= 10, so tau = (u / g(tau))^(1/3) is a
    # good start for Newton's method (which stalls near tau = 0 otherwise).
    fractions = np.asarray(fractions, dtype=float)
    upper = fractions > 0.5
    lower = np.where(upper, 1.0 - fractions, fractions)
    taus = np.cbrt(lower / 10.0)
    for _ in range(3):
        taus = np.cbrt(lower / (10.0 - 15.0 * taus + 6.0 * taus**2))
    for _ in range(3):
        law = taus**3 * (10.0 - 15.0 * taus + 6.0 * taus**2)
        slope = 30.0 * taus**2 * (1.0 - taus) ** 2
        taus = np.where(slope > 0, taus - (law - lower) / np.where(slope > 0, slope, 1.0), taus)
    return np.where(upper, 1.0 - taus, taus)


def knot_times(
    points: np.ndarray, times: np.ndarray | None, duration: float | None
) -> tuple[np.ndarray, np.ndarray]:
    """Knot times of the samples, and which samples become knots.

    Parameters
    ----------
    points : ndarray, shape (n, d)
    times : ndarray, shape (n,) or None
        The input's strictly increasing time column.
    duration : float or None
        Total duration; ``None`` keeps the time column as it is, or, without
        one, gives a nominal duration of 1.

    Returns
    -------
    knots : ndarray, shape (k,)
        Strictly increasing knot times.
    kept : ndarray of int, shape (k,)
        Indices of the samples at the knots: all samples with a time column,
        consecutive duplicates merged without one.
    """
    if times is not None:
        kept = np.arange(len(times))
        if duration is None:
            return np.array(times, dtype=float), kept
        knots = times[0] + (times - times[0]) * (duration / (times[-1] - times[0]))
        knots[-1] = times[0] + duration
        return knots, kept
    kept = distinct_samples(points)
    lengths = arc_lengths(points[kept])
    total = 1.0 if duration is None else duration
    return total * minimum_jerk_inverse(lengths / lengths[-1]), kept


def quintic_spline(knots: np.ndarray, points: np.ndarray):
    """The quintic spline through ``points`` at ``knots``, at rest at both ends.

    Parameters
    ----------
    knots : ndarray, shape (k,)
        Strictly increasing knot times, ``k >= 2``.
    points : ndarray, shape (k, d)

    Returns
    -------
    scipy.interpolate.BSpline
        Degree 5, with breakpoints at the knots; ``spline(t, nu)`` gives the
        ``nu``-th derivative, shape (m, d).
    """
    # scipy.interpolate costs ~0.3 s to import: only commands that retime pay it.
    from scipy.interpolate import make_interp_spline

    rest = np.zeros(points.shape[1])
    ends = [(1, rest), (2, rest)]
    return make_interp_spline(knots, points, k=5, bc_type=(ends, ends))


def quintic_motion(points: np.ndarray, times: np.ndarray | None, duration: float | None) -> Motion:
    """The quintic-spline motion through the samples.

    Parameters
    ----------
    points : ndarray, shape (n, d)
        Validated samples (finite, at least two distinct).
    times : ndarray, shape (n,) or None
        Validated, strictly increasing time column.
    duration : float or None
        Total duration. Without a time column, ``None`` gives a nominal
        duration of 1 (to be scaled to the limits by the caller).

    Returns
    -------
    Motion
        Starting at ``times[0]`` with a time column, else at 0.
    """
    knots, kept = knot_times(points, times, duration)
    spline = quintic_spline(knots, points[kept])

    def evaluate(at: np.ndarray, orders: tuple[int, ...]) -> tuple[np.ndarray, ...]:
        return tuple(spline(at, order) for order in orders)

    return Motion(evaluate=evaluate, nominal_breaks=knots, nominal_knots=knots, smooth_breaks=True)
