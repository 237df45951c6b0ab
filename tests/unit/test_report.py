"""Stage reports: their figures against independent computations."""

from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pytest

import laptraj
from laptraj import EditResult, StageReport, edit
from laptraj.errors import LaptrajWarning
from laptraj.report import plain, reports_json
from laptraj.stages import laplace as laplace_module
from laptraj.stages.align import rotation_angles


def curve(n=80, d=2, seed=0):
    rng = np.random.default_rng(seed)
    s = np.linspace(0.0, 1.0, n)
    base = np.column_stack([10.0 * s, 3.0 * np.sin(3.0 * s)] +
                           [np.cos((2.0 + j) * s) for j in range(d - 2)])
    return base + 0.01 * rng.normal(size=base.shape)


def rotation_2d(angle):
    return np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])


def strict_loads(text):
    def refuse(name):
        raise ValueError(f"not strict JSON: {name}")
    return json.loads(text, parse_constant=refuse)


def test_edit_returns_an_edit_result_with_one_report_per_stage():
    points = curve()
    result = edit(points, [0, 40, -1], points[[0, 40, -1]] + [[0, 0], [0, 1], [0, 0]])
    assert isinstance(result, EditResult)
    assert [r.stage for r in result.reports] == ["align", "laplace", "arap"]
    assert all(isinstance(r, StageReport) and r.seconds >= 0 for r in result.reports)
    np.testing.assert_array_equal(result.original, points)
    assert result.timed is None
    assert result.report("laplace") is result.reports[1]
    with pytest.raises(KeyError, match="no stage 'retime' ran"):
        result.report("retime")


def test_align_figures_are_the_known_similarity_2d():
    points = curve()
    angle, scale, shift = math.radians(46.0), 0.53, np.array([4.0, -19.0])
    moved = scale * points @ rotation_2d(angle).T + shift
    idx = [0, 20, 50, 79]
    figures = edit(points, idx, moved[idx], stages=["align"]).report("align").figures
    assert figures["constraints"] == 4
    assert figures["scale"] == pytest.approx(scale, rel=1e-12)
    assert figures["rotation_deg"] == pytest.approx(46.0, abs=1e-10)
    assert figures["rotation_angles_deg"] == pytest.approx([46.0], abs=1e-10)
    np.testing.assert_allclose(figures["rotation"], rotation_2d(angle), atol=1e-12)
    np.testing.assert_allclose(figures["translation"], shift, atol=1e-10)
    assert figures["fit_residual_max"] < 1e-10
    # A clockwise turn is a negative signed angle; a misfit is the RMS of the misses.
    moved = points @ rotation_2d(-0.3).T
    targets = moved[idx] + [[0.1, 0.0], [-0.1, 0.0], [0.0, 0.0], [0.0, 0.0]]
    figures = edit(points, idx, targets, stages=["align"]).report("align").figures
    aligned, transform = laptraj.align(points, idx, targets)
    misses = np.linalg.norm(aligned[idx] - targets, axis=1)
    assert figures["rotation_deg"] == pytest.approx(
        math.degrees(math.atan2(transform.rotation[1, 0], transform.rotation[0, 0])))
    assert figures["rotation_deg"] < 0
    assert figures["fit_residual_rms"] == pytest.approx(math.sqrt(np.mean(misses**2)))
    assert figures["fit_residual_max"] == pytest.approx(misses.max())


def test_rotation_angles_of_known_rotations_in_3d_and_4d():
    c, s = math.cos(0.4), math.sin(0.4)
    about_z = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    np.testing.assert_allclose(rotation_angles(about_z), [0.4], atol=1e-14)
    rng = np.random.default_rng(3)
    q, _ = np.linalg.qr(rng.normal(size=(4, 4)))
    block = np.zeros((4, 4))
    block[:2, :2] = rotation_2d(0.3)
    block[2:, 2:] = rotation_2d(-1.1)
    np.testing.assert_allclose(rotation_angles(q @ block @ q.T), [1.1, 0.3], atol=1e-12)
    np.testing.assert_allclose(rotation_angles(-np.eye(3) @ np.diag([1, 1, -1])), [math.pi])
    points = curve(60, 3)
    idx = [0, 10, 30, 59]
    figures = edit(points, idx, points[idx] @ about_z.T, stages=["align"]).report("align")
    assert figures.figures["rotation_deg"] == pytest.approx(math.degrees(0.4), abs=1e-9)


