"""Periodic timing of a closed path (``retime(..., closed=True)``, ``closed: true``).

Continuity across the wrap is measured two ways: the spline's own one-sided
derivatives at the start and the end of the lap, and central finite
differences of the positions across the wrap (the lap repeated), which do
not use the spline's derivatives at all.
"""

from __future__ import annotations

import io

import numpy as np
import pytest

from laptraj import Trajectory, read_constraints, resolve
from laptraj.errors import InputError
from laptraj.pipeline import build_pipeline, run_pipeline
from laptraj.retime import retime
from laptraj.retime.periodic import periodic_knots, periodic_motion


def loop(n=40, seed=0):
    """An uneven 2-D loop (each sample once), in metres."""
    rng = np.random.default_rng(seed)
    s = np.sort(rng.uniform(0, 2 * np.pi, n))
    return 0.3 * np.c_[np.cos(s) + 0.2 * np.cos(3 * s), np.sin(s)]


def test_one_lap_is_continuous_to_the_fourth_derivative_across_the_wrap():
    points = loop()
    motion = periodic_motion(points, None, 4.0)
    start, end = motion.nominal_breaks[0], motion.nominal_breaks[-1]
    assert (start, end) == (0.0, 4.0)
    first = motion.evaluate(np.array([start]), (0, 1, 2, 3, 4))
    last = motion.evaluate(np.array([end]), (0, 1, 2, 3, 4))
    inside = np.linspace(start, end, 2001)
    for order, (a, b, whole) in enumerate(zip(first, last, motion.evaluate(inside, range(5)),
                                             strict=True)):
        scale = np.abs(whole).max()
        assert np.abs(a - b).max() <= 1e-9 * scale, order
    np.testing.assert_allclose(first[0][0], points[0], atol=1e-15)


def test_timed_lap_matches_finite_differences_across_the_wrap():
    points = loop()
    timed = retime(points, duration=4.0, dt=1e-3, closed=True)
    t, x, v, a = timed.t, timed.positions, timed.velocities, timed.accelerations
    assert t[0] == 0.0 and t[-1] == pytest.approx(4.0, abs=1e-15)
    np.testing.assert_allclose(x[-1], x[0], atol=1e-14)
    h = t[1] - t[0]
    # across the wrap: x(T - h) comes before x(0) = x(T), x(h) after it
    v_wrap = (x[1] - x[-2]) / (2 * h)
    a_wrap = (x[1] - 2 * x[0] + x[-2]) / h**2
    v_peak, a_peak = np.abs(v).max(), np.abs(a).max()
    assert np.abs(v_wrap - v[0]).max() < 1e-4 * v_peak  # O(h^2) differences
    assert np.abs(a_wrap - a[0]).max() < 1e-3 * a_peak
    assert np.abs(v[-1] - v[0]).max() <= 1e-9 * v_peak
    assert np.abs(a[-1] - a[0]).max() <= 1e-9 * a_peak
    # and it really moves through the wrap (a periodic lap, not one at rest)
    assert np.linalg.norm(v[0]) > 0.1 * v_peak


def test_lap_passes_every_sample_and_closes_with_the_first():
    points = loop(25)
    timed = retime(points, duration=2.0, at_knots=True, closed=True)
    assert len(timed.t) == 26
    np.testing.assert_allclose(timed.positions, np.vstack((points, points[:1])), atol=1e-14)


def test_knots_follow_the_arc_length_around_the_loop():
    square = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [0.0, 1.0]])
    knots, samples = periodic_knots(square, None, 6.0)
    np.testing.assert_allclose(knots, [0.0, 2.0, 3.0, 5.0, 6.0], atol=1e-15)
    np.testing.assert_array_equal(samples[-1], square[0])
    # the first sample repeated at the end: closed there, not twice
    knots2, samples2 = periodic_knots(np.vstack((square, square[:1])), None, 6.0)
    np.testing.assert_allclose(knots2, knots, atol=1e-15)
    assert len(samples2) == 5


