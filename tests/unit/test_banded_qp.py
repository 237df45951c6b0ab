"""The banded interior-point method of :mod:`laptraj.solvers.banded_qp`.

Checked against Clarabel (:func:`laptraj.solvers.qp.solve_clarabel`) on
random convex cases with every row kind, open and closed, for the Laplacian
and a least-squares objective; and against an independent dense KKT solve
(numpy): with the active rows of the banded optimum taken as equalities,
the dense equality-constrained QP must give the same point, non-negative
multipliers and no violated inactive row (which certifies the optimum by
the KKT conditions).
"""

from __future__ import annotations

import numpy as np
import pytest

from laptraj import ConstraintError
from laptraj.constraints.system import Ball, Box, Direction
from laptraj.solvers import banded_qp, qp

pytest.importorskip("clarabel", reason="clarabel is the oracle here (the 'test' extra)")


def wave(n=40, d=2, seed=0):
    rng = np.random.default_rng(seed)
    s = np.linspace(0.0, 1.0, n)
    cols = [20.0 * s, 3.0 * np.sin(5.0 * s)] + [np.cos(3 * s) for _ in range(d - 2)]
    return np.column_stack(cols) + 0.01 * rng.standard_normal((n, d))


def laplacian(n, closed):
    a = np.full(n, 0.5)
    if not closed:
        a[0], a[-1] = 0.0, 1.0
    return a, 1.0 - a


def random_halfspaces(P, rng, count, push=0.5, segments=True):
    """Rows on random samples (and segments) that cut ``push`` into the reference."""
    n, d = P.shape
    idx = rng.choice(n - 1, size=count, replace=False)
    normals = rng.standard_normal((count, d))
    normals /= np.linalg.norm(normals, axis=1)[:, None]
    other = idx + 1 if segments else idx.copy()
    t = rng.uniform(0, 1, count) if segments else np.zeros(count)
    hs = qp.Halfspaces(idx, normals, np.zeros(count), other, t)
    hs.offsets = np.einsum("ij,ij->i", normals, hs.points(P)) + push * rng.uniform(-1, 1, count)
    return hs


