"""The Laplacian QP by the exact active-set method (:mod:`laptraj.solvers.active_laplace`).

Checked against independent computations: the factor against the dense
Hessian; the optimum against the banded interior-point method and Clarabel
(objective to 1e-9 relative) on random cases with degenerate rows (regions
and half-spaces one sample apart, active tolerance balls, directions); the
KKT conditions by a finite-difference gradient (stationarity on every free
sample, multipliers non-negative, working rows tight); warm starts against
cold ones; and the obstacle loop against the same loop on the
interior-point method.
"""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

from laptraj.errors import ConstraintError, SolverError
from laptraj.solvers import active_laplace, active_set, qp
from laptraj.solvers import lapack as lapack_module
from laptraj.solvers.constrained import laplace_constrained
from tests.constraint_problems import system_of, wave


def fresh_process_says(code: str) -> list[str]:
    """The words ``code`` prints, run by a new Python process (nothing imported before)."""
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True)
    return done.stdout.split()


def coefficients(n):
    a = np.full(n, 0.5)
    a[0], a[-1] = 0.0, 1.0
    return a, 1.0 - a


def dense_hessian(problem):
    """``2 (L^T L + W) (x) I`` on the free samples, the identity on the held ones."""
    n, d = problem.reference.shape
    L = qp.laplacian_operator(problem.a, problem.b, problem.rows, False).toarray()
    A = L.T @ L
    if len(problem.soft):
        A[problem.soft, problem.soft] += problem.soft_penalties**2
    H = np.kron(2.0 * A, np.eye(d))
    held = np.zeros(n * d, dtype=bool)
    for i in problem.fixed:
        held[i * d:(i + 1) * d] = True
    H[held], H[:, held] = 0.0, 0.0
    H[held, held] = 1.0
    return H, held


def factor_case(n, ends, soft=False):
    """``(problem, base, held, factor)`` on a wave of ``n`` samples: the start held (and
    sample 9 with ``ends="free"``, whose end rows are dropped), two soft targets if ``soft``."""
    P = wave(n)
    a, b = coefficients(n)
    rows = np.ones(n, dtype=bool)
    fixed = np.array([0]) if ends == "keep" else np.array([0, 9])
    if ends == "free":
        rows[0] = rows[-1] = False
    extra = dict(soft=np.array([5, 11]), soft_targets=P[[5, 11]] + 1.0,
                 soft_penalties=np.array([3.0, 0.5])) if soft else {}
    problem = qp.Problem(P, a, b, rows, fixed=fixed, fixed_targets=P[fixed] + 0.5, **extra)
    base = P.copy()
    base[fixed] = problem.fixed_targets
    held = np.zeros(n, dtype=bool)
    held[fixed] = True
    return problem, base, held, active_laplace.LaplacianFactor(problem, base, held)