def test_time_column_keeps_its_times_and_closes_at_the_mean_speed():
    square = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [0.0, 1.0]])
    times = np.array([1.0, 2.0, 4.0, 5.0])  # 5 m in 4 s: 1.25 m/s; closing 1 m: 0.8 s
    knots, _ = periodic_knots(square, times, None)
    np.testing.assert_allclose(knots, [1.0, 2.0, 4.0, 5.0, 5.8], atol=1e-15)
    timed = retime(square, times, at_knots=True, closed=True)
    np.testing.assert_allclose(timed.t, [1.0, 2.0, 4.0, 5.0, 5.8], atol=1e-14)
    knots, _ = periodic_knots(square, times, 9.6)
    np.testing.assert_allclose(knots, [1.0, 3.0, 7.0, 9.0, 10.6], atol=1e-14)


def test_lap_within_limits_stays_periodic():
    points = loop()
    timed = retime(points, vmax=0.5, amax=2.0, dt=1e-3, closed=True)
    v, a = timed.velocities, timed.accelerations
    assert np.abs(v).max() <= 0.5 * 1.01 and np.abs(a).max() <= 2.0 * 1.01
    assert max(np.abs(v).max() / 0.5, np.abs(a).max() / 2.0) > 0.98  # the limit is reached
    np.testing.assert_allclose(v[-1], v[0], atol=1e-9 * np.abs(v).max())
    np.testing.assert_allclose(a[-1], a[0], atol=1e-9 * np.abs(a).max())


def test_closed_retime_refusals_name_the_fix():
    points = loop()
    with pytest.raises(InputError, match=r"toppra method does not time a closed path .*use "
                                         r"the quintic method \(edit --retime quintic, "
                                         r"retime --method quintic\)"):
        retime(points, vmax=1.0, amax=1.0, method="toppra", closed=True)
    with pytest.raises(InputError, match="boundary 'recorded' does not apply to a closed path"):
        retime(points, duration=1.0, boundary="recorded", closed=True)
    with pytest.raises(InputError, match="closed path .* at least 3 samples, got 2"):
        retime(points[:2], duration=1.0, closed=True)
    with pytest.raises(InputError, match="needs a `duration`, a time column, or `vmax`/`amax`"):
        retime(points, closed=True)


def test_pipeline_retimes_a_closed_edit_periodically():
    points = loop(30)
    trajectory = Trajectory(("x", "y"), points, None)
    text = ("constraints:\n  - {index: 0, offset: [0.02, 0.01]}\n"
            "  - {index: 15, offset: [0, 0]}\nclosed: true\n")
    system = resolve(read_constraints(io.StringIO(text), "c.yaml"), trajectory)
    pipeline = build_pipeline(stages=["align", "laplace", "arap", "retime"],
                              overrides={"retime": {"duration": 3.0}})
    state = run_pipeline(pipeline, trajectory, system)
    timed = state.timed
    np.testing.assert_allclose(timed.positions[-1], timed.positions[0], atol=1e-14)
    np.testing.assert_allclose(timed.velocities[-1], timed.velocities[0],
                               atol=1e-9 * np.abs(timed.velocities).max())
    np.testing.assert_allclose(timed.accelerations[-1], timed.accelerations[0],
                               atol=1e-9 * np.abs(timed.accelerations).max())
    assert np.linalg.norm(timed.velocities[0]) > 0


def test_retime_command_closed_bad_input_is_one_error_line_and_no_output(tmp_path):
    from click.testing import CliRunner
    from laptraj_cli.main import cli

    path = tmp_path / "two.csv"
    path.write_text("x,y\n0,0\n1,1\n")
    out = tmp_path / "lap.csv"
    result = CliRunner().invoke(cli, ["retime", str(path), "--closed", "--duration", "1",
                                      "-o", str(out)])
    assert result.exit_code == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: ")
    assert "closed path (closed: true) needs at least 3 samples, got 2" in lines[0]
    assert not out.exists()
    loop_path = tmp_path / "loop.csv"
    np.savetxt(loop_path, loop(), delimiter=",", header="x,y", comments="")
    result = CliRunner().invoke(cli, ["retime", str(loop_path), "--closed", "--method",
                                      "toppra", "--vmax", "1", "--amax", "1", "-o", str(out)])
    assert result.exit_code == 1 and "retime --method quintic" in result.stderr
    assert not out.exists()