def every_kind(P, closed, seed, with_direction=True):
    """A problem with held samples, a ball, a region, bounds and a direction.

    Equality rows (the direction's) take the augmented LU; without them the
    normal equations' Cholesky is used on these small cases.
    """
    rng = np.random.default_rng(seed)
    n, d = P.shape
    a, b = laplacian(n, closed)
    fixed = np.array([0])
    ball = Ball(n - 1, P[-1] + rng.uniform(0.5, 1.0, d), 0.3, "ball")
    region = Box(n // 2, P[n // 2] + 0.2, P[n // 2] + 0.6, "region")
    lo, hi = P.min(axis=0) - 1.0, P.max(axis=0) + 1.5
    lo[1] += 1.1  # cuts into the lowest stretch of the wave
    bounds = Box(-1, lo, hi, "bounds")
    u = P[4] - P[3] + rng.normal(0, 0.05, d)
    direction = Direction(3, u / np.linalg.norm(u), "direction")
    return qp.Problem(P, a, b, np.ones(n, dtype=bool), closed=closed, fixed=fixed,
                      fixed_targets=P[fixed] + 0.3, balls=(ball,), regions=(region,),
                      directions=(direction,) if with_direction else (), bounds=bounds)


def objective_of(problem, X, ls=None):
    return qp.objective(problem, X) if ls is None else ls.value(X - problem.reference)


@pytest.mark.parametrize("direction", [True, False])
@pytest.mark.parametrize("closed", [False, True])
@pytest.mark.parametrize("seed", [1, 2, 3])
@pytest.mark.parametrize("d", [2, 3])
def test_every_row_kind_matches_clarabel(closed, seed, d, direction):
    P = wave(30, d, seed)
    problem = every_kind(P, closed, seed, direction)
    assert banded_qp.build(problem).qp.normal
    assert len(banded_qp.build(problem).qp.E) == (d - 1 if direction else 0)
    hs = random_halfspaces(P, np.random.default_rng(seed + 10), 8)
    X, info = banded_qp.solve(problem, hs)
    Y, _ = qp.solve_clarabel(problem, hs)
    assert info["status"] == "Solved"
    fx, fy = objective_of(problem, X), objective_of(problem, Y)
    assert fx == pytest.approx(fy, rel=1e-7)
    assert fx > 1e-5  # the constraints move the path
    gap = np.einsum("ij,ij->i", hs.normals, hs.points(X)) - hs.offsets
    assert gap.min() >= -1e-8
    assert np.linalg.norm(X[-1] - problem.balls[0].center) <= 0.3 + 1e-8


def banded_jacobian(n, d, rng, closed=False):
    """Rows touching three consecutive samples (wrapped on a loop), as relaxed ARAP's."""
    import scipy.sparse as sp

    rows, cols, vals = [], [], []
    count = n if closed else n - 2
    for t in range(count):
        samples = np.arange(t, t + 3) % n
        c = (samples[:, None] * d + np.arange(d)).ravel()
        for k in range(2):
            rows += [2 * t + k] * len(c)
            cols += list(c)
            vals += list(rng.standard_normal(len(c)))
    return sp.csr_matrix((vals, (rows, cols)), shape=(2 * count, n * d))


@pytest.mark.parametrize("closed", [False, True])
def test_least_squares_objective_matches_clarabel(closed):
    P = wave(30)
    n, d = P.shape
    rng = np.random.default_rng(5)
    J = banded_jacobian(n, d, rng, closed)
    ls = qp.LeastSquares(J, rng.standard_normal(J.shape[0]), rng.uniform(0.1, 1, n * d), 1.0)
    problem = every_kind(P, False, 4)
    hs = random_halfspaces(P, rng, 6)
    X, info = banded_qp.solve(problem, hs, least_squares=ls)
    Y, _ = qp.solve_clarabel(problem, hs, least_squares=ls)
    assert info["status"] == "Solved"
    assert ls.value(X - P) == pytest.approx(ls.value(Y - P), rel=1e-7)


def dense_kkt(problem, hs, active_rows):
    """The equality-constrained QP with ``active_rows`` of ``hs`` as equalities, dense.

    Returns the points and the multipliers of the active rows
    (``grad F = sum lambda_k grad row_k``).
    """
    P = problem.reference
    n, d = P.shape
    L = qp.laplacian_operator(problem.a, problem.b, problem.rows, problem.closed).toarray()
    H = 2.0 * np.kron(L.T @ L, np.eye(d))
    free = np.ones(n * d, dtype=bool)
    free[(problem.fixed[:, None] * d + np.arange(d)).ravel()] = False
    u_fixed = np.zeros(n * d)
    u_fixed[~free] = (problem.fixed_targets - P[problem.fixed]).ravel()
    A = np.zeros((len(active_rows), n * d))
    for r, k in enumerate(active_rows):
        A[r, hs.index[k] * d + np.arange(d)] += (1 - hs.t[k]) * hs.normals[k]
        A[r, hs.other[k] * d + np.arange(d)] += hs.t[k] * hs.normals[k]
    b = hs.offsets[active_rows] - np.einsum("ij,ij->i", hs.normals[active_rows],
                                            hs.points(P)[active_rows])
    Hf, Af = H[np.ix_(free, free)], A[:, free]
    held = u_fixed[~free]
    rhs = np.concatenate([-H[np.ix_(free, ~free)] @ held, b - A[:, ~free] @ held])
    K = np.block([[Hf, -Af.T], [Af, np.zeros((len(b), len(b)))]])
    sol = np.linalg.solve(K, rhs)
    u = u_fixed.copy()
    u[free] = sol[: int(free.sum())]
    return P + u.reshape(n, d), sol[int(free.sum()):]


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_halfspace_optimum_is_certified_by_a_dense_kkt_solve(seed):
    P = wave(25, 2, seed)
    n = len(P)
    a, b = laplacian(n, False)
    fixed = np.array([0, n - 1])
    problem = qp.Problem(P, a, b, np.ones(n, dtype=bool), fixed=fixed,
                         fixed_targets=P[fixed] + [0.0, 1.0])
    hs = random_halfspaces(P, np.random.default_rng(seed), 10)
    X, info = banded_qp.solve(problem, hs)
    gap = np.einsum("ij,ij->i", hs.normals, hs.points(X)) - hs.offsets
    active = np.flatnonzero(gap < 1e-6)
    assert len(active)
    Z, lam = dense_kkt(problem, hs, active)
    np.testing.assert_allclose(X, Z, atol=1e-8 * np.ptp(P))
    assert lam.min() >= -1e-8 * max(lam.max(), 1.0)
    gap_dense = np.einsum("ij,ij->i", hs.normals, hs.points(Z)) - hs.offsets
    assert gap_dense.min() >= -1e-10
    np.testing.assert_allclose(info["halfspace_duals"][active], lam, rtol=1e-5,
                               atol=1e-7 * lam.max())


def test_degenerate_rows_redundant_weakly_active_and_a_zero_ball():
    P = wave(30)
    n = len(P)
    a, b = laplacian(n, False)
    fixed = np.array([0])
    base = qp.Problem(P, a, b, np.ones(n, dtype=bool), fixed=fixed, fixed_targets=P[:1] + 0.2)
    X0, _ = banded_qp.solve(base)  # the translated path: objective 0
    # a row through the unconstrained optimum (active, zero multiplier), twice over
    normal = np.array([0.6, 0.8])
    off = float(normal @ X0[10])
    hs = qp.Halfspaces(np.array([10, 10, 12]), np.tile(normal, (3, 1)),
                       np.array([off, off, float(normal @ X0[12]) - 1.0]),
                       np.array([10, 10, 12]), np.zeros(3))
    # a zero ball and two identical directions (redundant equality rows)
    u = (X0[5] - X0[4]) / np.linalg.norm(X0[5] - X0[4])
    problem = qp.Problem(P, a, b, np.ones(n, dtype=bool), fixed=fixed, fixed_targets=P[:1] + 0.2,
                         balls=(Ball(n - 1, X0[-1] + [0.5, 0.0], 0.0, "b"),),
                         directions=(Direction(4, u, "d"), Direction(4, u, "d")))
    X, info = banded_qp.solve(problem, hs)
    Y, _ = qp.solve_clarabel(problem, hs)
    assert info["status"] == "Solved"
    np.testing.assert_allclose(X[-1], X0[-1] + [0.5, 0.0], atol=1e-9)
    assert objective_of(problem, X) == pytest.approx(objective_of(problem, Y), rel=1e-7)


def test_infeasible_constraints_are_the_usual_error():
    P = wave(20)
    n = len(P)
    a, b = laplacian(n, False)
    problem = qp.Problem(P, a, b, np.ones(n, dtype=bool), fixed=np.array([0]),
                         fixed_targets=P[:1],
                         balls=(Ball(1, P[0] + [5.0, 0.0], 0.1, "b"),),
                         regions=(Box(1, P[0] - 1.0, P[0] + 1.0, "r"),))
    with pytest.raises(ConstraintError, match="cannot all be met at once"):
        qp.solve(problem)


@pytest.mark.parametrize("closed", [False, True])
def test_laplacian_operator_matches_the_sparse_matrix(closed):
    rng = np.random.default_rng(0)
    n = 9
    a = rng.uniform(0, 1, n)
    rows = np.ones(n, dtype=bool)
    rows[[0, 4]] = False
    X = rng.standard_normal((n, 3))
    dense = qp._laplacian_sparse(a, 1 - a, rows, closed).toarray()
    L = qp.laplacian_operator(a, 1 - a, rows, closed)
    np.testing.assert_allclose(L @ X, dense @ X, atol=1e-15)
    np.testing.assert_array_equal(L.toarray(), dense)