def test_align_without_aligning_constraints_reports_none_used():
    state = laptraj.pipeline.EditState.start(curve(), [0], [[1.0, 1.0]], align_mask=[False])
    pipeline = laptraj.build_pipeline(stages=["align"])
    step, params = pipeline.steps[0]
    out = laptraj.pipeline.run_stage(step, params, state)
    assert out.reports[0].figures == {"constraints": 0}
    assert out.figures == {}


def objective(reference, result, idx, targets, weights="uniform", omega=None, w=None):
    """||L P' - L P||^2 with scipy's sparse Laplacian, plus the soft terms."""
    L = laptraj.laplacian_matrix(reference, weights)
    value = float(np.sum((L @ result - L @ reference) ** 2))
    if omega is not None:
        misses = np.sum((result[idx] - targets) ** 2, axis=1)
        value += float(np.sum((omega * w) ** 2 * misses))
    return value


@pytest.mark.parametrize("weights", ["uniform", "scale"])
def test_laplace_figures_recomputed_directly(weights):
    points = curve()
    idx = np.array([0, 30, 79])
    targets = points[idx] + [[0.0, 0.0], [0.5, 2.0], [1.0, -1.0]]
    result = edit(points, idx, targets, stages=["laplace"], params={"laplace": {"weights":
                                                                                weights}})
    figures = result.report("laplace").figures
    expected = objective(points, result.points, idx, targets, weights)
    assert expected > 1e-4  # a real edit, not a zero objective
    assert figures["objective"] == pytest.approx(expected, rel=1e-10)
    assert figures["constraint_error"] == 0.0
    assert figures["constraints"] == "hard"
    # Uniform weights: the closed form's k-unknown knot system; scale weights:
    # the reduction to the k constrained samples, refined.
    assert figures["solver"] == ("closed form" if weights == "uniform" else
                                 "reduced + refinement")
    assert figures["unknowns"] == 3
    assert figures["refinement"] is (weights == "scale")
    moves = np.linalg.norm(result.points - points, axis=1)
    assert figures["largest_move"] == pytest.approx(moves.max())


def test_laplace_soft_figures_include_the_weighted_misses():
    points = curve()
    idx = np.array([0, 30, 79])
    targets = points[idx] + [[0.0, 0.0], [0.5, 2.0], [1.0, -1.0]]
    w = np.array([1.0, 2.0, 0.5])
    result = edit(points, idx, targets, stages=["laplace"], constraint_weights=w,
                  params={"laplace": {"hard": False, "omega": 0.05}})
    figures = result.report("laplace").figures
    misses = np.linalg.norm(result.points[idx] - targets, axis=1)
    assert misses.max() > 1e-3  # soft: the targets are not met exactly
    assert figures["constraint_error"] == pytest.approx(misses.max(), rel=1e-12)
    assert figures["objective"] == pytest.approx(
        objective(points, result.points, idx, targets, omega=0.05, w=w), rel=1e-10)
    assert figures["constraints"] == "soft" and figures["unknowns"] == 6  # 2k knot unknowns


def test_laplace_figures_with_free_ends_leave_out_the_end_rows():
    points = curve()
    idx = np.array([10, 60])
    targets = points[idx] + [[0.0, 1.0], [0.0, -1.0]]
    result = edit(points, idx, targets, stages=["laplace"], params={"laplace": {"ends": "free"}})
    L = laptraj.laplacian_matrix(points)[1:-1]
    expected = float(np.sum((L @ (result.points - points)) ** 2))
    assert result.report("laplace").figures["objective"] == pytest.approx(expected, rel=1e-10)


