"""``metrics`` and ``plot`` of a closed path: the loop's terms, its cycle Laplacian, its
closing segment, and resampling around the loop."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from laptraj_cli.main import cli

from laptraj import Trajectory, read_constraints, resolve
from laptraj.metrics import compute_metrics, path_length
from laptraj.plot import plot_trajectories
from laptraj.retime import retime
from laptraj.solvers.arap import arap_cost

GOLDEN = Path(__file__).resolve().parent.parent / "golden"


def square_loop():
    return np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [0.0, 1.0]])


def test_closed_path_length_includes_the_closing_segment():
    assert path_length(square_loop()) == 5.0
    assert path_length(square_loop(), closed=True) == 6.0


def test_closed_metrics_use_the_loop_terms_and_the_cycle_laplacian():
    rng = np.random.default_rng(0)
    t = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    reference = np.column_stack([np.cos(t), np.sin(t)])
    result = reference + 0.05 * rng.standard_normal(reference.shape)
    values = compute_metrics(reference, result, [], closed=True)
    assert values["arap_cost"] == arap_cost(result, reference, 0.1, closed=True)
    move = result - reference
    # uniform cycle Laplacian, term by term
    delta = move - 0.5 * (np.roll(move, 1, axis=0) + np.roll(move, -1, axis=0))
    assert values["laplacian_deviation_max"] == pytest.approx(
        np.linalg.norm(delta, axis=1).max(), rel=1e-12)
    loop = np.vstack((result, result[:1]))
    assert values["path_length"] == pytest.approx(
        np.linalg.norm(np.diff(loop, axis=0), axis=1).sum(), rel=1e-14)
    assert values["reference_path_length"] == pytest.approx(24 * np.sin(np.pi / 12), rel=1e-14)
    open_values = compute_metrics(reference, result, [])
    assert open_values["path_length"] < values["path_length"]


def test_a_timed_lap_is_resampled_around_the_loop():
    t = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    reference = np.column_stack([np.cos(t), 0.5 * np.sin(t)])
    lap = retime(reference, duration=2.0, dt=1e-3, closed=True)
    values = compute_metrics(reference, lap.positions, [], resample=True, closed=True)
    assert "resampling" in values["comparison"]
    # each reference sample is matched with the lap's point at its fraction of the loop
    assert values["max_displacement"] < 1e-3
    assert values["path_length_ratio"] == pytest.approx(1.0, abs=1e-3)


def test_metrics_cli_of_a_closed_edit_and_its_lap():
    case = GOLDEN / "edit_closed_loop_retime"
    out = CliRunner().invoke(cli, ["metrics", str(case / "loop.csv"), str(case / "expected.csv"),
                                   "-c", str(case / "moves.yaml"), "--format", "json",
                                   "--no-align"])
    assert out.exit_code == 0, out.stderr
    values = json.loads(out.stdout)
    reference = np.loadtxt(case / "loop.csv", delimiter=",", skiprows=1)
    lap = np.loadtxt(case / "expected.csv", delimiter=",", skiprows=1)[:, 1:3]
    # the reference's length is the loop's (closing segment included), the lap's its own
    # (it ends at its first sample: no closing segment left)
    assert values["reference_path_length"] == pytest.approx(
        path_length(reference, closed=True), rel=1e-12)
    assert values["reference_path_length"] > path_length(reference)
    assert np.all(lap[-1] == lap[0])
    assert "resampling" in values["comparison"]


def test_plot_draws_a_closed_path_back_to_its_first_sample():
    reference = square_loop()
    result = reference * 1.1
    trajectory = Trajectory(("x", "y"), reference, None)
    system = resolve(read_constraints(io.StringIO("closed: true\n"), "c.yaml"), trajectory)
    figure = plot_trajectories(reference, [result], system=system)
    lines = figure.axes[0].lines
    for line, points in zip(lines[:2], (reference, result), strict=True):
        xy = line.get_xydata()
        np.testing.assert_array_equal(xy, np.vstack((points, points[:1])))
    open_figure = plot_trajectories(reference, [result])
    assert len(open_figure.axes[0].lines[0].get_xydata()) == 4


def test_compare_on_a_loop_names_the_methods_that_refuse_it(tmp_path):
    case = GOLDEN / "edit_closed_loop"
    out = tmp_path / "report"
    result = CliRunner().invoke(cli, ["compare", str(case / "loop.csv"), "-c",
                                      str(case / "moves.yaml"), "-o", str(out)])
    assert result.exit_code == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].endswith("moves.yaml: closed: svd-arap, shear do not support a "
                             "closed path; leave them out: --methods laplace,arap,arap-fast,smooth")
    assert not out.exists()
    result = CliRunner().invoke(cli, ["compare", str(case / "loop.csv"), "-c",
                                      str(case / "moves.yaml"), "-o", str(out),
                                      "--methods", "laplace,arap,arap-fast,smooth"])
    assert result.exit_code == 0, result.stderr
    rows = (out / "metrics.csv").read_text().splitlines()
    assert len(rows) == 5  # header and one row per method
