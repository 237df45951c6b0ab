"""Timing a trajectory whose prefix has been executed (a hold, replanning).

Samples ``0..k`` were executed at the times of the time column; the robot is
at sample ``k`` at time ``t_k``, moving. The executed motion is the quintic
spline through the recording at its times, with the recording's own end
states (:func:`laptraj.retime.boundary.recorded_states`): its velocity and
acceleration at ``t_k`` are the state the rest starts from. The rest is the
quintic spline through the edited samples ``k..n-1`` at the recorded times
``t_k..t_{n-1}``, starting from that state, and ending at rest (``rest``,
the end ramped as :func:`~laptraj.retime.boundary.ramped_knots` ramps it) or
with the recording's end state (``recorded``). The two splice at ``t_k``
with continuous position, velocity and acceleration.

Limits need toppra (:func:`held_toppra_motion`): the rest is then
time-optimal from the robot's speed at ``t_k``; a start speed that itself
exceeds a limit is an error. (A quintic rest slowed to limits by stretching
its knots while it starts at the robot's unscaled velocity would brake in
its first interval: a jolt at the junction. The quintic takes no limits with
a hold.)
"""

from __future__ import annotations

import numpy as np

from laptraj.errors import InputError, excerpt
from laptraj.retime import limits
from laptraj.retime.boundary import EndState, ramped_knots, recorded_states
from laptraj.retime.limits import Motion
from laptraj.retime.quintic import quintic_spline


def held_motion(points: np.ndarray, times: np.ndarray, hold: int, recorded: np.ndarray,
                boundary: str, vmax=None, amax=None) -> Motion:
    """The spliced motion: the executed spline up to ``t_k``, the new rest after it.

    Parameters
    ----------
    points : ndarray, shape (n, d)
        The edited samples (``points[:k+1]`` are the executed ones).
    times : ndarray, shape (n,)
        The time column: the executed samples' times, and the rest's nominal ones.
    hold : int
        ``k``, the last executed sample, ``0 <= k <= n - 2``.
    recorded : ndarray, shape (n, d)
        The recording whose timing was executed.
    boundary : {"rest", "recorded"}
    vmax, amax : ndarray or None
        Unused (the quintic takes no limits with a hold; see the module docstring).
    """
    executed, tk, recorded_end = _executed(points, times, hold, recorded)
    start = EndState(executed(tk, 1), executed(tk, 2))
    rest_points = points[hold:]
    rest_times = _rest_knots(times[hold:], rest_points, boundary)
    rest = quintic_spline(rest_times, rest_points, start,
                          recorded_end if boundary == "recorded" else None)
    evaluate = _spliced(executed, tk, lambda at, orders: [rest(at, o) for o in orders])
    breaks = np.concatenate([times[:hold + 1], rest_times[1:]])
    return Motion(evaluate=evaluate, nominal_breaks=breaks, nominal_knots=breaks.copy(),
                  smooth_breaks=True)


def held_toppra_motion(points: np.ndarray, times: np.ndarray, hold: int,
                       recorded: np.ndarray, boundary: str, vmax, amax) -> Motion:
    """The executed spline up to ``t_k``, then the time-optimal rest from the robot's speed.

    toppra's path starts at sample ``k`` at the speed ``|v_k|`` of the
    executed motion there (its ``sd_start``) and ends at rest, or at the
    recording's end speed for ``recorded``. Velocity is continuous at the
    splice up to the difference of the two splines' tangents at ``k``;
    acceleration, as everywhere in a time-optimal motion, may jump (within
    the limits).
    """
    from laptraj.retime.toppra_ import toppra_motion

    executed, tk, recorded_end = _executed(points, times, hold, recorded)
    velocity = executed(tk, 1)
    _check_start(EndState(velocity, np.zeros_like(velocity)), vmax, None)
    end_speed = float(np.linalg.norm(recorded_end.velocity)) if boundary == "recorded" else 0.0
    rest = toppra_motion(points[hold:], vmax, amax, start_speed=float(np.linalg.norm(velocity)),
                         end_speed=end_speed)

    def after(at: np.ndarray, orders: tuple[int, ...]) -> list[np.ndarray]:
        values = rest.at(at - tk)  # positions, velocities, accelerations in real time
        return [values[o] for o in orders]

    evaluate = _spliced(executed, tk, after)
    knots = np.concatenate([times[:hold + 1], tk + rest.knot_times[1:]])
    return Motion(evaluate=evaluate, nominal_breaks=knots, nominal_knots=knots.copy(),
                  smooth_breaks=False)


def _executed(points: np.ndarray, times, hold: int, recorded: np.ndarray):
    """The executed motion (the recording's quintic at its times, with its own end
    states), the time ``t_k`` of the last executed sample, and the recording's end state."""
    n = len(points)
    if times is None:
        raise InputError("retiming with a hold needs the time column of the executed motion")
    if hold < 0:
        raise InputError(f"a hold until sample {excerpt(hold)} is out of range for {n} samples "
                         f"(valid: 0..{n - 2}, leaving a sample to time)")
    if hold > n - 2:
        raise InputError(f"a hold until sample {excerpt(hold)} leaves nothing to time "
                         f"({n} samples)")
    states = recorded_states(times, recorded)
    return quintic_spline(times, recorded, *states), float(times[hold]), states[1]


def _spliced(executed, tk: float, rest):
    """``evaluate(at, orders)``: the executed motion up to ``tk``, ``rest(at, orders)``
    (times at or after ``tk``) after it."""

    def evaluate(at: np.ndarray, orders: tuple[int, ...]) -> tuple[np.ndarray, ...]:
        at = np.asarray(at, dtype=float)
        before = at <= tk
        out = [np.array(v) for v in rest(np.maximum(at, tk), orders)]
        if before.any():
            for values, order in zip(out, orders, strict=True):
                values[before] = executed(at[before], order)
        return tuple(out)

    return evaluate


def _rest_knots(knots: np.ndarray, points: np.ndarray, boundary: str) -> np.ndarray:
    """The rest's knot times: recorded, with the end ramped to rest for ``rest``."""
    if boundary != "rest":
        return np.array(knots, dtype=float)
    ramped = ramped_knots(knots, points, ramp_start=False)
    return ramped


def _check_start(start: EndState, vmax, amax) -> None:
    for name, value, limit in (("velocity", start.velocity, vmax),
                               ("acceleration", start.acceleration, amax)):
        if limit is None:
            continue
        over = np.abs(value) / limit
        if over.max() > 1 + limits.TOLERANCE:
            axis = int(np.argmax(over))
            option = "vmax" if name == "velocity" else "amax"
            raise InputError(f"the robot's {name} at the last executed sample "
                             f"({abs(value[axis]):.6g} on axis {axis}) is above `{option}` "
                             f"({limit[axis]:g}): the rest cannot start from it")