def test_laplace_reports_refinement_when_it_runs(monkeypatch):
    monkeypatch.setattr(laplace_module, "REFINE_FROM", 100)
    points = curve()
    figures = edit(points, [0, 79], points[[0, 79]] + 1.0, stages=["laplace"],
                   params={"laplace": {"weights": "scale", "ends": "free"}}).reports[0].figures
    assert figures["refinement"] is True and figures["solver"] == "banded + refinement"


def test_smooth_and_shear_report_their_largest_move():
    points = curve()
    idx = np.array([0, 40, 79])
    targets = points[idx] + [[0.0, 0.0], [0.0, 2.0], [0.0, 0.0]]
    for name in ("smooth", "shear"):
        result = edit(points, idx, targets, stages=[name])
        moves = np.linalg.norm(result.points - points, axis=1)
        assert result.reports[0].figures["largest_move"] == pytest.approx(moves.max())
        assert moves.max() >= 2.0 - 1e-12
    assert edit(points, idx, targets, stages=["smooth"]).reports[0].figures["iterations"] == 1


def test_retime_figures_against_the_limits_and_the_repair_warning():
    points = curve(40)
    result = edit(points, [0], points[[0]], stages=["laplace", "retime"],
                  params={"retime": {"method": "toppra", "vmax": 2.0, "amax": 5.0}})
    figures = result.report("retime").figures
    timed = result.timed
    assert figures["method"] == "toppra"
    assert figures["duration"] == pytest.approx(timed.t[-1] - timed.t[0])
    assert figures["samples"] == len(timed.t)
    np.testing.assert_allclose(figures["peak_velocity"], np.abs(timed.velocities).max(axis=0))
    assert figures["velocity_limit"] == [2.0, 2.0]
    assert figures["velocity_ratio"] == pytest.approx(
        np.abs(timed.velocities).max() / 2.0)
    assert figures["velocity_ratio"] <= 1.01 and figures["acceleration_ratio"] <= 1.01
    assert figures["repairs"] == []
    # A duration too short for the limits is stretched: a repair, with the warning's text.
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = edit(points, [0], points[[0]], stages=["laplace", "retime"],
                      params={"retime": {"duration": 0.5, "vmax": 2.0}})
    texts = [" ".join(str(w.message).split()) for w in caught
             if issubclass(w.category, LaptrajWarning)]
    report = result.report("retime")
    assert len(texts) == 1 and "stretched" in texts[0]
    assert report.figures["repairs"] == texts
    assert report.warnings == tuple(texts)
    assert report.figures["duration"] > 0.5
    assert report.figures["acceleration_ratio"] is None


def test_reports_are_strict_json_and_read_only():
    report = StageReport("x", 0.5, {"a": np.float64(np.inf), "b": np.arange(3),
                                    "c": (1.5, np.nan), "d": {"e": np.bool_(True)}},
                         ("two\n  lines",))
    assert report.figures == {"a": None, "b": [0, 1, 2], "c": [1.5, None], "d": {"e": True}}
    assert report.warnings == ("two lines",)
    with pytest.raises(TypeError):
        report.figures["a"] = 1  # type: ignore[index]
    data = strict_loads(reports_json([report], input="f.csv"))
    assert data == {"input": "f.csv", "stages": [report.as_dict()]}
    assert report.summary() == "x: 0.5 s; a=-, 1 warning(s)"
    with pytest.raises(TypeError, match="plain data"):
        plain(object())


def test_every_stage_report_of_an_edit_is_strict_json():
    points = curve()
    result = edit(points, [0, 40, -1], points[[0, 40, -1]] + [[0, 0], [0, 1], [0, 0]],
                  stages=["align", "laplace", "arap", "retime"],
                  params={"retime": {"duration": 3.0}})
    data = strict_loads(reports_json(result.reports))
    assert [s["stage"] for s in data["stages"]] == ["align", "laplace", "arap", "retime"]


# ---------------------------------------------------------------- arap


