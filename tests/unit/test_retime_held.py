"""Retiming after an executed prefix: held times kept, a seamless splice, limits after."""

from __future__ import annotations

import numpy as np
import pytest

import laptraj
from laptraj.errors import InputError
from laptraj.retime.boundary import recorded_states
from laptraj.retime.held import held_motion
from laptraj.retime.quintic import quintic_spline
from tests.lasa import lasa_demo


def _case(hold=400):
    points, times = lasa_demo("JShape", 0)
    points = points / 100.0  # metres
    editor = laptraj.Editor(points, [600, -1], stages=("laplace",), hold_until=hold)
    edited = editor.solve([points[600] + [0.0, -0.04], points[-1] + [0.0, 0.05]])
    return points, times, edited


@pytest.mark.parametrize("boundary", ["rest", "recorded"])
def test_splice_is_continuous_in_position_velocity_acceleration(boundary):
    points, times, edited = _case()
    motion = held_motion(edited, times, 400, points, boundary)
    tk = times[400]
    left = motion.evaluate(np.array([tk]), (0, 1, 2))
    right = motion.evaluate(np.array([np.nextafter(tk, np.inf)]), (0, 1, 2))
    executed = quintic_spline(times, points, *recorded_states(times, points))
    for order, (a, b) in enumerate(zip(left, right, strict=True)):
        scale = np.abs(executed(times, order)).max()
        assert np.abs(a - b).max() <= 1e-9 * scale, order
    # Before t_k the motion is the executed one.
    before = times[:401]
    np.testing.assert_allclose(motion.evaluate(before, (0,))[0], executed(before), atol=1e-15)


def test_held_times_and_samples_are_kept_exactly():
    points, times, edited = _case()
    timed = laptraj.retime(edited, times, at_knots=True, hold_until=400, recorded=points)
    np.testing.assert_array_equal(timed.t[:401], times[:401])
    np.testing.assert_array_equal(timed.positions[:403], points[:403])  # and the junction
    np.testing.assert_allclose(timed.positions[401:], edited[401:], atol=1e-12)
    # Finite differences of the sampled output agree with its velocities across t_k.
    dense = laptraj.retime(edited, times, dt=1e-4, hold_until=400, recorded=points)
    near = np.flatnonzero(np.abs(dense.t - times[400]) < 5e-3)
    fd = np.gradient(dense.positions[near], dense.t[near], axis=0)
    assert np.abs(fd[1:-1] - dense.velocities[near][1:-1]).max() < 1e-5


def test_quintic_with_a_hold_takes_no_limits():
    points, times, edited = _case()
    with pytest.raises(InputError, match="limits need the toppra method"):
        laptraj.retime(edited, times, hold_until=400, recorded=points, vmax=1.0)


def test_toppra_rest_starts_at_the_robots_speed_within_the_limits():
    points, times, edited = _case()
    vmax, amax = np.array([0.5, 0.5]), np.array([2.0, 2.0])
    timed = laptraj.retime(edited, times, method="toppra", vmax=vmax, amax=amax,
                           hold_until=400, recorded=points, dt=0.001)
    k = np.searchsorted(timed.t, times[400], side="right")
    executed = quintic_spline(times, points, *recorded_states(times, points))
    np.testing.assert_array_equal(timed.t[:k], times[0] + 0.001 * np.arange(k))
    np.testing.assert_allclose(timed.positions[:k], executed(timed.t[:k]), atol=1e-15)
    # The speed goes on from the executed one: the jump across t_k is what 1 ms of
    # the limit acceleration allows, not a stop or a kick.
    jump = np.linalg.norm(timed.velocities[k] - timed.velocities[k - 1])
    assert jump <= np.linalg.norm(amax) * 1e-3 * 1.01
    after = timed.t > times[400]
    assert np.all(np.abs(timed.velocities[after]) <= vmax * 1.01)
    assert np.all(np.abs(timed.accelerations[after]) <= amax * 1.01)
    np.testing.assert_allclose(timed.positions[-1], edited[-1], atol=1e-9)


@pytest.mark.parametrize("kwargs, match", [
    ({"method": "toppra", "vmax": 1}, "needs both"),
    ({"duration": 3.0}, "leave out `duration`"),
    ({"hold_until": 999}, "leaves nothing to time"),
])
def test_held_retime_errors(kwargs, match):
    points, times, edited = _case()
    args = {"hold_until": 400, "recorded": points, **kwargs}
    with pytest.raises(InputError, match=match):
        laptraj.retime(edited, times, **args)


def test_start_state_above_the_limit_is_an_error():
    points, times, edited = _case()
    with pytest.raises(InputError, match="velocity at the last executed sample"):
        laptraj.retime(edited, times, method="toppra", hold_until=400, recorded=points,
                       vmax=1e-6, amax=1.0)


@pytest.mark.parametrize("hold", [True, 2.5, "5"])
def test_hold_must_be_an_index(hold):
    points, times, edited = _case()
    with pytest.raises(InputError, match="must be a sample index"):
        laptraj.retime(edited, times, hold_until=hold, recorded=points)
