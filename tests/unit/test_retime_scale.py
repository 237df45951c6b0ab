"""Retiming at the edge of the representable scales: one clear error, never a misleading one.

Coordinates near 1e200 (squares overflow), paths spanning 1e-300 (steps
underflow) and paths lost to rounding at a large offset used to read as "the
path has only one distinct point". Inside the accepted range (README: within
+-1e100, spanning at least 1e-100 and 1e-12 of the largest coordinate) the
timing is finite and reaches the path's end.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from laptraj.errors import InputError
from laptraj.retime import retime

T = np.linspace(0.0, 1.0, 6)


def arc(scale, offset=0.0):
    return offset + scale * np.c_[np.cos(T), np.sin(T)]


OPTIONS = [dict(method="quintic", duration=2.0, dt=0.5),
           dict(method="toppra", vmax=[1.0, 1.0], amax=[1.0, 1.0], dt=0.5)]


@pytest.mark.parametrize("options", OPTIONS, ids=["quintic", "toppra"])
@pytest.mark.parametrize(("points", "message"), [
    (arc(1e200), r"coordinates as large as 1e\+200 cannot be retimed .*within \+-1e\+100"),
    (arc(-3e101), r"coordinates as large as 3e\+101 cannot be retimed"),
    (np.c_[1e-300 * np.arange(6), np.zeros(6)],
     r"the path spans only 5e-300 \(its steps underflow\); .*at least 1e-100"),
    (arc(1e-7, offset=1e6), r"spans only 8.42e-08 at coordinates as large as 1e\+06: its steps "
                            r"are lost to rounding; .*1e-12 of their largest coordinate"),
])
def test_unrepresentable_scales_are_one_clear_error(points, message, options):
    with pytest.raises(InputError, match=message):
        retime(points, **options)


@pytest.mark.parametrize("scale", [1e99, 1e-99])
def test_scales_inside_the_range_retime_to_the_end(scale):
    points = arc(scale)
    timed = retime(points, method="quintic", duration=2.0, dt=0.5)
    for values in (timed.t, timed.positions, timed.velocities, timed.accelerations):
        assert np.all(np.isfinite(values))
    np.testing.assert_allclose(timed.positions[-1], points[-1], rtol=1e-12)
    np.testing.assert_allclose(timed.positions[0], points[0], rtol=1e-12)
    # The speed scales with the path: a path of scale s at the same timing is s times as fast.
    unit = retime(arc(1.0), method="quintic", duration=2.0, dt=0.5)
    np.testing.assert_allclose(timed.velocities, scale * unit.velocities, rtol=1e-9,
                               atol=1e-12 * scale)


def test_cli_names_the_file_and_the_accepted_range(tmp_path):
    np.savetxt(tmp_path / "big.csv", arc(1e200), delimiter=",", header="x,y", comments="")
    proc = subprocess.run([sys.executable, "-m", "laptraj_cli.main", "retime", "big.csv",
                           "--method", "quintic", "--duration", "2", "--dt", "0.5"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1
    assert proc.stdout == ""
    assert proc.stderr == (
        "Error: big.csv: coordinates as large as 1e+200 cannot be retimed (squared distances "
        "overflow); retiming accepts coordinates within +-1e+100: rescale the units\n")


@pytest.mark.parametrize(("points", "message"), [
    (arc(1e200), r"coordinates as large as 1e\+200 cannot be measured"),
    (np.c_[1e-300 * np.arange(6), np.zeros(6)], r"the path spans only 5e-300"),
])
def test_metrics_refuse_the_same_scales(points, message):
    from laptraj.metrics import compute_metrics

    with pytest.raises(InputError, match=message):
        compute_metrics(points, points, [], np.zeros((0, 2)))
    inside = arc(1e99)
    values = compute_metrics(inside, inside, [], np.zeros((0, 2)))
    # Five chords of an arc of 0.2 rad each, radius 1e99: 5 * 2 sin(0.1) * 1e99.
    assert values["path_length"] == pytest.approx(10 * np.sin(0.1) * 1e99, rel=1e-12)


def test_metrics_cli_names_the_file(tmp_path):
    np.savetxt(tmp_path / "ok.csv", arc(1.0), delimiter=",", header="x,y", comments="")
    np.savetxt(tmp_path / "tiny.csv", np.c_[1e-300 * np.arange(6), np.zeros(6)], delimiter=",",
               header="x,y", comments="")
    proc = subprocess.run([sys.executable, "-m", "laptraj_cli.main", "metrics", "ok.csv",
                           "tiny.csv"], cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1
    assert proc.stdout == ""
    assert proc.stderr == ("Error: tiny.csv: the path spans only 5e-300 (its steps underflow); "
                           "measuring accepts paths spanning at least 1e-100: rescale the units\n")


def test_arap_refuses_the_same_scales():
    from laptraj.solvers.arap import arap

    with pytest.raises(InputError, match=r"coordinates as large as 1e\+200 cannot be edited by "
                                         r"arap .*within \+-1e\+100"):
        arap(arc(1e200), arc(1e200), fixed=[0])
    # Inside the range a rigid copy is its own optimum, at any scale.
    inside = arc(1e99)
    np.testing.assert_allclose(arap(inside, inside, fixed=[0]), inside, rtol=1e-12)


def test_compare_and_edit_name_the_file(tmp_path):
    np.savetxt(tmp_path / "big.csv", arc(1e200), delimiter=",", header="x,y", comments="")
    (tmp_path / "c.yaml").write_text("constraints:\n  - {index: 0, position: [0, 1]}\n")
    for args, doing in ((["compare", "big.csv", "-c", "c.yaml", "-o", "report"], "compare"),
                        (["edit", "big.csv", "-c", "c.yaml", "-o", "out.csv"], "arap")):
        proc = subprocess.run([sys.executable, "-m", "laptraj_cli.main", *args], cwd=tmp_path,
                              capture_output=True, text=True, timeout=60)
        assert proc.returncode == 1
        assert proc.stderr.startswith("Error: big.csv: coordinates as large as "), proc.stderr
        assert f"{doing} accepts coordinates within +-1e+100" in proc.stderr
        assert proc.stderr.count("\n") == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["big.csv", "c.yaml"]


def test_alignment_overflow_names_the_file_and_the_range(tmp_path):
    np.savetxt(tmp_path / "big.csv", arc(1e200), delimiter=",", header="x,y", comments="")
    (tmp_path / "c.yaml").write_text("constraints:\n  - {index: 0, position: [0, 1]}\n"
                                     "  - {index: -1, position: [5, 5]}\n")
    proc = subprocess.run([sys.executable, "-m", "laptraj_cli.main", "edit", "big.csv", "-c",
                           "c.yaml", "--stages", "align,laplace", "-o", "out.csv"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1
    assert proc.stderr == (
        "Error: big.csv: the alignment overflowed: constrained samples or targets as large as "
        "1e+200; the alignment accepts coordinates within +-1e+100 (squared distances overflow "
        "beyond): rescale the units\n")
    assert not (tmp_path / "out.csv").exists()


STEPS = np.arange(6.0)


@pytest.mark.parametrize("options", OPTIONS[:1] + [dict(method="quintic", at_knots=True,
                                                       boundary="recorded")] + OPTIONS[1:],
                         ids=["quintic", "recorded", "toppra"])
@pytest.mark.parametrize(("times", "message"), [
    (1e300 * STEPS, r"^sample 5 has t = 5e\+300: retiming accepts times within \+-1e\+100 s"),
    (-1e300 + 1e299 * STEPS, r"^sample 0 has t = -1e\+300: retiming accepts times within"),
    (1e-300 * STEPS, r"^sample \d comes only 1e-300 s after sample \d: retiming accepts time "
                     r"steps of at least 1e-100 s"),
    (np.r_[0.0, 1e-200, 1.0, 2.0, 3.0, 4.0], r"^sample 1 comes only 1e-200 s after sample 0"),
    (2e-100 * STEPS, r"^the path moves at 9.98e\+100 per second from sample \d to sample \d: "
                     r"retiming accepts recorded speeds up to 1e\+100"),
])
def test_unrepresentable_time_columns_are_one_clear_error(times, message, options):
    """Such times ended in an OverflowError or a scipy ValueError (infs in the spline)."""
    options = {k: v for k, v in options.items() if k != "duration"}
    with pytest.raises(InputError, match=message):
        retime(arc(100.0), times, **options)


def test_a_singular_spline_system_is_one_clear_error():
    """Steps 1e21 s next to 1e30 s: scipy's collocation matrix is singular (a LinAlgError)."""
    k = np.arange(10.0)
    times = 1e30 * np.r_[0.0, 1e-9, 1.0 + k[:-2]]
    with pytest.raises(InputError, match=r"^the quintic spline through the samples cannot be "
                                         r"fitted .* from 1e\+21 s to 1e\+30 s; resample"):
        retime(np.c_[0.5 * k, np.sin(k)], times, at_knots=True, boundary="recorded")


def test_time_columns_inside_the_range_retime(tmp_path):
    for times in (1e99 / 5 * STEPS, 1e-99 * STEPS, 1e15 + STEPS):
        timed = retime(arc(1.0), times, at_knots=True, boundary="recorded")
        for values in (timed.t, timed.positions, timed.velocities, timed.accelerations):
            assert np.all(np.isfinite(values))