@pytest.mark.parametrize("ends, soft", [("keep", False), ("keep", True), ("free", False)])
def test_factor_solves_with_the_dense_hessian(ends, soft):
    problem, base, held, factor = factor_case(14, ends, soft)
    n, d = base.shape
    H, held_cols = dense_hessian(problem)
    rng = np.random.default_rng(1)
    v = rng.standard_normal(n * d)
    np.testing.assert_allclose(factor.times(v), H @ v, rtol=1e-12, atol=1e-12)
    # the rounding bound of times: 2 (|L|^T |L| + W) (x) I, at least |H| entrywise
    L = np.abs(qp.laplacian_operator(problem.a, problem.b, problem.rows, False).toarray())
    W = np.zeros(n)
    if soft:
        W[problem.soft] = problem.soft_penalties**2
    B = np.kron(2.0 * (L.T @ L + np.diag(W)), np.eye(d))
    B[held_cols], B[:, held_cols] = 0.0, 0.0
    B[held_cols, held_cols] = 1.0
    np.testing.assert_allclose(factor.times_abs(np.abs(v)), B @ np.abs(v), rtol=1e-12)
    assert np.all(B - np.abs(H) >= -1e-12)
    np.testing.assert_allclose(factor.solve(v), np.linalg.solve(H, v), rtol=1e-9, atol=1e-12)
    # the gradient at the base (finite differences of the objective) and the step
    def value(u):
        return qp.objective(problem, base + u.reshape(n, d))

    h = 1e-6
    grad = np.array([(value(h * e) - value(-h * e)) / (2 * h) for e in np.eye(n * d)])
    grad[held_cols] = 0.0
    np.testing.assert_allclose(factor.grad, grad, atol=1e-6 * np.abs(grad).max())
    np.testing.assert_allclose(factor.step, -np.linalg.solve(H, factor.grad), rtol=1e-9,
                               atol=1e-12)
    # rows through the Green's columns, and a ball's sample columns
    hs = qp.Halfspaces(np.array([3, 6]), np.array([[0.6, 0.8], [0.0, 1.0]]), np.zeros(2),
                       np.array([4, 6]), np.array([0.25, 0.0]))
    r = active_set.halfspace_rows(hs, base, np.repeat(held, d))
    C = np.zeros((2, n * d))
    for k in range(2):
        np.add.at(C[k], r.cols[k], r.vals[k])
    np.testing.assert_allclose(factor.solve_rows(r, np.arange(2)), np.linalg.solve(H, C.T),
                               rtol=1e-9, atol=1e-12)
    E = np.zeros((n * d, d))
    E[3 * d + np.arange(d), np.arange(d)] = 1.0
    np.testing.assert_allclose(factor.unit_columns(3, d), np.linalg.solve(H, E), rtol=1e-9,
                               atol=1e-12)


@pytest.mark.parametrize("ends", ["keep", "free"])
def test_row_columns_match_the_dense_hessian_for_every_kind_of_row(ends):
    """Rows on a held end (one half all zero), on one sample, on a segment, with a zero
    normal component, repeated, and a ball's tangent row: each ``H^-1 c`` against the
    dense solve, computed afresh, from the cache, alone and with others."""
    problem, base, held, factor = factor_case(16, ends)
    n, d = base.shape
    H, _ = dense_hessian(problem)
    hs = qp.Halfspaces(np.array([0, 3, 8, 5, 5, 12]),
                       np.array([[0.6, 0.8], [0.0, 1.0], [-1.0, 0.0], [0.28, -0.96],
                                 [0.28, -0.96], [0.8, 0.6]]),
                       np.zeros(6), np.array([1, 4, 9, 5, 5, 13]),
                       np.array([0.5, 0.25, 0.75, 0.0, 0.0, 1.0]))
    r = active_set.halfspace_rows(hs, base, np.repeat(held, d))
    ball = active_set.pair_rows([7], [7], np.array([[-0.6, -0.8]]), np.zeros((1, d)), [0.0],
                                d, np.repeat(held, d))
    r = r.join(ball)
    C = np.zeros((len(r.rhs), n * d))
    for k in range(len(r.rhs)):
        np.add.at(C[k], r.cols[k], r.vals[k])
    want = np.linalg.solve(H, C.T)
    everything = np.arange(len(r.rhs))
    np.testing.assert_allclose(factor.row_columns(r, everything), want, rtol=1e-9, atol=1e-12)
    for which in ([2], [6, 0], everything, [4, 3, 1]):  # afresh, then from the cache
        np.testing.assert_allclose(factor.solve_rows(r, np.array(which)), want[:, which],
                                   rtol=1e-9, atol=1e-12)
    # a row changed in place (a ball's tangent moved) is solved again, not taken from the cache
    r.vals[6, :d] = [0.0, -1.0]
    C6 = np.zeros(n * d)
    np.add.at(C6, r.cols[6], r.vals[6])
    np.testing.assert_allclose(factor.solve_rows(r, np.array([6]))[:, 0],
                               np.linalg.solve(H, C6), rtol=1e-9, atol=1e-12)
    if ends == "keep":
        assert not np.any(factor._slot[problem.fixed] >= 0)  # no Green's column of a held sample


