"""Tests of time parameterization: laptraj.retime and the ``retime`` stage."""

from __future__ import annotations

import logging
import math
import os
import subprocess
import sys
import warnings

os.environ.setdefault("MPLBACKEND", "Agg")  # toppra imports matplotlib

import numpy as np
import pytest
from scipy.interpolate import BSpline, PPoly

from laptraj.errors import InputError, SolverError
from laptraj.retime import TimedTrajectory, retime
from laptraj.retime.limits import (
    LimitRepairWarning,
    arc_lengths,
    fit_to_limits,
    parse_limits,
    require_within,
)
from laptraj.retime.quintic import (
    knot_times,
    minimum_jerk_inverse,
    quintic_motion,
    quintic_spline,
)
from laptraj.stages.base import EditState
from laptraj.stages.retime import STAGE
from tests.lasa import lasa_demo

TOL = 1.01  # the output may exceed a limit by at most 1%


# --- paths ------------------------------------------------------------------------------------


def figure_eight(n: int = 600) -> np.ndarray:
    """A smooth closed 2-D curve, shape (n, 2), in metres."""
    s = np.linspace(0.0, 2.0 * np.pi, n)
    return 0.4 * np.c_[np.sin(s), np.sin(s) * np.cos(s)]


def helix(n: int = 700) -> np.ndarray:
    """A 3-D helix with uneven sample spacing, shape (n, 3)."""
    s = np.linspace(0.0, 1.0, n) ** 1.5 * 4.0 * np.pi
    return np.c_[0.3 * np.cos(s), 0.2 * np.sin(s), 0.05 * s]


def lasa(shape: str) -> np.ndarray:
    """A LASA demo in metres, shape (1000, 2)."""
    return lasa_demo(shape, 0)[0] * 0.01


PATHS = {
    "figure-eight-2d": figure_eight,
    "helix-3d": helix,
    "lasa-Sshape": lambda: lasa("Sshape"),
    "lasa-heee": lambda: lasa("heee"),
    "lasa-Angle": lambda: lasa("Angle"),
}


def dense(points: np.ndarray, **kwargs) -> TimedTrajectory:
    """Retime with output every 0.5 ms, dense enough to see every peak."""
    return retime(points, dt=5e-4, **kwargs)


def peak_ratio(timed: TimedTrajectory, vmax, amax) -> tuple[float, float]:
    """Largest ``|v| / vmax`` and ``|a| / amax`` over the output and the axes."""
    vratio = np.abs(timed.velocities).max(axis=0) / np.asarray(vmax)
    aratio = np.abs(timed.accelerations).max(axis=0) / np.asarray(amax)
    return float(vratio.max()), float(aratio.max())


# --- limits -----------------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(PATHS))
@pytest.mark.parametrize("method", ["quintic", "toppra"])
@pytest.mark.parametrize("per_axis", [False, True])
def test_limits_respected_and_reached(name, method, per_axis):
    points = PATHS[name]()
    dof = points.shape[1]
    vmax = [0.5, 0.35, 0.2][:dof] if per_axis else 0.5
    amax = [2.0, 1.5, 3.0][:dof] if per_axis else 2.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LimitRepairWarning)
        timed = dense(points, method=method, vmax=vmax, amax=amax)
    vratio, aratio = peak_ratio(timed, vmax, amax)
    assert vratio <= TOL and aratio <= TOL
    # The shortest duration within the limits: one of them is reached.
    assert max(vratio, aratio) > 0.98


def test_sampled_output_respects_limits_at_default_dt():
    timed = retime(lasa("Sshape"), method="toppra", vmax=0.5, amax=2.0)
    vratio, aratio = peak_ratio(timed, 0.5, 2.0)
    assert vratio <= TOL and aratio <= TOL
    assert np.allclose(np.diff(timed.t)[:-1], 0.01)


def test_requested_duration_too_short_is_stretched_with_warning():
    points = figure_eight()
    with pytest.warns(LimitRepairWarning, match=r"exceeded `vmax` by .*stretched its time"):
        timed = dense(points, duration=0.5, vmax=0.5, amax=20.0)
    assert timed.duration > 0.5
    vratio, aratio = peak_ratio(timed, 0.5, 20.0)
    assert vratio <= TOL and aratio <= TOL


def test_requested_duration_within_limits_is_kept():
    with warnings.catch_warnings():
        warnings.simplefilter("error", LimitRepairWarning)
        timed = retime(figure_eight(), duration=20.0, vmax=0.5, amax=2.0)
    assert timed.duration == 20.0


def test_time_column_is_scaled_uniformly_to_the_limits():
    points, times = lasa_demo("JShape", 0)
    points = points * 0.01
    timed = retime(points, times, vmax=0.5, amax=2.0, at_knots=True, boundary="recorded")
    factor = timed.duration / (times[-1] - times[0])
    np.testing.assert_allclose(timed.t, times[0] + (times - times[0]) * factor, rtol=1e-12)


