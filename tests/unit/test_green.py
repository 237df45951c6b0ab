"""Solves with ``A = L_F^T L_F`` by tridiagonal rows (:mod:`laptraj.solvers.green`).

Checked against the dense inverse of ``A`` built from the Laplacian's
dense matrix (numpy), for several patterns of held samples and weights;
the active set's factor on this path (its size threshold lowered to force
it) against the banded augmented factor (its Green's columns, its solves
and the optimum of random QPs); and where it must decline.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from laptraj.solvers import active_laplace, green, qp
from tests.unit.test_active_laplace import random_case


def laplacian(n, rng):
    """Row coefficients with a_0 = 0, b_{n-1} = 0 (end rows one-sided), a + b = 1 inside."""
    a = rng.uniform(0.2, 0.8, n)
    a[0], a[-1] = 0.0, 1.0
    b = 1.0 - a
    b[-1] = 0.0
    return a, b


def dense_a(a, b, held):
    n = len(a)
    L = np.eye(n) - np.diag(a[1:], -1) - np.diag(b[:-1], 1)
    F = np.flatnonzero(~held)
    LF = L[:, F]
    return LF.T @ LF, F


@pytest.mark.parametrize("pattern", [[0], [0, 29], [11], [0, 14, 15], [3, 20, 27], [29]])
def test_solves_match_the_dense_inverse(pattern):
    rng = np.random.default_rng(len(pattern))
    n = 30
    a, b = laplacian(n, rng)
    held = np.zeros(n, dtype=bool)
    held[pattern] = True
    tri = green.Tridiagonal(a, b, held)
    A, F = dense_a(a, b, held)
    np.testing.assert_array_equal(tri.free, F)
    C = rng.standard_normal((len(F), 3))
    np.testing.assert_allclose(tri.solve(C), np.linalg.solve(A, C), rtol=1e-9, atol=1e-12)


def factor(problem, monkeypatch, threshold):
    monkeypatch.setattr(active_laplace, "TRIDIAGONAL_FROM", threshold)
    n = len(problem.reference)
    held = np.zeros(n, dtype=bool)
    held[problem.fixed] = True
    base = problem.reference.copy()
    base[problem.fixed] = problem.fixed_targets
    return active_laplace.LaplacianFactor(problem, base, held)


def test_the_factor_takes_the_same_columns_either_way(monkeypatch):
    problem, _ = random_case(1)
    fast = factor(problem, monkeypatch, 0)
    slow = factor(problem, monkeypatch, 10**9)
    assert fast.tri is not None and slow.tri is None
    samples = np.array([1, 7, 8, 20, 39])
    np.testing.assert_allclose(fast.green_rows(samples), slow.green_rows(samples), rtol=1e-10,
                               atol=1e-10 * float(np.abs(slow.green_rows(samples)).max()))
    rng = np.random.default_rng(2)
    R = rng.standard_normal((problem.reference.size, 3))
    np.testing.assert_allclose(fast.solve_many(R), slow.solve_many(R), rtol=1e-10,
                               atol=1e-10 * float(np.abs(slow.solve_many(R)).max()))


@pytest.mark.parametrize("seed", range(4))
def test_the_active_set_reaches_the_same_optimum(seed, monkeypatch):
    problem, hs = random_case(seed)
    X, _ = active_laplace.solve(dataclasses.replace(problem), hs)
    monkeypatch.setattr(active_laplace, "TRIDIAGONAL_FROM", 0)
    fresh = dataclasses.replace(problem)
    Y, info = active_laplace.solve(fresh, hs)
    assert fresh.__dict__["_active"].factor.tri is not None
    assert qp.objective(problem, Y) == pytest.approx(qp.objective(problem, X), rel=1e-12)
    size = float(np.abs(X - problem.reference).max())
    np.testing.assert_allclose(Y, X, rtol=0, atol=1e-10 * size)


def test_it_declines_what_it_does_not_solve():
    rng = np.random.default_rng(0)
    n = 30
    a, b = laplacian(n, rng)
    held = np.zeros(n, dtype=bool)
    held[0] = True
    rows = np.ones(n, dtype=bool)
    w = np.zeros(n)
    exact = green.Tridiagonal(a, b, held)

    def check(sample):
        unit = np.zeros((len(exact.free), 1))
        unit[exact.place[sample], 0] = 1.0
        out = np.zeros(n)
        out[exact.free] = exact.solve(unit)[:, 0]
        return out

    assert green.build(a, b, rows, held, w, check) is not None
    ends_free = rows.copy()
    ends_free[[0, -1]] = False
    soft = w.copy()
    soft[5] = 1.0
    many = np.zeros(n, dtype=bool)
    many[: green.MAX_HELD + 2] = True
    for args in ((a, b, ends_free, held, w), (a, b, rows, held, soft),
                 (a, b, rows, np.zeros(n, dtype=bool), w), (a, b, rows, many, w)):
        assert green.build(*args, check) is None
    # a check that disagrees (another matrix's column) is declined too
    assert green.build(a, b, rows, held, w, lambda s: 2.0 * check(s)) is None
