"""Closed paths (``closed: true``): the cyclic relaxed ARAP objective and its solver,
cyclic smoothing, and the pipeline on a loop.

The objective is checked against a slow term-by-term loop over the samples
(indices mod n, in extended precision), its gradient against central finite
differences of that loop, the solver against scipy's BFGS on that loop and a
known answer (a regular polygon, scaled), and the cyclic normal equations
against the open ones of the wrapped polyline, folded onto the loop.
"""

from __future__ import annotations

import io
import math

import numpy as np
import pytest
from scipy.optimize import minimize

from laptraj import Trajectory, read_constraints, resolve
from laptraj.errors import ConstraintError, InputError
from laptraj.pipeline import build_pipeline, run_pipeline
from laptraj.solvers.arap import (
    angle_deviations,
    arap,
    arap_cost,
    cost_gradient,
    length_ratios,
    ratio_deviations,
    segment_angles,
)
from laptraj.solvers.arap.cyclic import _CyclicNormalEquations
from laptraj.solvers.arap.geometry import _columns, _edges, _wrapped
from laptraj.solvers.arap.linearization import _linearize
from laptraj.solvers.arap.normal import _NormalEquations
from laptraj.solvers.arap.objective import _reference_terms
from laptraj.solvers.banded import interleaved_order
from laptraj.stages.smooth import smooth

MU = 0.1


def loop_cost(points, reference, mu=MU):
    """Eq 21 on a loop, term by term: every sample i between p[i-1] and p[i+1] mod n."""
    p = np.asarray(points, dtype=np.longdouble)
    q = np.asarray(reference, dtype=np.longdouble)
    n = len(p)

    def angle_ratio(x, i):
        a, b = x[i] - x[(i - 1) % n], x[(i + 1) % n] - x[i]
        la, lb = np.sqrt(np.sum(a * a)), np.sqrt(np.sum(b * b))
        cos = np.clip(np.sum(a * b) / (la * lb), -1, 1)
        return np.arccos(cos), lb / la

    total = np.longdouble(0)
    for i in range(n):
        phi, r = angle_ratio(p, i)
        phi_ref, r_ref = angle_ratio(q, i)
        gamma = max(r_ref / r, r / r_ref) - 1
        total += (phi_ref - phi) ** 2 + mu * gamma**2
    return float(total)


def ellipse(n, d=2, seed=0, noise=0.05):
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    cols = [2 * np.cos(t), np.sin(t)] + [0.3 * np.sin(2 * t)] * (d - 2)
    return np.column_stack(cols[:d]) + noise * rng.standard_normal((n, d))