def test_parse_limits():
    np.testing.assert_array_equal(parse_limits(2, 3, "amax"), [2.0, 2.0, 2.0])
    np.testing.assert_array_equal(parse_limits((1, 2), 2, "vmax"), [1.0, 2.0])
    assert parse_limits(None, 2, "vmax") is None


def test_stretch_is_exact():
    motion = quintic_motion(helix(50), None, 2.0)
    slower = motion.stretched(1.5)
    times = np.linspace(0.0, 2.0, 7)
    p, v, a = motion.at(times)
    p2, v2, a2 = slower.at(1.5 * times)
    np.testing.assert_allclose(p2, p, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(v2, v / 1.5, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(a2, a / 1.5**2, rtol=1e-13, atol=1e-15)
    assert slower.duration == 3.0
    vmax, amax = np.full(3, 0.2), np.full(3, 0.5)
    fitted = fit_to_limits(motion, vmax, amax)
    vpeak, apeak = fitted.peaks()
    assert max((vpeak / vmax).max(), (apeak / amax).max()) == pytest.approx(1.0, rel=1e-12)


def test_output_still_over_the_limits_is_an_error():
    velocities = np.array([[0.5, 1.0], [0.2, 0.1]])
    accelerations = np.array([[1.0, 2.1], [0.0, 0.0]])
    with pytest.raises(SolverError, match=r"still exceeds `amax` by 5.0% on axis 1"):
        require_within(velocities, accelerations, np.full(2, 1.0), np.full(2, 2.0), "quintic")
    require_within(velocities, accelerations, np.full(2, 1.0), np.full(2, 2.1), "quintic")


# --- quintic ----------------------------------------------------------------------------------


def piecewise_polynomial(spline: BSpline) -> PPoly:
    """A multi-axis B-spline as one PPoly (scipy converts one axis at a time)."""
    axes = [
        PPoly.from_spline(BSpline(spline.t, spline.c[:, j], spline.k))
        for j in range(spline.c.shape[1])
    ]
    return PPoly(np.stack([pp.c for pp in axes], axis=2), axes[0].x)


def one_sided_derivatives(pp: PPoly, order: int) -> tuple[np.ndarray, np.ndarray]:
    """Left and right limits of the ``order``-th derivative at the interior breakpoints.

    Each polynomial piece is evaluated at its own ends, so a jump shows.

    Returns
    -------
    left, right : ndarray, shape (breakpoints - 2, d)
    """
    c = pp.c if pp.c.ndim == 3 else pp.c[:, :, None]
    widths = np.diff(pp.x)
    pieces = np.flatnonzero(widths > 0)
    degree = c.shape[0] - 1
    powers = degree - np.arange(degree + 1)  # pp.c[m] multiplies x**powers[m]
    falling = np.array([math.perm(p, order) if p >= order else 0 for p in powers], dtype=float)
    coefficients = c[:, pieces] * falling[:, None, None]
    at_start = coefficients[powers == order][0]
    h = widths[pieces][None, :, None]
    exponents = np.maximum(powers - order, 0)[:, None, None]
    at_end = (coefficients * h**exponents).sum(axis=0)
    return at_end[:-1], at_start[1:]


@pytest.mark.parametrize("name", ["helix-3d", "lasa-heee"])
def test_quintic_is_c2_at_every_knot(name):
    points = PATHS[name]()
    knots, kept = knot_times(points, None, 5.0)
    spline = quintic_spline(knots, points[kept])
    pieces = piecewise_polynomial(spline)
    assert pieces.c.shape[0] == 6  # fifth-order polynomials
    for order in range(3):
        left, right = one_sided_derivatives(pieces, order)
        scale = np.abs(spline(knots, order)).max()
        assert left.shape == (len(knots) - 2, points.shape[1])
        np.testing.assert_allclose(left, right, rtol=0, atol=1e-9 * scale)


def test_c2_check_detects_a_jump():
    # The check above must be able to fail: a cubic Hermite interpolant is only C1.
    from scipy.interpolate import CubicHermiteSpline

    t = np.linspace(0.0, 1.0, 8)
    spline = CubicHermiteSpline(t, np.sin(3 * t), np.zeros_like(t))
    left, right = one_sided_derivatives(spline, 2)
    assert np.abs(left - right).max() > 1.0


@pytest.mark.parametrize("times", [None, "column"])
def test_quintic_starts_and_ends_at_rest(times):
    points, column = lasa_demo("Angle", 0)
    timed = retime(points * 0.01, column if times else None, duration=4.0, dt=0.01)
    for row in (0, -1):
        assert np.abs(timed.velocities[row]).max() < 1e-9 * np.abs(timed.velocities).max()
        assert np.abs(timed.accelerations[row]).max() < 1e-9 * np.abs(timed.accelerations).max()
    assert timed.t[0] == (column[0] if times else 0.0)
    assert timed.duration == pytest.approx(4.0, rel=1e-14)


def test_quintic_interpolates_samples_at_time_column():
    points, times = lasa_demo("Sshape", 0)
    timed = retime(points, times, at_knots=True, boundary="recorded")
    np.testing.assert_array_equal(timed.t, times)
    np.testing.assert_allclose(timed.positions, points, rtol=0, atol=1e-9)


def test_quintic_arc_length_knots_follow_minimum_jerk_law():
    points = helix()
    timed = retime(points, duration=3.0, at_knots=True)
    np.testing.assert_allclose(timed.positions, points, rtol=0, atol=1e-12)
    lengths = arc_lengths(points)
    fractions = timed.t / 3.0
    law = fractions**3 * (10 - 15 * fractions + 6 * fractions**2)
    np.testing.assert_allclose(law, lengths / lengths[-1], rtol=0, atol=1e-12)


def test_minimum_jerk_inverse():
    taus = np.linspace(0.0, 1.0, 101)
    fractions = taus**3 * (10 - 15 * taus + 6 * taus**2)
    np.testing.assert_allclose(minimum_jerk_inverse(fractions), taus, atol=1e-12)


def test_time_column_rescaled_to_duration():
    points, times = lasa_demo("Angle", 0)
    timed = retime(points, times + 7.0, duration=2.0, at_knots=True, boundary="recorded")
    np.testing.assert_allclose(timed.t, 7.0 + (times - times[0]) * 2.0 / times[-1], rtol=1e-12)
    assert timed.t[-1] == 9.0


# --- derivative consistency -------------------------------------------------------------------


@pytest.mark.parametrize("method", ["quintic", "toppra"])
def test_derivatives_integrate_to_positions(method):
    points = PATHS["lasa-Angle"]()
    kwargs = {"duration": 3.0} if method == "quintic" else {"vmax": 0.5, "amax": 2.0}
    timed = retime(points, method=method, dt=1e-4, **kwargs)
    t, p, v, a = timed.t, timed.positions, timed.velocities, timed.accelerations
    steps = np.diff(t)[:, None]
    # Trapezoid rule: exact to O(dt^2) for smooth pieces, O(dt) at toppra's acceleration jumps.
    p_from_v = p[0] + np.r_[np.zeros((1, p.shape[1])), np.cumsum(0.5 * (v[1:] + v[:-1]) * steps, 0)]
    v_from_a = v[0] + np.r_[np.zeros((1, v.shape[1])), np.cumsum(0.5 * (a[1:] + a[:-1]) * steps, 0)]
    np.testing.assert_allclose(p_from_v, p, rtol=0, atol=1e-4 * np.ptp(p))
    np.testing.assert_allclose(v_from_a, v, rtol=0, atol=2e-3 * np.abs(v).max())


def test_quintic_derivatives_match_finite_differences():
    points = helix()
    timed = retime(points, duration=5.0, dt=1e-4)
    h = 1e-4
    p, v, a = timed.positions, timed.velocities, timed.accelerations
    central_v = (p[2:-1] - p[:-3]) / (2 * h)  # last step may be shorter than dt
    central_a = (v[2:-1] - v[:-3]) / (2 * h)
    np.testing.assert_allclose(central_v, v[1:-2], rtol=0, atol=1e-5 * np.abs(v).max())
    np.testing.assert_allclose(central_a, a[1:-2], rtol=0, atol=1e-4 * np.abs(a).max())


# --- toppra -----------------------------------------------------------------------------------


def direct_toppra_duration(points: np.ndarray, vmax, amax) -> float:
    """toppra called directly: same spline path by arc length, gridpoints at samples + midpoints."""
    import toppra
    import toppra.algorithm
    import toppra.constraint

    s = arc_lengths(points)
    grid = np.sort(np.r_[s, 0.5 * (s[1:] + s[:-1])])
    dof = points.shape[1]
    vlim = np.broadcast_to(vmax, (dof,))
    alim = np.broadcast_to(amax, (dof,))
    instance = toppra.algorithm.TOPPRA(
        [
            toppra.constraint.JointVelocityConstraint(np.c_[-vlim, vlim]),
            toppra.constraint.JointAccelerationConstraint(np.c_[-alim, alim]),
        ],
        toppra.SplineInterpolator(s, points),
        gridpoints=grid,
        parametrizer="ParametrizeConstAccel",
    )
    return instance.compute_trajectory().duration


@pytest.mark.parametrize("name", ["helix-3d", "lasa-Sshape", "lasa-heee"])
def test_toppra_duration_matches_direct_call(name):
    points = PATHS[name]()
    vmax, amax = [0.5, 0.4, 0.3][: points.shape[1]], 2.0
    timed = retime(points, method="toppra", vmax=vmax, amax=amax)
    assert timed.duration == pytest.approx(direct_toppra_duration(points, vmax, amax), rel=0.01)


def test_toppra_is_faster_than_quintic_under_the_same_limits():
    points = lasa("Sshape")
    fast = retime(points, method="toppra", vmax=0.5, amax=2.0)
    slow = retime(points, vmax=0.5, amax=2.0)
    assert fast.duration < slow.duration


def test_toppra_passes_samples_and_rests_at_ends():
    points = helix()
    timed = retime(points, method="toppra", vmax=0.5, amax=2.0, at_knots=True)
    np.testing.assert_allclose(timed.positions, points, rtol=0, atol=1e-9)
    assert timed.t[0] == 0.0
    assert np.abs(timed.velocities[[0, -1]]).max() < 1e-9


def test_toppra_one_axis_and_extreme_units():
    line = np.linspace(0.0, 2.0, 50)[:, None]
    timed = retime(line, method="toppra", vmax=1.0, amax=1.0, at_knots=True)
    # Bang-coast-bang on a straight 2 m line: 1 s up, 1 s coasting, 1 s down.
    assert timed.duration == pytest.approx(3.0, rel=1e-3)
    tiny = retime(line * 1e-9, method="toppra", vmax=1e-9, amax=1e-9, at_knots=True)
    assert tiny.duration == pytest.approx(3.0, rel=1e-3)


def test_toppra_stage_peaks_match_the_generic_search():
    from laptraj.retime.limits import segment_peaks
    from laptraj.retime.toppra_ import toppra_motion

    motion = toppra_motion(lasa("heee"), np.array([0.5, 0.4]), np.array([2.0, 1.5]))
    fast = motion.segment_peaks()
    generic = segment_peaks(motion.evaluate, motion.nominal_breaks)
    for ours, theirs in zip(fast, generic, strict=True):
        np.testing.assert_allclose(ours.max(axis=0), theirs.max(axis=0), rtol=2e-3)


@pytest.mark.parametrize("shape", ["NShape", "PShape", "GShape", "JShape_2", "WShape"])
def test_toppra_one_solve_within_the_limits(shape):
    # These demos bulge to 1.12-1.47 amax between the uniform grid's points;
    # the grid placed from the spline's third derivative needs no second solve.
    points = lasa(shape)
    with warnings.catch_warnings():
        warnings.simplefilter("error", LimitRepairWarning)
        timed = dense(points, method="toppra", vmax=0.5, amax=2.0)
    vratio, aratio = peak_ratio(timed, 0.5, 2.0)
    assert vratio <= TOL and aratio <= TOL
    assert timed.duration <= direct_toppra_duration(points, 0.5, 2.0) * 1.0001


def test_toppra_bulge_between_gridpoints_follows_the_third_derivative():
    # Inside a stage, a_j'' = 5 q_j''' u (the grid rule's premise): check by
    # finite differences of the acceleration over the path parameter.
    from laptraj.retime import toppra_

    points = lasa("NShape")
    problem = toppra_._Problem.scaled(
        points, arc_lengths(points), np.array([0.5, 0.5]), np.array([2.0, 2.0])
    )
    grid = toppra_.gridpoints(problem.path_params)
    speeds = toppra_._parametrize(problem.spline, problem.constraints(), grid, (0.0, 0.0))
    u = 0.5 * np.diff(speeds**2) / np.diff(grid)
    cspl = problem.spline.cspl
    stages = np.arange(100, len(grid) - 101, 97)
    h = 1e-3 * np.diff(grid)[stages]
    mid = 0.5 * (grid[stages] + grid[stages + 1])
    x = speeds[stages, None] ** 2 + 2 * u[stages, None] * (mid - grid[stages])[:, None]

    def accel(s, dx):
        return cspl(s, 2) * (x + dx[:, None]) + cspl(s, 1) * u[stages, None]

    second = (
        accel(mid + h, 2 * u[stages] * h)
        - 2 * accel(mid, 0 * h)
        + accel(mid - h, -2 * u[stages] * h)
    ) / h[:, None] ** 2
    expected = 5 * cspl(mid, 3) * u[stages, None]
    np.testing.assert_allclose(second, expected, rtol=1e-4, atol=1e-6 * np.abs(expected).max())


def test_toppra_refines_its_grid_where_it_exceeds_a_limit(monkeypatch):
    # With an evenly split grid, toppra's solution on LASA NShape bulges to
    # 1.46 amax between gridpoints near the end; the repair re-solves on a
    # grid refined there (a uniform stretch would cost 20% of the duration).
    from laptraj.retime import toppra_

    monkeypatch.setattr(
        toppra_, "stages_per_interval", lambda spline, *_: np.ones(len(spline.x) - 1, dtype=int)
    )
    points = lasa("NShape")
    with pytest.warns(LimitRepairWarning, match=r"exceeded `amax` by .*finer grid there"):
        timed = dense(points, method="toppra", vmax=0.5, amax=2.0)
    vratio, aratio = peak_ratio(timed, 0.5, 2.0)
    assert vratio <= TOL and aratio <= TOL
    assert timed.duration == pytest.approx(direct_toppra_duration(points, 0.5, 2.0), rel=0.01)


def test_toppra_failure_names_return_code(monkeypatch):
    import toppra.algorithm
    from toppra.algorithm.algorithm import ParameterizationReturnCode

    def fail(self, sd_start=0, sd_end=0):
        self.problem_data.return_code = ParameterizationReturnCode.FailUncontrollable
        return None

    monkeypatch.setattr(toppra.algorithm.TOPPRA, "compute_trajectory", fail)
    with pytest.raises(SolverError, match=r"return code FailUncontrollable .*change `vmax`/`amax`"):
        retime(helix(), method="toppra", vmax=0.5, amax=2.0)


def test_toppra_logging_is_silenced(caplog):
    caplog.set_level(logging.DEBUG)
    retime(figure_eight(), method="toppra", vmax=0.5, amax=2.0)
    assert not [r for r in caplog.records if r.name.startswith("toppra")]
    assert logging.getLogger("toppra").level == logging.NOTSET


def test_importing_retime_does_not_import_toppra():
    code = (
        "import sys, laptraj.retime, laptraj.stages.retime; "
        "sys.exit('toppra' in sys.modules or 'matplotlib' in sys.modules)"
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    assert subprocess.run([sys.executable, "-c", code], env=env).returncode == 0


# --- duplicates -------------------------------------------------------------------------------


def with_duplicates(points: np.ndarray) -> np.ndarray:
    """Repeat the first, a middle and the last sample (a robot at standstill)."""
    repeats = np.ones(len(points), dtype=int)
    repeats[[0, len(points) // 2, -1]] = [3, 4, 2]
    return np.repeat(points, repeats, axis=0)


@pytest.mark.parametrize("method", ["quintic", "toppra"])
def test_consecutive_duplicates(method):
    points = helix(200)
    doubled = with_duplicates(points)
    kwargs = {"vmax": 0.5, "amax": 2.0}
    timed = retime(doubled, method=method, at_knots=True, **kwargs)
    clean = retime(points, method=method, at_knots=True, **kwargs)
    np.testing.assert_allclose(timed.t, clean.t, rtol=1e-12)
    np.testing.assert_allclose(timed.positions, points, rtol=0, atol=1e-9)
    vratio, aratio = peak_ratio(dense(doubled, method=method, **kwargs), 0.5, 2.0)
    assert vratio <= TOL and aratio <= TOL


def test_duplicates_with_time_column_stand_still():
    points = with_duplicates(helix(100))
    times = np.arange(len(points)) * 0.05
    timed = retime(points, times, at_knots=True)
    np.testing.assert_allclose(timed.positions, points, rtol=0, atol=1e-12)


# --- errors -----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"vmax": 0.0, "amax": 1.0}, r"`vmax` must be positive and finite, got 0$"),
        ({"vmax": 1.0, "amax": -2.0}, r"`amax` must be positive and finite, got -2$"),
        ({"vmax": [1.0, math.inf], "amax": 1.0}, r"`vmax` .* got inf \(axis 1\)$"),
        ({"vmax": 1.0, "amax": math.nan}, r"`amax` must be positive and finite, got nan$"),
        ({"vmax": [1.0, 2.0, 3.0], "amax": 1.0}, r"`vmax` needs 1 value or 2 \(one per axis\)"),
        ({"vmax": "fast", "amax": 1.0}, r"`vmax` must be a number or a list of numbers"),
        ({"duration": 1.0, "dt": 1.0}, r"`dt` \(1 s\) must be smaller than .* \(1 s\)$"),
        ({"duration": 0.0}, r"`duration` must be positive and finite, got 0$"),
        ({"duration": 1.0, "dt": -0.1}, r"`dt` must be positive and finite"),
        ({}, r"quintic method needs a `duration`, a time column, or `vmax`/`amax`"),
        ({"method": "toppra", "vmax": 1.0}, r"toppra method needs both `vmax` and `amax`"),
        ({"method": "toppra", "vmax": 1.0, "amax": 1.0, "duration": 2.0}, r"does not apply"),
        ({"method": "linear", "duration": 1.0}, r"unknown retime method 'linear'; expected one"),
        ({"method": "toppra", "vmax": 1e3, "amax": 1e3, "dt": 0.5}, r"`dt` \(0.5 s\) must be"),
    ],
)
def test_input_errors(kwargs, message):
    with pytest.raises(InputError, match=message):
        retime(figure_eight(50), **kwargs)


@pytest.mark.parametrize(
    ("points", "times", "message"),
    [
        (np.ones((5, 2)), None, r"only one distinct point"),
        ([[0.0, 0.0], [1.0, math.nan], [2.0, 0.0]], None, r"non-finite value in row 1$"),
        ([[0.0, 0.0]], None, r"at least 2 samples, got 1$"),
        ([0.0, 1.0, 2.0], None, r"shape \(n, d\), got shape \(3,\)$"),
        ([[0.0], [1.0], [2.0]], [0.0, 1.0, 1.0], r"strictly increasing: row 2 \(t=1\)"),
        ([[0.0], [1.0], [2.0]], [0.0, 1.0], r"`times` has 2 values for 3 samples$"),
        ([[0.0], [1.0], [2.0]], [0.0, math.inf, 3.0], r"`times` has a non-finite value in row 1"),
    ],
)
@pytest.mark.parametrize("method", ["quintic", "toppra"])
def test_path_errors(points, times, message, method):
    with pytest.raises(InputError, match=message):
        retime(points, times, method=method, vmax=1.0, amax=1.0)


def test_errors_are_one_line():
    with pytest.raises(InputError) as info:
        retime(figure_eight(50), vmax=[1.0, 2.0, 3.0], amax=1.0)
    assert "\n" not in str(info.value)


# --- output table and stage -------------------------------------------------------------------


def test_columns():
    timed = retime(figure_eight(50), duration=1.0, dt=0.25)
    header, table = timed.columns(["x", "y"])
    assert header == ["t", "x", "y", "v_x", "v_y", "a_x", "a_y"]
    assert table.shape == (5, 7)
    np.testing.assert_array_equal(table[:, 0], [0.0, 0.25, 0.5, 0.75, 1.0])
    np.testing.assert_array_equal(table[:, 3:5], timed.velocities)
    with pytest.raises(InputError, match=r"expected 2 coordinate names, got 3"):
        timed.columns(["x", "y", "z"])
    with pytest.raises(InputError, match=r"column names would repeat: t"):
        timed.columns(["t", "y"])


def test_last_row_is_at_the_end_time():
    timed = retime(figure_eight(50), duration=1.0, dt=0.3)
    np.testing.assert_allclose(timed.t, [0.0, 0.3, 0.6, 0.9, 1.0])


def test_timed_trajectory_is_read_only():
    timed = retime(figure_eight(50), duration=1.0)
    with pytest.raises(ValueError, match="read-only"):
        timed.positions[0, 0] = 1.0


def test_stage_runs_retime():
    points = helix(100)
    state = EditState.start(points, np.array([0]), points[:1])
    params = STAGE.defaults() | {"method": "toppra", "vmax": (0.5,), "amax": (2.0, 2.0, 1.0)}
    out = STAGE.run(state, params)
    expected = retime(points, method="toppra", vmax=0.5, amax=[2.0, 2.0, 1.0])
    np.testing.assert_array_equal(out.timed.positions, expected.positions)
    np.testing.assert_array_equal(out.points, points)


def test_stage_parameters():
    flags = {p.name: p.flag for p in STAGE.params}
    assert flags == {
        "method": "--retime",
        "duration": "--duration",
        "dt": "--dt",
        "vmax": "--vmax",
        "amax": "--amax",
        "at_knots": "--at-knots",
        "boundary": "--boundary",
        "wmax": "--wmax",
        "alphamax": "--alphamax",
    }
    assert STAGE.defaults() == {
        "method": "quintic",
        "duration": None,
        "dt": 0.01,
        "vmax": None,
        "amax": None,
        "at_knots": False,
        "boundary": "rest",
        "wmax": None,
        "alphamax": None,
    }
    assert not STAGE.needs_constraints
    assert STAGE.param("vmax").validate([0.5, 0.3], "vmax") == (0.5, 0.3)
    assert STAGE.param("duration").validate(None, "duration") is None
    with pytest.raises(InputError, match="must be greater than 0"):
        STAGE.param("dt").validate(0.0, "dt")
    with pytest.raises(InputError, match="expected one of quintic, toppra"):
        STAGE.param("method").validate("spline", "method")
    with pytest.raises(InputError, match="expected one of rest, recorded"):
        STAGE.param("boundary").validate("free", "boundary")


# --- boundary: rest and recorded --------------------------------------------------------------


def lasa_timed(shape: str) -> tuple[np.ndarray, np.ndarray]:
    """A LASA demo in metres with its time column (it ends while moving)."""
    points, times = lasa_demo(shape, 0)
    return points * 0.01, times


def one_sided_fd(timed: TimedTrajectory, end: int) -> tuple[np.ndarray, np.ndarray]:
    """Velocity and acceleration at an end of the output: the cubic through its 4 end rows."""
    rows = [0, 1, 2, 3] if end == 0 else [-1, -2, -3, -4]
    offsets = timed.t[rows] - timed.t[rows[0]]
    coeffs = np.polynomial.polynomial.polyfit(offsets, timed.positions[rows], 3)
    return coeffs[1], 2 * coeffs[2]


@pytest.mark.parametrize("shape", ["GShape", "NShape", "Angle"])
def test_rest_ramps_instead_of_a_spike(shape):
    # Stopping within the last sample interval peaked at 30-150 m/s^2 and
    # fitting that to amax stretched the whole motion 4-10x (GShape: 18.0 s).
    points, times = lasa_timed(shape)
    timed = retime(points, times, vmax=0.5, amax=2.0, dt=2e-4)
    vratio, aratio = peak_ratio(timed, 0.5, 2.0)
    assert vratio <= TOL and aratio <= TOL
    recorded = retime(points, times, vmax=0.5, amax=2.0, dt=2e-4, boundary="recorded")
    # The ramps cost little against keeping the recording's moving ends.
    assert timed.duration < 1.05 * recorded.duration
    for end in (0, -1):
        assert np.abs(timed.velocities[end]).max() < 1e-9 * np.abs(timed.velocities).max()
        assert np.abs(timed.accelerations[end]).max() < 1e-8 * np.abs(timed.accelerations).max()
        velocity, acceleration = one_sided_fd(timed, end)  # the rest is real, not a jump
        assert np.abs(velocity).max() < 1e-4 * np.abs(timed.velocities).max()
        assert np.abs(acceleration).max() < 1e-2 * np.abs(timed.accelerations).max()


def test_rest_ramp_adds_no_new_peak_acceleration():
    # The ramp at the moving end (0.14 s on Sshape) adds at most half the
    # recording's peak acceleration there, which stays below the peak.
    points, times = lasa_timed("Sshape")
    timed = retime(points, times, dt=1e-4)
    recorded = retime(points, times, dt=1e-4, boundary="recorded")
    peak = np.linalg.norm(recorded.accelerations, axis=1).max()
    assert np.linalg.norm(timed.accelerations, axis=1).max() <= 1.001 * peak
    last = timed.t > timed.t[-1] - 0.14
    assert np.linalg.norm(timed.accelerations[last], axis=1).max() < peak
    # Away from the ends the recorded timing is kept, shifted by half the first ramp.
    knots = retime(points, times, at_knots=True).t
    middle = slice(100, 900)
    np.testing.assert_allclose(np.diff(knots[middle]), np.diff(times[middle]), rtol=1e-12)
    assert knots[-1] - knots[0] > times[-1] - times[0]


def test_ramped_knots_inverse_of_the_warp():
    from laptraj.retime.boundary import _blend_integral, ramped_knots

    t = np.linspace(0.0, 1.0, 201)
    points = np.c_[t, 0.05 * np.sin(40 * t)]  # moving at both ends
    knots = ramped_knots(t, points)
    assert knots[0] == 0.0 and np.all(np.diff(knots) > 0)
    first = 2 * (knots[150] - t[150])  # the middle is shifted by half the first ramp
    inside = knots < first
    np.testing.assert_allclose(
        first * _blend_integral(knots[inside] / first), t[inside], atol=1e-14
    )


@pytest.mark.parametrize("limits", [{}, {"vmax": 0.5, "amax": 2.0}])
def test_recorded_keeps_the_time_columns_end_velocities(limits):
    points, times = lasa_timed("JShape_2")  # starts and ends moving
    timed = retime(points, times, dt=1e-4, boundary="recorded", **limits)
    scale = (times[-1] - times[0]) / timed.duration  # a stretch to the limits scales them
    for end, rows in ((0, slice(0, 3)), (-1, slice(-3, None))):
        p, t = points[rows], times[rows]
        # second-order differences of the recording at its ends
        h = t[1] - t[0]
        sign = 1 if end == 0 else -1
        q = p if end == 0 else p[::-1]
        fd = sign * (-3 * q[0] + 4 * q[1] - q[2]) / (2 * h)
        np.testing.assert_allclose(
            timed.velocities[end], fd * scale, rtol=0, atol=5e-3 * np.abs(fd).max()
        )
        velocity, _ = one_sided_fd(timed, end)  # the output's own samples agree
        np.testing.assert_allclose(
            velocity, timed.velocities[end], rtol=0, atol=1e-4 * np.abs(timed.velocities[end]).max()
        )
    assert np.abs(timed.velocities[-1]).max() > 0.05 * scale
    if limits:
        vratio, aratio = peak_ratio(timed, 0.5, 2.0)
        assert vratio <= TOL and aratio <= TOL


def test_recorded_without_time_column_uses_even_sample_times():
    points = helix(300)
    timed = retime(points, duration=3.0, boundary="recorded", at_knots=True)
    np.testing.assert_allclose(timed.t, np.linspace(0.0, 3.0, 300), rtol=0, atol=1e-12)
    # helix(): s = 4 pi u**1.5 at u = t / 3, so at the end ds/dt = 2 pi and
    # the velocity is (-0.3 sin s, 0.2 cos s, 0.05) * 2 pi at s = 4 pi.
    np.testing.assert_allclose(
        timed.velocities[-1], [0.0, 0.4 * np.pi, 0.1 * np.pi], rtol=0, atol=1e-3
    )
    fast = retime(points, boundary="recorded", vmax=0.5, amax=2.0, dt=1e-3)
    vratio, aratio = peak_ratio(fast, 0.5, 2.0)
    assert max(vratio, aratio) == pytest.approx(1.0, abs=0.01)  # fitted to the binding limit


def test_end_states_fit_of_a_cubic_is_exact():
    from laptraj.retime.boundary import recorded_states

    t = np.array([0.0, 0.3, 0.5, 1.1, 1.7, 2.0, 2.2])
    points = np.c_[1 + 2 * t - t**2 + 0.5 * t**3, 3 * t**2]
    start, end = recorded_states(t, points)
    np.testing.assert_allclose(start.velocity, [2.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(start.acceleration, [-2.0, 6.0], atol=1e-12)
    np.testing.assert_allclose(end.velocity, [2 - 2 * 2.2 + 1.5 * 2.2**2, 6 * 2.2], rtol=1e-12)
    np.testing.assert_allclose(end.acceleration, [-2 + 3 * 2.2, 6.0], rtol=1e-12)


def test_quintic_splice_from_a_state_is_continuous():
    # Replanning: time the rest of a path starting from the state the
    # recorded motion is in at sample k; position, velocity and acceleration
    # must not jump at the junction.
    from laptraj.retime.boundary import EndState

    points, times = lasa_timed("Sshape")
    whole = quintic_spline(times, points, *recorded_states_of(times, points))
    k = 400
    state = EndState(whole(times[k], 1), whole(times[k], 2))
    rest = quintic_spline(
        times[k:], points[k:] + [0.01, -0.02] * np.linspace(0, 1, 600)[:, None], start=state
    )
    for order in range(3):
        before, after = whole(times[k], order), rest(times[k], order)
        scale = np.abs(whole(times, order)).max()
        assert np.abs(before - after).max() < 1e-9 * scale
    # and by finite differences across the junction of the spliced motion
    # (truncation O(h * jerk), rounding O(eps / h**2))
    h = 1e-6

    def spliced(t):
        return np.where(t[:, None] < times[k], whole(t), rest(t))

    grid = times[k] + h * np.arange(-3, 4)
    p = spliced(grid)
    v_left = (p[3] - p[2]) / h
    v_right = (p[4] - p[3]) / h
    assert np.abs(v_left - v_right).max() < 1e-3 * np.abs(state.velocity).max()
    a_mid = (p[4] - 2 * p[3] + p[2]) / h**2
    np.testing.assert_allclose(
        a_mid, state.acceleration, rtol=0, atol=1e-3 * np.abs(whole(times, 2)).max()
    )


def recorded_states_of(times, points):
    from laptraj.retime.boundary import recorded_states

    return recorded_states(times, points)


def test_toppra_recorded_starts_and_ends_at_the_recorded_speeds():
    points, times = lasa_timed("JShape_2")
    from laptraj.retime.boundary import recorded_states

    start, end = recorded_states(times, points)
    timed = retime(
        points,
        times,
        method="toppra",
        vmax=0.5,
        amax=2.0,
        dt=1e-3,
        boundary="recorded",
        at_knots=True,
    )
    for state, row in ((start, 0), (end, -1)):
        assert np.linalg.norm(timed.velocities[row]) == pytest.approx(
            np.linalg.norm(state.velocity), rel=1e-3
        )
    dense_timed = retime(
        points, times, method="toppra", vmax=0.5, amax=2.0, dt=5e-4, boundary="recorded"
    )
    vratio, aratio = peak_ratio(dense_timed, 0.5, 2.0)
    assert vratio <= TOL and aratio <= TOL
    rest = retime(points, method="toppra", vmax=0.5, amax=2.0)
    assert dense_timed.duration < rest.duration  # no stop and start: faster


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"boundary": "free", "duration": 1.0}, r"unknown boundary 'free'; expected one of: rest"),
        (
            {"boundary": "recorded", "method": "toppra", "vmax": 1.0, "amax": 1.0},
            r"`boundary: recorded` with the toppra method needs a time column",
        ),
    ],
)
def test_boundary_errors(kwargs, message):
    with pytest.raises(InputError, match=message):
        retime(figure_eight(50), **kwargs)


def test_toppra_recorded_speed_above_vmax_is_an_error():
    points, times = lasa_timed("JShape_2")
    with pytest.raises(InputError, match=r"the recording starts at .* on axis \d, above `vmax`"):
        retime(points, times, method="toppra", vmax=0.01, amax=2.0, boundary="recorded")