def random_case(seed, n=40):
    """Held start, a tolerance goal, regions (two one sample apart), bounds, a direction and
    half-spaces on samples and segments (some one sample apart, some active)."""
    rng = np.random.default_rng(seed)
    P = wave(n)
    a, b = coefficients(n)
    from laptraj.constraints.system import Ball, Box, Direction

    goal = P[-1] + [1.0, 2.0]
    balls = (Ball(n - 1, goal, 0.5, "tolerance"),)
    k = int(rng.integers(8, 25))
    regions = (Box(k, P[k] + [0.2, 0.4], P[k] + [0.8, 1.0], "region"),
               Box(k + 1, P[k + 1] + [0.0, 0.3], P[k + 1] + [0.6, 0.9], "region"))
    directions = ((Direction(0, np.array([1.0, 1.0]) / np.sqrt(2.0), "direction"),)
                  if seed % 2 else ())
    bounds = Box(-1, np.array([-1.0, -3.0]), np.array([30.0, 4.0]), "bounds")
    problem = qp.Problem(P, a, b, np.ones(n, dtype=bool), fixed=np.array([0]),
                         fixed_targets=P[:1], balls=balls, regions=regions,
                         directions=directions, bounds=bounds)
    m = 12
    index = np.sort(rng.choice(np.arange(3, n - 4), m, replace=False))
    index[1] = index[0] + 1  # one sample apart
    other = np.where(rng.random(m) < 0.5, index, index + 1)
    t = np.where(other == index, 0.0, rng.uniform(0.1, 0.9, m))
    normals = rng.standard_normal((m, 2)) + [0.0, 2.0]
    normals /= np.linalg.norm(normals, axis=1)[:, None]
    hs = qp.Halfspaces(index, normals, np.zeros(m), other, t)
    lift = np.concatenate([rng.uniform(0.3, 1.0, m // 2), rng.uniform(-0.3, 0.3, m - m // 2)])
    hs.offsets = np.einsum("ij,ij->i", normals, hs.points(P)) + rng.permutation(lift)
    return problem, hs


def check_feasible(problem, hs, X, slack=1e-10):
    gap = np.einsum("ij,ij->i", hs.normals, hs.points(X)) - hs.offsets
    assert gap.min() >= -slack
    for ball in problem.balls:
        assert np.linalg.norm(X[ball.index] - ball.center) <= ball.radius * (1 + 1e-12) + slack
    for box in problem.regions:
        assert np.all(X[box.index] >= box.lo - slack) and np.all(X[box.index] <= box.hi + slack)
    bounds = problem.bounds
    assert np.all(X - bounds.lo >= -slack) and np.all(bounds.hi - X >= -slack)
    for dr in problem.directions:
        w = X[dr.index + 1] - X[dr.index]
        assert np.linalg.norm(w - (w @ dr.unit) * dr.unit) <= 1e-10 * np.linalg.norm(w)
        assert w @ dr.unit > 0
    np.testing.assert_array_equal(X[problem.fixed], problem.fixed_targets)


@pytest.mark.parametrize("seed", range(6))
def test_optimum_is_the_interior_point_methods_and_clarabels(seed):
    pytest.importorskip("clarabel")
    problem, hs = random_case(seed)
    found = active_laplace.solve(problem, hs)
    assert found is not None
    X, info = found
    assert info["solver"] == "active set"
    check_feasible(problem, hs, X)
    value = qp.objective(problem, X)
    for other in (qp.solve, qp.solve_clarabel):
        Y, _ = other(dataclasses_copy(problem), hs)
        assert value == pytest.approx(qp.objective(problem, Y), rel=1e-9)
    assert info["halfspace_duals"].min() >= 0.0
    assert np.any(info["halfspace_duals"] > 0)  # some half-spaces are active


def dataclasses_copy(problem):
    import dataclasses

    return dataclasses.replace(problem)


@pytest.mark.parametrize("seed", range(4))
def test_kkt_conditions_hold_at_the_optimum(seed):
    check_kkt(seed)


def check_kkt(seed) -> bool:
    """Stationarity by central differences of the objective, on every free sample; whether
    the ball is held."""
    problem, hs = random_case(seed)
    n, d = problem.reference.shape
    qpo = active_laplace.LaplacianQP(problem)
    convex = qpo.convex
    rows = active_set.Rows(convex.cols.copy(), convex.vals.copy(), convex.rhs.copy(),
                           convex.equal.copy())
    rows = rows.join(active_set.halfspace_rows(hs, qpo.base, qpo.held))
    balls = [active_set.BallRow(b.row, b.index, b.offset, b.radius) for b in qpo.balls]
    u, work, y = active_set.kkt(qpo.factor, rows, qpo.tol, (), balls)
    X = qpo.base + u.reshape(n, d)
    inequality = ~rows.equal[work]
    assert np.all(y[inequality] >= -1e-9 * np.abs(y).max())
    assert np.abs(rows.values(u)[work] - rows.rhs[work]).max() <= 1e-9
    assert np.all(rows.values(u) - rows.rhs >= -1e-9)
    combo = np.zeros(n * d)
    for k, yk in zip(work, y, strict=True):
        np.add.at(combo, rows.cols[k], yk * rows.vals[k])
    h = 1e-5
    grad = np.zeros(n * d)
    for j in range(n * d):
        E = np.zeros(n * d)
        E[j] = h
        grad[j] = (qp.objective(problem, X + E.reshape(n, d))
                   - qp.objective(problem, X - E.reshape(n, d))) / (2 * h)
    free = ~qpo.held
    np.testing.assert_allclose(grad[free], combo[free], atol=1e-7 * np.abs(grad).max())
    # the goal's tolerance ball: on its sphere with a positive multiplier when it is held
    ball = qpo.balls[0]
    distance = np.linalg.norm(X[-1] - problem.balls[0].center)
    if ball.row in work:
        assert y[work.index(ball.row)] > 0
        assert distance == pytest.approx(0.5, rel=1e-12)
    else:
        assert distance <= 0.5
    return ball.row in work


def test_the_kkt_cases_hold_the_ball_on_its_sphere():
    assert sum(check_kkt(seed) for seed in range(4)) >= 2


def test_warm_start_gives_the_cold_starts_optimum():
    problem, hs = random_case(2)
    cold, info = active_laplace.solve(problem, hs)
    moved = qp.Halfspaces(hs.index, hs.normals, hs.offsets + 0.05, hs.other, hs.t)
    warm, info2 = active_laplace.solve(problem, moved, info["working"])
    again, _ = active_laplace.solve(dataclasses_copy(problem), moved)
    np.testing.assert_allclose(warm, again, rtol=0, atol=1e-10)
    assert len(info2["working"])
    # and a warm start from a useless working set too
    bad = np.concatenate([[2 * 999 + 1, -1, -2], info["working"]])
    other, _ = active_laplace.solve(problem, moved, bad)
    np.testing.assert_allclose(other, again, rtol=0, atol=1e-10)


@pytest.mark.parametrize("seed", range(4))
def test_a_warm_start_far_from_the_optimum_goes_on_unrefined_to_the_same_optimum(seed,
                                                                                  monkeypatch):
    """The working set of other half-spaces (raised by 0.2): the warm
    start's solve violates rows by far more than its refinement would move it, so the method
    goes on from it unrefined (:func:`active_set._far_outside`); the optimum is still the
    cold start's, the interior-point method's and Clarabel's, and its KKT residuals are
    refined (the last solve)."""
    problem, hs = random_case(seed)
    _, info = active_laplace.solve(problem, hs)
    raised = qp.Halfspaces(hs.index, hs.normals, hs.offsets + 0.2, hs.other, hs.t)
    far = []
    real = active_set._far_outside

    def spy(rows, work, u, *threshold):
        far.append(real(rows, work, u, *threshold))
        return far[-1]

    monkeypatch.setattr(active_set, "_far_outside", spy)
    warm, _ = active_laplace.solve(problem, raised, info["working"])
    assert any(far)
    cold, _ = active_laplace.solve(dataclasses_copy(problem), raised)
    np.testing.assert_allclose(warm, cold, rtol=0, atol=1e-10)
    check_feasible(problem, raised, warm)
    value = qp.objective(problem, warm)
    assert value == pytest.approx(qp.objective(problem, qp.solve(dataclasses_copy(problem),
                                                                 raised)[0]), rel=1e-9)
    if importlib.util.find_spec("clarabel") is not None:
        Y, _ = qp.solve_clarabel(dataclasses_copy(problem), raised)
        assert value == pytest.approx(qp.objective(problem, Y), rel=1e-9)


def test_problems_the_active_set_does_not_take_go_to_the_interior_point_method():
    n = 20
    s = np.linspace(0, 2 * np.pi, n, endpoint=False)
    P = np.column_stack([np.cos(s), np.sin(s)])
    from laptraj.constraints.system import Ball

    loop = qp.Problem(P, np.full(n, 0.5), np.full(n, 0.5), np.ones(n, dtype=bool),
                      closed=True, fixed=np.array([0]), fixed_targets=P[:1] + 0.1,
                      balls=(Ball(9, P[9] + 0.5, 0.1, "tolerance"),))
    assert active_laplace.solve(loop) is None
    _, info = qp.solve_laplacian(loop)
    assert info["solver"] == "banded interior point"
    # contradictory half-spaces: the active set gives up, the fallback says why
    problem, _ = random_case(0)
    hs = qp.Halfspaces(np.array([10, 10]), np.array([[0.0, 1.0], [0.0, -1.0]]),
                       np.array([5.0, 5.0]))
    assert active_laplace.solve(problem, hs) is None
    with pytest.raises((ConstraintError, SolverError)):
        qp.solve_laplacian(problem, hs)


OBSTACLES = """\
constraints:
  - {index: 0, position: [0, 0]}
  - {index: -1, position: [20, 0.5], tolerance: 0.3}
  - {index: 12, region: {min: [5, -1], max: [7, 0.2]}}
obstacles:
  - sphere: {center: [10, 0], radius: 2}
  - box: {min: [14, -0.5], max: [15, 1.5]}
clearance: 0.25
"""


def test_obstacle_loop_reaches_the_interior_point_loops_optimum(monkeypatch):
    """Sample 20 at the sphere's exact centre; the same fixed point with either QP method."""
    P = np.column_stack([np.linspace(0.0, 20.0, 41), np.zeros(41)])
    system = system_of(OBSTACLES, P)
    X, figures = laplace_constrained(P, system)
    assert figures["solver"] == "active set" and figures["scp_converged"]
    monkeypatch.setattr(active_laplace, "solve", lambda *args, **kwargs: None)
    Y, reference = laplace_constrained(P, system)
    assert reference["solver"] == "banded interior point" and reference["scp_converged"]
    assert figures["objective"] == pytest.approx(reference["objective"], rel=1e-8)
    np.testing.assert_allclose(X, Y, atol=1e-5)


def test_the_obstacle_edit_loads_lapack_without_the_scipy_linalg_package():
    """The banded LU comes from scipy's compiled LAPACK module, loaded on its own."""
    code = (
        "import io, sys, numpy as np\n"
        "from laptraj import Trajectory, read_constraints, resolve\n"
        "from laptraj.solvers.constrained import laplace_constrained\n"
        "P = np.column_stack([np.linspace(0.0, 20.0, 41), np.zeros(41)])\n"
        f"text = {OBSTACLES!r}\n"
        "system = resolve(read_constraints(io.StringIO(text), 'c.yaml'),\n"
        "                 Trajectory(('x', 'y'), P, None))\n"
        "X, figures = laplace_constrained(P, system)\n"
        "print(figures['solver'], figures['scp_converged'], 'scipy.linalg' in sys.modules)\n")
    assert fresh_process_says(code) == ["active", "set", "True", "False"]
    from scipy.linalg import lapack

    assert lapack_module.lapack().dgbtrs is lapack.dgbtrs


def test_memory_bounds_keep_the_optimum(monkeypatch):
    """Green's columns dropped and recomputed under a small budget: the same optimum; a
    problem above the size limit goes to the interior-point method."""
    problem, hs = random_case(4)
    X, _ = active_laplace.solve(problem, hs)
    monkeypatch.setattr(active_laplace, "GREEN_BUDGET", 6 * len(problem.reference))
    fresh = dataclasses_copy(problem)
    Y, _ = active_laplace.solve(fresh, hs)
    assert fresh.__dict__["_active"].factor.stored <= 6
    np.testing.assert_allclose(Y, X, rtol=0, atol=1e-10)
    monkeypatch.setattr(active_laplace, "MAX_UNKNOWNS", problem.reference.size - 1)
    assert active_laplace.solve(dataclasses_copy(problem), hs) is None
    _, info = qp.solve_laplacian(dataclasses_copy(problem), hs)
    assert info["solver"] == "banded interior point"


def test_lapack_comes_through_scipy_linalg_when_the_module_file_is_not_found(monkeypatch):
    import importlib.machinery
    import sys

    from scipy.linalg import blas, lapack

    for extension in ("_flapack", "_fblas"):
        monkeypatch.delitem(sys.modules, "scipy.linalg." + extension, raising=False)
    monkeypatch.setattr(importlib.machinery, "EXTENSION_SUFFIXES", [".not-a-suffix"])
    assert lapack_module.load(lapack_module._LAPACK) is lapack
    assert lapack_module.load(lapack_module._BLAS) is blas


def test_the_wrappers_loaded_from_file_are_scipys_routines():
    """Loaded without scipy.linalg in a fresh process: the same results as scipy.linalg's."""

    code = (
        "import sys, numpy as np\n"
        "from laptraj.solvers.lapack import blas, lapack\n"
        "band = np.array([[0.0, -1.0, -1.0], [4.0, 4.0, 4.0]])\n"
        "factor, info = lapack().dpbtrf(band)\n"
        "x, info2 = lapack().dpbtrs(factor, np.array([[1.0], [2.0], [3.0]]))\n"
        "y = blas().dsbmv(1, 1.0, band, x[:, 0])\n"
        "print('scipy.linalg' in sys.modules, info, info2, *np.round(y, 12))\n")
    assert fresh_process_says(code) == ["False", "0", "0", "1.0", "2.0", "3.0"]


@pytest.mark.parametrize("command", [True, False])
def test_scipys_openblas_loads_on_one_thread_unless_a_count_is_set(command):
    """In the command's process, loading the wrappers starts no OpenBLAS worker thread
    (a new one spins for about a tenth of a second) and leaves the environment as it
    was; a count set there is kept. A library user's process keeps OpenBLAS's threads."""
    import os
    import subprocess
    import sys

    if not os.path.isdir("/proc/self/task"):
        pytest.skip("counts threads in /proc/self/task")
    code = (
        "import os, numpy\n"
        "def threads():\n"
        "    return len(os.listdir('/proc/self/task'))\n"
        "before = threads()\n"
        "from laptraj.solvers import lapack as module\n"
        f"module.ONE_THREAD = {command}\n"
        "assert module.lapack().dgbtrf\n"
        "print(threads() - before, os.environ.get('OPENBLAS_NUM_THREADS', '-'))\n")
    env = {k: v for k, v in os.environ.items() if k not in lapack_module.THREAD_VARIABLES}

    def says(extra):
        done = subprocess.run([sys.executable, "-c", code], env={**env, **extra},
                              capture_output=True, text=True, check=True)
        return done.stdout.split()

    started, kept = says({})
    assert kept == "-"
    if command:
        assert started == "0"
    elif len(os.sched_getaffinity(0)) >= 2:
        assert int(started) >= 1
    started, kept = says({"OPENBLAS_NUM_THREADS": "2"})
    assert kept == "2"
    if len(os.sched_getaffinity(0)) >= 2:
        assert int(started) >= 1


@pytest.mark.parametrize("seed", range(4))
def test_a_cold_start_prepares_the_most_violated_row_of_each_stretch(seed):
    """The prefetch: the samples of each stretch's most violated row (violated rows'
    samples at most STRETCH_GAP apart form a stretch), found here by plain Python."""
    problem, hs = random_case(seed)
    qpo = active_laplace.LaplacianQP(problem)
    rows = qpo.convex.join(active_set.halfspace_rows(hs, qpo.base, qpo.held))
    slack = rows.values(qpo.factor.step) - rows.rhs
    which = np.argsort(slack, kind="stable")[: int(np.sum(slack < -qpo.tol))]
    samples = []
    for k in which:
        touched = {int(c) // 2 for c, v in zip(rows.cols[k], rows.vals[k], strict=True)
                   if v != 0}
        samples.append(sorted(touched))
    ends = sorted({s for pair in samples for s in pair})
    stretches = [[ends[0]]]
    for s in ends[1:]:
        if s - stretches[-1][-1] > active_laplace.STRETCH_GAP:
            stretches.append([])
        stretches[-1].append(s)
    expected, seen = set(), set()
    for pair in samples:
        stretch = next(i for i, st in enumerate(stretches) if pair[0] in st)
        if stretch not in seen:
            seen.add(stretch)
            expected |= set(pair)
    assert len(stretches) >= 2
    qpo.factor.prefetch(rows, which)
    assert set(np.flatnonzero(qpo.factor._slot >= 0).tolist()) == expected


def test_small_dense_solves_match_numpy_and_refuse_singular_matrices():
    rng = np.random.default_rng(3)
    A = rng.standard_normal((5, 5))
    b = rng.standard_normal(5)
    np.testing.assert_allclose(active_set.solve_small(A, b), np.linalg.solve(A, b),
                               rtol=1e-12, atol=1e-14)
    B = rng.standard_normal((5, 2))
    np.testing.assert_allclose(active_set.solve_small(A, B), np.linalg.solve(A, B),
                               rtol=1e-12, atol=1e-14)
    S = A @ A.T + np.eye(5)
    L = active_set.cholesky_small(S)
    np.testing.assert_allclose(np.tril(L), L)
    np.testing.assert_allclose(L @ L.T, S, rtol=1e-13, atol=1e-13)
    with pytest.raises(np.linalg.LinAlgError):
        active_set.solve_small(np.zeros((2, 2)), np.ones(2))
    with pytest.raises(np.linalg.LinAlgError):
        active_set.cholesky_small(-np.eye(3))


@pytest.mark.parametrize("seed", range(6))
def test_multipliers_judged_before_refinement_give_the_same_optimum(seed, monkeypatch):
    """A working row whose multiplier is clearly negative leaves before the KKT refinement
    (rough_signs): the same optimum, to rounding, as judging every sign after it."""
    problem, hs = random_case(seed)
    X, info = active_laplace.solve(problem, hs)
    monkeypatch.setattr(active_laplace.LaplacianFactor, "rough_signs", False)
    Y, other = active_laplace.solve(dataclasses_copy(problem), hs)
    np.testing.assert_allclose(X, Y, rtol=0, atol=1e-11)
    assert sorted(info["working"]) == sorted(other["working"])


def test_the_wrappers_load_without_running_the_scipy_package():
    """scipy's folder comes from its import spec: its __init__ (and what it imports) is not run."""
    code = ("import sys\n"
            "from laptraj.solvers.lapack import blas, lapack\n"
            "lapack().dgbtrs, blas().dsbmv\n"
            "print('scipy' in sys.modules, 'scipy.linalg' in sys.modules)\n")
    assert fresh_process_says(code) == ["False", "False"]


def random_cases_reach_the_optimum(seeds):
    """The active set's optimum of the random cases is feasible and the interior-point
    method's (objective to 1e-9 relative)."""
    for seed in seeds:
        problem, hs = random_case(seed)
        X, _ = active_laplace.solve(dataclasses_copy(problem), hs)
        check_feasible(problem, hs, X)
        Y, _ = qp.solve(dataclasses_copy(problem), hs)
        assert qp.objective(problem, X) == pytest.approx(qp.objective(problem, Y), rel=1e-9)


def test_rises_that_drop_rows_and_the_kept_columns_give_the_optimum(monkeypatch):
    """The rises' working columns (kept in a room: a row that leaves moves the later ones
    up in place) and the last rise's columns reused by the exact solve: taken on these
    cases, and the optimum is the interior-point method's."""
    taken = {"drop": 0, "kept": 0}
    rise, exact = active_set.raise_row, active_set.held_exactly

    def counted_rise(*args, **kwargs):
        step = rise(*args, **kwargs)
        if step is not None and step[3] > 1:
            taken["drop"] += 1
        return step

    def counted_exact(factor, rows, work, balls, tol, kept=None):
        if kept is not None and kept[0].tolist() == work:
            taken["kept"] += 1
        return exact(factor, rows, work, balls, tol, kept)

    monkeypatch.setattr(active_set, "raise_row", counted_rise)
    monkeypatch.setattr(active_set, "held_exactly", counted_exact)
    random_cases_reach_the_optimum(range(6))
    assert taken["drop"] and taken["kept"]


def test_rises_by_the_bordered_cholesky_factor_give_the_optimum(monkeypatch):
    """Working sets over ``SCHUR_CHOLESKY`` rows solve their Schur complement by its
    Cholesky factor, bordered as rows join and factored again after a row leaves: with the
    threshold at 1 every rise of the random cases takes it (bordered factors and fresh
    ones both used), and the optimum is the interior-point method's."""
    used = {"bordered": 0, "factored": 0}
    schur = active_set._schur_solve

    def counted(S, q, L):
        used["bordered" if L is not None else "factored"] += 1
        return schur(S, q, L)

    monkeypatch.setattr(active_set, "SCHUR_CHOLESKY", 1)
    monkeypatch.setattr(active_set, "_schur_solve", counted)
    random_cases_reach_the_optimum(range(6))
    assert used["bordered"] and used["factored"]


def test_hundreds_of_directions_solve_as_by_dense_lus(monkeypatch):
    """A path held at both ends with every third segment turned to +x (133 direction
    rows, so over ``SCHUR_CHOLESKY``): the bordered Cholesky factor gives the optimum the
    rises by a dense LU of the whole complement give, to 1e-12 of the path's size, and
    every direction is met."""
    n = 400
    t = np.linspace(0.0, 1.0, n)
    points = np.column_stack([10.0 * t, np.sin(6.0 * t)])
    text = "constraints:\n- {index: 0, position: [0, 0]}\n- {index: -1, position: [0, 3]}\n"
    text += "".join(f"- {{index: {i}, direction: [1, 0]}}\n" for i in range(1, n - 1, 3))
    assert text.count("direction") > active_set.SCHUR_CHOLESKY
    system = system_of(text, points)
    factored, figures = laplace_constrained(points, system)
    assert figures["solver"] == "active set"
    monkeypatch.setattr(active_set, "SCHUR_CHOLESKY", 10**9)
    dense, _ = laplace_constrained(points, system)
    assert np.abs(factored - dense).max() <= 1e-12 * np.ptp(dense, axis=0).max()
    steps = factored[2:n:3] - factored[1:n - 1:3]
    # along +x (a step of length 0 meets its direction too: many are, where the path
    # bunches against the held ends)
    assert np.all(steps[:, 0] >= 0.0) and steps[:, 0].max() > 0.0
    assert np.all(np.abs(steps[:, 1]) <= 1e-9 * steps[:, 0] + 1e-15)
