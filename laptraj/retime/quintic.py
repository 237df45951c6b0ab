"""Quintic-spline timing: fifth-order polynomials between adjacent samples.

The seed paper interpolates the edited samples with fifth-order polynomials
(section V). Here the polynomials form the interpolating *quintic spline*
through the samples at their knot times, with a given velocity and
acceleration at both ends (zero by default; see
:mod:`laptraj.retime.boundary`): one polynomial of degree 5 per pair of
adjacent samples, continuous up to the fourth derivative at every interior
sample (so C2, as required, and more). Among all C2 interpolants with these
end conditions it minimizes the integrated squared jerk, the minimum-jerk
interpolant. It is found by one banded solve of size ``n + 4`` with all
``d`` coordinates at once (:func:`scipy.interpolate.make_interp_spline`).

Knot times come from the input's time column when there is one (optionally
rescaled to a duration; at rest, with a ramp at each moving end).
Otherwise they follow the arc length along the samples with the
minimum-jerk time law ``s / L = 10 tau^3 - 15 tau^4 + 6 tau^5``
(``tau = t / T``), which starts and ends at rest. Constant speed along the
arc length cannot: the motion would have to stop within the first and last
sample interval, with accelerations of the order of ``speed / interval``
(measured on LASA demos: peaks 1e3 to 1e4 times the median acceleration,
against 10 to 200 times with the time law). With ``recorded`` ends and no
time column, the knots are evenly spaced (the recording's sampling rate).
"""

from __future__ import annotations

import numpy as np

from laptraj.errors import InputError
from laptraj.retime.boundary import EndState, ramped_knots, recorded_states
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
    points: np.ndarray,
    times: np.ndarray | None,
    duration: float | None,
    boundary: str = "rest",
) -> tuple[np.ndarray, np.ndarray]:
    """Knot times of the samples, and which samples become knots.

    Parameters
    ----------
    points : ndarray, shape (n, d)
    times : ndarray, shape (n,) or None
        The input's strictly increasing time column.
    duration : float or None
        Total duration; ``None`` keeps the time column's (with ``rest``, plus
        its ramps), or, without one, gives a nominal duration of 1.
    boundary : {"rest", "recorded"}
        ``rest``: the time column with a ramp at each moving end
        (:func:`~laptraj.retime.boundary.ramped_knots`), or, without one, the
        arc length under the minimum-jerk time law. ``recorded``: the time
        column, or, without one, evenly spaced times.

    Returns
    -------
    knots : ndarray, shape (k,)
        Strictly increasing knot times.
    kept : ndarray of int, shape (k,)
        Indices of the samples at the knots: all samples with a time column
        or with ``recorded``, consecutive duplicates merged otherwise.
    """
    total = 1.0 if duration is None else duration
    if times is None and boundary == "recorded":
        return np.linspace(0.0, total, len(points)), np.arange(len(points))
    if times is None:
        kept = distinct_samples(points)
        lengths = arc_lengths(points[kept])
        return total * minimum_jerk_inverse(lengths / lengths[-1]), kept
    kept = np.arange(len(times))
    knots = ramped_knots(times, points) if boundary == "rest" else np.array(times, dtype=float)
    if duration is None:
        return knots, kept
    span = knots[-1] - knots[0]
    knots = knots[0] + (knots - knots[0]) * (duration / span)
    knots[-1] = times[0] + duration
    return knots, kept


def quintic_spline(
    knots: np.ndarray,
    points: np.ndarray,
    start: EndState | None = None,
    end: EndState | None = None,
):
    """The quintic spline through ``points`` at ``knots`` with the given end states.

    Parameters
    ----------
    knots : ndarray, shape (k,)
        Strictly increasing knot times, ``k >= 2``.
    points : ndarray, shape (k, d)
    start, end : EndState, optional
        Velocity and acceleration at the first and the last knot; at rest
        (zeros) when omitted. Starting from a robot's current state is
        ``start=EndState(v, a)``.

    Returns
    -------
    scipy.interpolate.BSpline
        Degree 5, with breakpoints at the knots; ``spline(t, nu)`` gives the
        ``nu``-th derivative, shape (m, d).
    """
    # scipy.interpolate costs ~0.3 s to import: only commands that retime pay it.
    from scipy.interpolate import make_interp_spline

    dof = points.shape[1]
    conditions = []
    for state in (start, end):
        state = EndState.rest(dof) if state is None else state
        conditions.append([(1, state.velocity), (2, state.acceleration)])
    try:
        return make_interp_spline(knots, points, k=5, bc_type=tuple(conditions))
    except np.linalg.LinAlgError:  # knots too uneven for the end conditions' scale
        steps = np.diff(knots)
        raise InputError(
            f"the quintic spline through the samples cannot be fitted (its collocation "
            f"system is singular): the time steps range from {float(steps.min()):.3g} s to "
            f"{float(steps.max()):.3g} s; resample the path more evenly") from None


def quintic_motion(
    points: np.ndarray,
    times: np.ndarray | None,
    duration: float | None,
    boundary: str = "rest",
) -> Motion:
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
    boundary : {"rest", "recorded"}
        At rest at both ends, or with the recording's velocity and
        acceleration there (:mod:`laptraj.retime.boundary`).

    Returns
    -------
    Motion
        Starting at ``times[0]`` with a time column, else at 0.
    """
    knots, kept = knot_times(points, times, duration, boundary)
    samples = points[kept]
    states = recorded_states(knots, samples) if boundary == "recorded" else (None, None)
    spline = quintic_spline(knots, samples, *states)

    def evaluate(at: np.ndarray, orders: tuple[int, ...]) -> tuple[np.ndarray, ...]:
        return tuple(spline(at, order) for order in orders)

    return Motion(evaluate=evaluate, nominal_breaks=knots, nominal_knots=knots, smooth_breaks=True)
