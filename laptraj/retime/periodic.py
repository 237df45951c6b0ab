"""Periodic quintic timing of a closed path (``closed: true``): one lap of a loop.

A loop's motion does not start or end at rest: it leaves sample 0 with the
velocity and acceleration it arrives there with after the last sample. The
samples, with the first one again at the end, are interpolated by the
*periodic* quintic spline (:func:`scipy.interpolate.make_interp_spline`,
``k=5, bc_type="periodic"``): one polynomial of degree 5 per pair of
neighbours, the closing pair ``p_{n-1} -> p_0`` included, and continuous up
to the fourth derivative everywhere, across the wrap too. So the output
ends where it starts, at the same velocity and acceleration, and repeating
it gives an endless smooth motion.

Knot times: without a time column, the arc length around the loop (the
closing segment included) at constant parameter speed over the duration
(nominally 1, scaled to the limits by the caller); with one, its times, and
the closing segment takes the recording's mean speed (its path length over
its duration). A loop whose last sample repeats the first is closed there.
"""

from __future__ import annotations

import numpy as np

from laptraj.retime.limits import Motion, arc_lengths, distinct_samples


def periodic_knots(points: np.ndarray, times: np.ndarray | None,
                   duration: float | None) -> tuple[np.ndarray, np.ndarray]:
    """Knot times and the samples at them, the last sample the first one again.

    Parameters
    ----------
    points : ndarray, shape (n, d)
        The loop's samples, each once (or the first repeated at the end).
    times : ndarray, shape (n,) or None
        Strictly increasing time column.
    duration : float or None
        One lap's duration; ``None`` keeps the time column's (plus the
        closing interval) or gives a nominal 1 without one.

    Returns
    -------
    knots : ndarray, shape (k,)
        Strictly increasing, from ``times[0]`` (or 0).
    samples : ndarray, shape (k, d)
        ``samples[-1] == samples[0]``.
    """
    repeated = bool(np.all(points[-1] == points[0]))
    loop = points if repeated else np.vstack((points, points[:1]))
    if times is None:
        kept = distinct_samples(loop)
        lengths = arc_lengths(loop[kept])
        total = 1.0 if duration is None else duration
        knots = total * (lengths / lengths[-1])
        knots[-1] = total
        return knots, loop[kept]
    knots = np.array(times, dtype=float)
    if not repeated:
        lengths = arc_lengths(loop)
        span = knots[-1] - knots[0]
        closing = (lengths[-1] - lengths[-2]) * span / lengths[-2]
        knots = np.append(knots, knots[-1] + closing)
    if duration is not None:
        start = knots[0]
        knots = start + (knots - start) * (duration / (knots[-1] - start))
        knots[-1] = start + duration
    return knots, loop


def periodic_motion(points: np.ndarray, times: np.ndarray | None,
                    duration: float | None) -> Motion:
    """One lap of the loop through ``points``, periodic to the fourth derivative.

    ``points`` and ``times`` are validated (finite; at least 3 samples, two
    distinct; strictly increasing times). The motion starts at ``times[0]``
    (or 0) and ends at the first sample again.
    """
    from scipy.interpolate import make_interp_spline

    knots, samples = periodic_knots(points, times, duration)
    spline = make_interp_spline(knots, samples, k=5, bc_type="periodic")

    def evaluate(at: np.ndarray, orders: tuple[int, ...]) -> tuple[np.ndarray, ...]:
        return tuple(spline(at, order) for order in orders)

    return Motion(evaluate=evaluate, nominal_breaks=knots, nominal_knots=knots, smooth_breaks=True)
