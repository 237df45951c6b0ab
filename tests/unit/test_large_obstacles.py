"""Obstacle edits at large n: the active set serves every size up to its limit.

The size dispatch (:data:`laptraj.solvers.active_laplace.MAX_UNKNOWNS`) is
tested at a size that it is set to force either way: the same LASA edit as
the constraints benchmark (a disc and a box across the recorded path, a
tolerance goal), resampled, solved by the obstacle loop on the active set
and on the banded interior-point method (an independent QP method). Both
must reach the same local optimum (objective to 1e-9 relative, points to
1e-7 of the edit's size); the result is checked for clearance by brute
force (every segment sampled finely, distances by the obstacles' own
formulas) and for local optimality (no small move that keeps every
constraint lowers the objective).
"""

from __future__ import annotations

import io

import numpy as np
import pytest

from laptraj import Trajectory, read_constraints, resolve
from laptraj.pipeline import build_pipeline, run_pipeline
from laptraj.solvers import active_laplace, qp
from laptraj.solvers.constrained import laplace_constrained

N = 1500


def demo(n: int) -> np.ndarray:
    from tests.lasa import lasa_demo

    points, _ = lasa_demo("Angle", 0)
    s = np.linspace(0, len(points) - 1, n)
    return np.column_stack([np.interp(s, np.arange(len(points)), points[:, j])
                            for j in range(2)])