def arap_problem(d=2, n=60, seed=0):
    reference = curve(n, d, seed)
    fixed = np.array([0, n // 2, n - 1])
    start = laptraj.laplace(reference, fixed, reference[fixed] + np.eye(d)[0] * [[0.0], [1.5],
                                                                               [-2.0]])
    return start, reference, fixed


def finite_difference_gradient(points, reference, free, mu, h=1e-6):
    grad = np.zeros_like(points)
    for i in np.flatnonzero(free):
        for j in range(points.shape[1]):
            plus, minus = points.copy(), points.copy()
            plus[i, j] += h
            minus[i, j] -= h
            grad[i, j] = (laptraj.arap_cost(plus, reference, mu)
                          - laptraj.arap_cost(minus, reference, mu)) / (2 * h)
    return grad


@pytest.mark.parametrize("d", [2, 3])
def test_arap_cost_gradient_matches_finite_differences(d):
    from laptraj.solvers.arap import cost_gradient

    start, reference, fixed = arap_problem(d, n=25)
    free = np.ones(len(start), dtype=bool)
    free[fixed] = False
    grad = cost_gradient(start, reference, free, 0.3)
    expected = finite_difference_gradient(start, reference, free, 0.3)
    assert np.abs(expected).max() > 1e-3
    np.testing.assert_allclose(grad, expected, atol=1e-7 * np.abs(expected).max())
    assert np.all(grad[fixed] == 0.0)


@pytest.mark.parametrize("method", ["relaxed", "relaxed-fast", "svd"])
def test_arap_full_output_reports_costs_convergence_and_gradient(method):
    start, reference, fixed = arap_problem()
    result, report = laptraj.arap(start, reference, fixed, method=method, full_output=True)
    np.testing.assert_array_equal(result, laptraj.arap(start, reference, fixed, method=method))
    assert isinstance(report, laptraj.ArapReport) and report.method == method
    assert report.cost_start == laptraj.arap_cost(start, reference, 0.1)
    assert report.cost_end == laptraj.arap_cost(result, reference, 0.1)
    assert report.converged is True and report.stop != "iteration limit"
    assert report.iterations >= 1
    if method == "svd":
        assert report.gradient_norm is None
        return
    assert report.cost_end < report.cost_start
    free = np.ones(len(start), dtype=bool)
    free[fixed] = False
    at_start = np.linalg.norm(finite_difference_gradient(start, reference, free, 0.1))
    at_end = np.linalg.norm(finite_difference_gradient(result, reference, free, 0.1))
    assert report.gradient_norm == pytest.approx(at_end, rel=1e-3, abs=1e-8 * at_start)
    if method == "relaxed":  # the exact solver ends at a stationary point (local optimality)
        assert report.gradient_norm < 1e-5 * at_start


def test_arap_stage_reports_the_iteration_limit_with_the_warning_text():
    start, reference, fixed = arap_problem()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = edit(reference, fixed, start[fixed], stages=["laplace", "arap"],
                      params={"arap": {"max_iterations": 1}})
    report = result.report("arap")
    texts = [" ".join(str(w.message).split()) for w in caught]
    assert texts == ["arap (relaxed) did not converge in 1 iterations; returning the best "
                     "iterate"]
    assert report.warnings == tuple(texts)
    assert report.figures["converged"] is False
    assert report.figures["stop"] == "iteration limit"
    assert report.figures["mu"] == 0.1 and report.figures["method"] == "relaxed"
    assert report.figures["cost_end"] <= report.figures["cost_start"]


def test_arap_on_two_samples_reports_nothing_to_do():
    points = np.array([[0.0, 0.0], [1.0, 1.0]])
    _, report = laptraj.arap(points, points, [0], full_output=True)
    assert (report.iterations, report.converged, report.stop) == (0, True, "fewer than 3 samples")
    assert report.gradient_norm == 0.0


def test_stage_reports_pickle_for_worker_processes():
    import pickle

    report = StageReport("arap", 0.25, {"converged": False, "cost": [1.0, 2.0]}, ("w",))
    again = pickle.loads(pickle.dumps(report))
    assert again == report and dict(again.figures) == {"converged": False, "cost": [1.0, 2.0]}
    from laptraj.report import converged
    assert converged([report]) is False
    assert converged([StageReport("align", 0.1, {"scale": 1.0})]) is None
    assert converged([again.__class__("arap", 0.1, {"converged": True})]) is True
