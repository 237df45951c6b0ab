"""How a timed trajectory starts and ends: at rest, or as the recording does.

``rest`` (the default)
    Zero velocity and acceleration at both ends. A recording that starts or
    ends while moving (every LASA demo ends at about a third of its median
    speed) cannot stop within one sample interval without an acceleration
    spike there: measured on LASA demos with their time columns, a quintic
    forced to rest at the recorded knot times peaks at 30-150 m/s^2 in the
    last interval against a median of under 1, and fitting that to limits
    stretches the whole motion 4-10x. So the recorded timing gets a ramp at
    each moving end: a time warp ``tau(t)`` whose rate rises from 0 to 1
    along the minimum-jerk blend ``10 x^3 - 15 x^4 + 6 x^5`` over a ramp of
    ``T`` seconds, adding ``T / 2`` to the duration at that end. It adds at
    most ``1.875 |v| / T`` to the acceleration, ``|v|`` the recording's
    speed there; ``T`` makes that half the recording's own peak
    acceleration, so the ramp never decides the limits' fit.
    Without a time column the arc-length (minimum-jerk) time law already
    starts and ends at rest, gently.
``recorded``
    The recording's own velocity and acceleration at both ends, estimated
    by the cubic through the end samples at their times: the time column's,
    or, without one, evenly spaced times (the recording's constant sampling
    rate; the duration then comes from ``duration`` or the limits).

The states are :class:`EndState` values, also the way to start from any
state (replanning from the state at a sample: see
:func:`laptraj.retime.quintic.quintic_spline`).
"""

from __future__ import annotations

import dataclasses

import numpy as np

BOUNDARIES = ("rest", "recorded")

#: The ramp at a moving end adds at most this fraction of the recording's peak acceleration.
RAMP_SHARE = 0.5
#: Peak of the minimum-jerk blend's slope, ``max d/dx (10 x^3 - 15 x^4 + 6 x^5)``.
BLEND_SLOPE = 1.875
#: Samples in the polynomial that estimates the recording's state at an end.
END_FIT_SAMPLES = 4


@dataclasses.dataclass(frozen=True, eq=False)
class EndState:
    """Velocity and acceleration at one end of a trajectory.

    Attributes
    ----------
    velocity, acceleration : ndarray, shape (d,)
    """

    velocity: np.ndarray
    acceleration: np.ndarray

    @classmethod
    def rest(cls, dof: int) -> EndState:
        """Zero velocity and acceleration."""
        return cls(np.zeros(dof), np.zeros(dof))

    def scaled(self, factor: float) -> EndState:
        """The same state with time stretched by ``factor`` (``v / r``, ``a / r**2``)."""
        return EndState(self.velocity / factor, self.acceleration / factor**2)


def recorded_states(knots: np.ndarray, points: np.ndarray) -> tuple[EndState, EndState]:
    """The recording's velocity and acceleration at its first and last sample.

    Each is the derivative at the end of the polynomial of degree
    ``END_FIT_SAMPLES - 1`` (fewer with fewer samples) through the samples
    nearest that end, at their knot times: exact for a cubic motion, and
    accurate to ``O(h**3)`` (velocity) and ``O(h**2)`` (acceleration) for a
    smooth one sampled every ``h``.

    Parameters
    ----------
    knots : ndarray, shape (n,)
        Strictly increasing sample times.
    points : ndarray, shape (n, d)

    Returns
    -------
    start, end : EndState
    """
    count = min(END_FIT_SAMPLES, len(knots))
    return (
        _end_state(knots[:count], points[:count], 0),
        _end_state(knots[-count:], points[-count:], -1),
    )


def _end_state(knots: np.ndarray, points: np.ndarray, end: int) -> EndState:
    """Derivatives at ``knots[end]`` of the interpolating polynomial (Newton form)."""
    offsets = knots - knots[end]
    scale = float(np.abs(offsets).max())
    x = offsets / scale  # in [-1, 1]: a well-conditioned Vandermonde system
    vandermonde = np.vander(x, len(x), increasing=True)
    coeffs = np.linalg.solve(vandermonde, points)  # (m, d): p(x) = sum c_k x^k
    velocity = coeffs[1] / scale
    acceleration = (2.0 * coeffs[2] / scale**2) if len(x) > 2 else np.zeros(points.shape[1])
    return EndState(velocity, acceleration)


def ramped_knots(knots: np.ndarray, points: np.ndarray, ramp_start: bool = True) -> np.ndarray:
    """Knot times with a minimum-jerk ramp from and to rest at each moving end.

    Parameters
    ----------
    knots : ndarray, shape (n,)
        The recording's strictly increasing sample times.
    points : ndarray, shape (n, d)
    ramp_start : bool
        Ramp the start too (default); ``False`` keeps the start as recorded
        (a motion that continues from a moving state, after a hold).

    Returns
    -------
    ndarray, shape (n,)
        New knot times from ``knots[0]``: the recorded timing in the middle,
        each end slowed to rest over a ramp (see the module docstring).
    """
    start, end = recorded_states(knots, points)
    peak = _peak_acceleration(knots, points)
    span = float(knots[-1] - knots[0])
    ramps = np.array([_ramp_time(state.velocity, peak, span) for state in (start, end)])
    if not ramp_start:
        ramps[0] = 0.0
    if ramps.sum() > 2.0 * span:  # the ramps would overlap: share the recording
        ramps *= 2.0 * span / ramps.sum()
    recorded = knots - knots[0]
    new = recorded + 0.5 * ramps[0]
    first, last = ramps
    if first > 0:
        inside = recorded < 0.5 * first
        new[inside] = first * _blend_integral_inverse(recorded[inside] / first)
    if last > 0:
        from_end = span - recorded
        inside = from_end < 0.5 * last
        total = span + 0.5 * (first + last)
        new[inside] = total - last * _blend_integral_inverse(from_end[inside] / last)
    new[0], new[-1] = 0.0, span + 0.5 * (first + last)
    return knots[0] + new


def _ramp_time(velocity: np.ndarray, peak: float, span: float) -> float:
    """Ramp duration for an end moving at ``velocity``; 0 at rest."""
    speed = float(np.linalg.norm(velocity))
    if speed == 0.0:
        return 0.0
    if peak <= 0.0:
        return 2.0 * span
    return min(BLEND_SLOPE * speed / (RAMP_SHARE * peak), 2.0 * span)


def _peak_acceleration(knots: np.ndarray, points: np.ndarray) -> float:
    """Largest acceleration norm of the recording, by second divided differences."""
    if len(knots) < 3:
        return 0.0
    slopes = np.diff(points, axis=0) / np.diff(knots)[:, None]
    second = 2.0 * np.diff(slopes, axis=0) / (knots[2:] - knots[:-2])[:, None]
    return float(np.linalg.norm(second, axis=1).max())


def _blend_integral(x: np.ndarray) -> np.ndarray:
    """``W(x) = int_0^x (10 y^3 - 15 y^4 + 6 y^5) dy = 2.5 x^4 - 3 x^5 + x^6``."""
    return x**4 * (2.5 - 3.0 * x + x**2)


def _blend_integral_inverse(w: np.ndarray) -> np.ndarray:
    """``x`` in ``[0, 1]`` with ``W(x) = w`` for ``w`` in ``[0, 1/2]`` (bisection, 1e-16)."""
    low, high = np.zeros_like(w), np.ones_like(w)
    for _ in range(60):
        mid = 0.5 * (low + high)
        below = _blend_integral(mid) < w
        low, high = np.where(below, mid, low), np.where(below, high, mid)
    return 0.5 * (low + high)