def edit(points: np.ndarray):
    """The constraints benchmark's edit: start held, goal within 0.5 of a move by (1, 2),
    a disc and a box across the path, clearance 0.1."""
    n = len(points)
    goal = points[-1] + [1.0, 2.0]
    c1, c2 = points[3 * n // 10], points[65 * n // 100]
    text = (f"constraints:\n  - {{index: 0, position: {points[0].tolist()!r}}}\n"
            f"  - {{index: -1, position: {goal.tolist()!r}, tolerance: 0.5}}\n"
            f"obstacles:\n  - sphere: {{center: {c1.tolist()!r}, radius: 2.0}}\n"
            f"  - box: {{min: {(c2 - 1).tolist()!r}, max: {(c2 + 1).tolist()!r}}}\n"
            "clearance: 0.1\n")
    traj = Trajectory(("x", "y"), points, None)
    return resolve(read_constraints(io.StringIO(text), "c.yaml"), traj)


@pytest.fixture(scope="module")
def case():
    points = demo(N)
    return points, edit(points)


@pytest.fixture(scope="module")
def solved(case):
    """The edit by the active set, and by the interior-point method (the limit below n d)."""
    points, system = case
    X, figures = laplace_constrained(points, system)
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(active_laplace, "MAX_UNKNOWNS", points.size - 1)
        Y, reference = laplace_constrained(points, system)
    return (X, figures), (Y, reference)


def brute_clearance(X: np.ndarray, obstacles, steps: int = 64) -> float:
    """The smallest distance of any point of any segment, each sampled ``steps`` times."""
    t = np.linspace(0.0, 1.0, steps + 1)[:, None, None]
    along = ((1 - t) * X[:-1] + t * X[1:]).reshape(-1, X.shape[1])
    return min(float(np.min(ob.distance(along))) for ob in obstacles)


def objective(points, system, X):
    from laptraj.solvers.constrained import coefficients

    a, b = coefficients(points, "uniform", False)
    problem = qp.Problem(points, a, b, np.ones(len(points), dtype=bool))
    return qp.objective(problem, X)


def test_the_size_limit_dispatches_at_its_value(case, solved, monkeypatch):
    points, system = case
    (_, figures), (_, reference) = solved
    assert figures["qp_solvers"] == {"active set": figures["scp_iterations"] + 1}
    assert set(reference["qp_solvers"]) == {"banded interior point"}
    monkeypatch.setattr(active_laplace, "MAX_UNKNOWNS", points.size)
    assert laplace_constrained(points, system)[1]["qp_solvers"] == figures["qp_solvers"]


def test_both_methods_reach_the_same_optimum(case, solved):
    points, _ = case
    (X, figures), (Y, reference) = solved
    assert figures["scp_converged"] and reference["scp_converged"]
    assert figures["objective"] == pytest.approx(reference["objective"], rel=1e-9)
    size = float(np.abs(X - points).max())
    assert size > 0.5
    np.testing.assert_allclose(X, Y, rtol=0, atol=1e-7 * size)


def smooth_probe(X, reference, system, rng, trials, move, steps):
    """``(tried, lowered)``: of ``trials`` steps ``X + 1e-5 move(rng)``, those that keep
    0.1 from every obstacle (:func:`brute_clearance` with ``steps``) and the sample in the
    tolerance ball, and of those the ones that lower the objective (relative 1e-12)."""
    ball = system.balls[0]
    base = objective(reference, system, X)
    tried = lowered = 0
    for _ in range(trials):
        trial = X + 1e-5 * move(rng)
        if (brute_clearance(trial, system.obstacles, steps) < 0.1
                or np.linalg.norm(trial[ball.index] - ball.center) > ball.radius):
            continue
        tried += 1
        lowered += objective(reference, system, trial) < base * (1 - 1e-12)
    return tried, lowered


def test_the_result_is_clear_and_locally_optimal(case, solved):
    points, system = case
    X = solved[0][0]
    assert brute_clearance(X, system.obstacles) >= 0.1 * (1 - 1e-9)
    ball = system.balls[0]
    assert float(np.linalg.norm(X[ball.index] - ball.center)) <= ball.radius * (1 + 1e-9)
    np.testing.assert_array_equal(X[0], system.targets[0])
    s = np.linspace(0.0, 1.0, len(points))[:, None]

    def move(rng):  # a smooth random move, zero at the held start
        k = rng.integers(1, 6, size=2)
        out = np.sin(np.pi * k * s) * rng.standard_normal(2) + s * rng.standard_normal(2)
        out[0] = 0.0
        return out

    tried, lowered = smooth_probe(X, points, system, np.random.default_rng(3), 40, move, 8)
    assert tried >= 5
    assert lowered == 0


def test_a_ball_whose_contacts_slide_stays_on_the_active_set():
    """The 3-D lift of the edit (z = 4 sin, three spheres across the path, n = 3000): the
    tolerance ball's tangent takes more than six rounds in one QP (the limit before, which
    sent that QP to the interior-point method); every QP is now solved by the active set,
    to a clear local optimum (no small move that keeps every constraint lowers it)."""
    flat = demo(3000)
    n = len(flat)
    points = np.column_stack([flat, 4.0 * np.sin(np.linspace(0.0, np.pi, n))])
    goal = points[-1] + [1.0, 2.0, 0.0]
    spheres = "".join(f"  - sphere: {{center: {points[k * n // 100].tolist()!r}, radius: 2.0}}\n"
                      for k in (25, 50, 75))
    text = (f"constraints:\n  - {{index: 0, position: {points[0].tolist()!r}}}\n"
            f"  - {{index: -1, position: {goal.tolist()!r}, tolerance: 0.5}}\n"
            f"obstacles:\n{spheres}clearance: 0.1\n")
    traj = Trajectory(("x", "y", "z"), points, None)
    system = resolve(read_constraints(io.StringIO(text), "c.yaml"), traj)
    pipeline = build_pipeline(stages=["align", "laplace"])
    state = run_pipeline(pipeline, traj, system)
    figures = state.reports[-1].figures
    assert figures["scp_converged"]
    assert figures["qp_solvers"] == {"active set": figures["scp_iterations"] + 1}
    X = state.points
    assert brute_clearance(X, system.obstacles, 16) >= 0.1 * (1 - 1e-9)
    ball = system.balls[0]
    assert float(np.linalg.norm(X[ball.index] - ball.center)) <= ball.radius * (1 + 1e-9)
    aligned = state.reference                # (laplace edits the aligned reference)
    base = objective(aligned, system, X)
    assert base == pytest.approx(figures["objective"], rel=1e-9)
    s = np.linspace(0.0, 1.0, n)[:, None]

    def move(rng):  # a smooth random move, zero at the held start and at the ball's sample
        k = rng.integers(1, 6, size=3)
        out = np.sin(np.pi * k * s) * rng.standard_normal(3)
        out[[0, -1]] = 0.0
        return out

    tried, lowered = smooth_probe(X, aligned, system, np.random.default_rng(5), 60, move, 16)
    assert tried >= 5
    assert lowered == 0