def edited(reference, seed=1):
    """A start with samples 0, n/4, n/2 moved (held) and the rest jittered."""
    rng = np.random.default_rng(seed)
    n, d = reference.shape
    fixed = np.array([0, n // 4, n // 2])
    start = reference + 0.05 * rng.standard_normal(reference.shape)
    start[0, 0] += 1.0
    start[n // 2, 0] -= 1.0
    start[n // 4, 1] += 0.5
    return start, fixed


# ------------------------------------------------------------------ the objective


@pytest.mark.parametrize("d", [2, 3])
def test_loop_cost_matches_term_by_term_loop(d):
    reference = ellipse(11, d, seed=d)
    points = reference + 0.1 * np.random.default_rng(5).standard_normal(reference.shape)
    assert arap_cost(points, reference, MU, closed=True) == pytest.approx(
        loop_cost(points, reference), rel=1e-11)
    # the open cost leaves out the terms at samples 0 and n-1 (and the closing segment)
    assert arap_cost(points, reference, MU) < arap_cost(points, reference, MU, closed=True)


def test_closed_angles_ratios_and_deviations_have_a_term_at_every_sample():
    t = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    octagon = np.column_stack([np.cos(t), np.sin(t)])
    np.testing.assert_allclose(segment_angles(octagon, closed=True), np.full(8, np.pi / 4),
                               atol=1e-14)
    np.testing.assert_allclose(length_ratios(octagon, closed=True), np.ones(8), atol=1e-14)
    assert len(segment_angles(octagon)) == 6
    moved = octagon.copy()
    moved[0] *= 1.2
    theta = angle_deviations(moved, octagon, closed=True)
    gamma = ratio_deviations(moved, octagon, closed=True)
    assert theta.shape == gamma.shape == (8,)
    # moving sample 0 changes the terms at n-1, 0 and 1 only
    assert np.flatnonzero(np.abs(theta) > 1e-12).tolist() == [0, 1, 7]
    # (a radial move lengthens both segments at sample 0 alike: its ratio stays 1)
    assert np.flatnonzero(gamma > 1e-12).tolist() == [1, 7]


@pytest.mark.parametrize("d", [2, 3])
def test_loop_gradient_matches_finite_differences(d):
    reference = ellipse(9, d, seed=3)
    points = reference + 0.1 * np.random.default_rng(4).standard_normal(reference.shape)
    free = np.ones(9, dtype=bool)
    free[2] = False
    grad = cost_gradient(points, reference, free, MU, closed=True)
    h = 1e-6
    numeric = np.zeros_like(points)
    for i in np.flatnonzero(free):
        for c in range(d):
            up, down = points.copy(), points.copy()
            up[i, c] += h
            down[i, c] -= h
            numeric[i, c] = (loop_cost(up, reference) - loop_cost(down, reference)) / (2 * h)
    assert np.all(grad[2] == 0)
    np.testing.assert_allclose(grad, numeric, atol=1e-7 * np.abs(numeric).max())


@pytest.mark.parametrize("n", [3, 4, 5, 6, 7, 8])
def test_cyclic_normal_equations_are_the_wrapped_open_ones_folded(n):
    """Band (interleaved order) == P^T A_w P for the open system A_w of the wrapped
    polyline (n + 2 samples) and P the fold of its first and last sample onto n-1 and 0."""
    d = 2
    rng = np.random.default_rng(n)
    reference = ellipse(n, d, seed=n)
    points = reference + 0.2 * rng.standard_normal(reference.shape)
    terms = _reference_terms(_wrapped(reference, True))
    wrapped = _columns(_wrapped(points, True))
    lin = _linearize(_edges(wrapped, terms.tol), terms, math.sqrt(MU), second_order=True)
    curvature = {(0, 0): lin.haa, (2, 2): lin.hbb}
    free = np.ones(n, dtype=bool)
    cyclic = _CyclicNormalEquations(n, d, free)
    band, grad, _ = cyclic.assemble_edges(lin.x, lin.y, lin.r, curvature)
    open_ = _NormalEquations(n + 2, d, np.ones(n + 2, dtype=bool))
    open_band, open_grad, _ = open_.assemble_edges(lin.x, lin.y, lin.r, curvature)

    def dense(b, u, size):
        A = np.zeros((size, size))
        for dist in range(u + 1):
            for col in range(dist, size):
                A[col - dist, col] = b[u - dist, col]
        return A + np.triu(A, 1).T

    fold = np.zeros(((n + 2) * d, n * d))
    samples = np.concatenate(([n - 1], np.arange(n), [0]))
    for e, s in enumerate(samples):
        fold[e * d : e * d + d, s * d : s * d + d] = np.eye(d)
    expected = fold.T @ dense(open_band, open_.u, (n + 2) * d) @ fold
    order = np.repeat(interleaved_order(n) * d, d) + np.tile(np.arange(d), n)
    actual = np.empty_like(expected)
    actual[np.ix_(order, order)] = dense(band, cyclic.u, n * d)
    np.testing.assert_allclose(actual, expected, atol=1e-12 * np.abs(expected).max())
    folded_grad = np.empty(n * d)
    folded_grad[order] = grad
    np.testing.assert_allclose(folded_grad, fold.T @ open_grad, atol=1e-13)


# ------------------------------------------------------------------ the solver


@pytest.mark.parametrize("d", [2, 3])
def test_closed_arap_is_a_local_minimum_of_the_loop_objective(d):
    reference = ellipse(12, d, seed=10 + d)
    start, fixed = edited(reference, seed=d)
    result, report = arap(start, reference, fixed, closed=True, full_output=True)
    assert report.converged
    np.testing.assert_array_equal(result[fixed], start[fixed])
    cost = loop_cost(result, reference)
    assert report.cost_end == pytest.approx(cost, rel=1e-9, abs=1e-24)
    assert cost < loop_cost(start, reference)
    free = np.ones(12, dtype=bool)
    free[fixed] = False

    def f(x):
        p = start.copy()
        p[free] = x.reshape(-1, d)
        return loop_cost(p, reference)

    # BFGS from the result finds nothing lower: a local minimum of the loop objective
    polished = minimize(f, result[free].ravel(), method="BFGS", options={"gtol": 1e-12})
    assert polished.fun >= cost - 1e-9 * max(cost, 1e-12) - 1e-20
    assert report.gradient_norm < 1e-6


def test_closed_arap_of_a_scaled_regular_polygon_is_the_scaled_polygon():
    """Holding two opposite vertices of a regular 16-gon at 1.5x their radius: the only
    zero-cost loop is the 1.5x polygon (every angle and length ratio kept)."""
    n = 16
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    polygon = np.column_stack([np.cos(t), np.sin(t)]) + [3.0, -1.0]
    answer = 1.5 * (polygon - [3.0, -1.0]) + [3.0, -1.0]
    start = polygon.copy()
    fixed = np.array([0, n // 2])
    start[fixed] = answer[fixed]
    result, report = arap(start, polygon, fixed, closed=True, full_output=True)
    assert report.converged and report.cost_end < 1e-20
    np.testing.assert_allclose(result, answer, atol=1e-9)
    # the open objective has no term at the held sample 0 and its neighbour's turn is free
    assert arap_cost(result, polygon, MU, closed=True) < 1e-20


def test_closed_arap_coarse_to_fine_on_a_long_loop():
    from benchmarks.closed_bench import _loop  # the benchmark's loop and edit

    # above MULTILEVEL_SIZE: coarse loop, periodic interpolation, fine loop
    reference, start, fixed = _loop(3200)
    result, report = arap(start, reference, fixed, closed=True, full_output=True)
    assert report.converged
    assert report.cost_end < 0.2 * report.cost_start
    assert report.gradient_norm < 1e-6 * math.sqrt(report.cost_start)


def test_closed_svd_arap_refuses_naming_closed_and_the_method():
    reference = ellipse(10)
    with pytest.raises(InputError, match="arap method 'svd' does not support closed "
                                         r"paths \(closed: true\); use method 'relaxed'"):
        arap(reference, reference, [0], method="svd", closed=True)


@pytest.mark.parametrize("d", [2, 3])
def test_closed_relaxed_fast_lowers_the_loop_objective(d):
    """The paper's approximation on a loop: cost lowered (measured on the slow loop),
    held samples kept; in 2-D (no plane restriction) as low as the exact method."""
    reference = ellipse(40, d, seed=d)
    start, fixed = edited(reference, seed=d)
    result, report = arap(start, reference, fixed, method="relaxed-fast", closed=True,
                          full_output=True)
    np.testing.assert_array_equal(result[fixed], start[fixed])
    cost = loop_cost(result, reference)
    assert report.cost_end == pytest.approx(cost, rel=1e-9)
    assert cost < 0.01 * loop_cost(start, reference)
    if d == 2:
        exact = arap(start, reference, fixed, closed=True, full_output=True)[1].cost_end
        assert exact <= cost <= exact * (1 + 1e-4)


def test_closed_needs_three_samples():
    with pytest.raises(InputError, match="closed path .* at least 3 samples, got 2"):
        arap(np.eye(2), np.eye(2), [0], closed=True)
    with pytest.raises(InputError, match="at least 3 samples, got 2"):
        smooth(np.eye(2), [0], closed=True)
    trajectory = Trajectory(("x", "y"), np.eye(2), None)
    with pytest.raises(ConstraintError, match=r"c.yaml:1: closed: a loop needs at least 3 "
                                              "samples, the trajectory has 2"):
        resolve(read_constraints(io.StringIO("closed: true\n"), "c.yaml"), trajectory)


# ------------------------------------------------------------------ smoothing


def test_closed_smoothing_wraps_the_neighbours():
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    once = smooth(square, [1], 1, closed=True)
    expected = np.array([[0.5, 0.5], [1.0, 0.0], [0.5, 0.5], [0.5, 0.5]])
    np.testing.assert_array_equal(once, expected)
    # open: the endpoints are held
    np.testing.assert_array_equal(smooth(square, [1], 1)[[0, 3]], square[[0, 3]])


# ------------------------------------------------------------------ the pipeline


def loop_trajectory(n=30):
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return Trajectory(("x", "y"), np.column_stack([np.cos(t), np.sin(2 * t)]), None)


def test_closed_reference_without_constraints_is_unchanged_by_the_default_pipeline():
    trajectory = loop_trajectory()
    system = resolve(read_constraints(io.StringIO("closed: true\n"), "c.yaml"), trajectory)
    state = run_pipeline(build_pipeline(), trajectory, system)
    assert [r.stage for r in state.reports] == ["align", "laplace", "arap"]
    np.testing.assert_array_equal(state.points, trajectory.points)


def test_default_pipeline_on_a_loop_keeps_the_closing_segment_shape():
    trajectory = loop_trajectory()
    text = "constraints:\n  - {index: 0, offset: [0.3, 0.2]}\n  - {index: 15, offset: [0, 0]}\n"
    results = {}
    for closed in (False, True):
        system = resolve(read_constraints(io.StringIO(text + f"closed: {str(closed).lower()}\n"),
                                          "c.yaml"), trajectory)
        state = run_pipeline(build_pipeline(), trajectory, system)
        results[closed] = state.points
        assert state.reports[-1].stage == "arap" and state.reports[-1].figures["converged"]
    reference = trajectory.points
    # the loop's own objective is lower for the closed edit than for the open one
    assert (arap_cost(results[True], reference, MU, closed=True)
            < arap_cost(results[False], reference, MU, closed=True))


def test_arap_stage_keeps_a_tolerance_ball_on_a_loop():
    """The arap stage on a loop keeps a tolerance ball (method relaxed, the default)."""
    trajectory = loop_trajectory()
    text = ("constraints:\n  - {index: 0, offset: [0.3, 0.2], tolerance: 0.01}\n"
            "  - {index: 15, offset: [0, 0]}\nclosed: true\n")
    system = resolve(read_constraints(io.StringIO(text), "c.yaml"), trajectory)
    laplace = run_pipeline(build_pipeline(stages=["laplace"]), trajectory, system)
    state = run_pipeline(build_pipeline(stages=["laplace", "arap"]), trajectory, system)
    ball = system.balls[0]
    assert np.linalg.norm(state.points[0] - ball.center) <= ball.radius * (1 + 1e-9)
    np.testing.assert_array_equal(state.points[15], trajectory.points[15])
    reference = trajectory.points
    # the loop moved rigidly onto the ball: eq 21 at its rounding floor
    assert arap_cost(state.points, reference, MU, closed=True) < 1e-20 < arap_cost(
        laplace.points, reference, MU, closed=True)


def test_closed_benchmark_section_tiny():
    from benchmarks.closed_bench import run

    section = run(sizes=(200, 400), repeats=1, retime_n=200)
    cases = [row["case"] for row in section.rows]
    assert cases.count("arap relaxed, closed") == 2 and cases.count("arap relaxed, open") == 2
    assert all(row["iterations"] > 0 for row in section.rows[:4])
    assert [t.passed for t in section.targets][2] is True  # wrap continuity
