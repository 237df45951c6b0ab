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


def held_on(n, samples):
    """The mask of ``n`` samples, True on ``samples``."""
    held = np.zeros(n, dtype=bool)
    held[samples] = True
    return held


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
    held = held_on(n, pattern)
    tri = green.Tridiagonal(a, b, held)
    A, F = dense_a(a, b, held)
    np.testing.assert_array_equal(tri.free, F)
    C = rng.standard_normal((len(F), 3))
    np.testing.assert_allclose(tri.solve(C), np.linalg.solve(A, C), rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("spread, trend, symmetric", [(0.0, 0.0, True), (0.02, 0.0, True),
                                                     (0.05, 0.25, False)])
@pytest.mark.parametrize("pattern", [[0, 29], [0, 14, 15], [3, 20, 27]])
def test_the_symmetric_scaling_where_it_applies_and_the_pivoted_lu_elsewhere(
        pattern, spread, trend, symmetric):
    """Coefficients near 1/2 take ``T``'s symmetric scaling (``dpttrs``), widely varying
    ones (a scaling beyond ``SCALING``) the pivoted LU; both match the dense inverse."""
    rng = np.random.default_rng(7)
    n = 30
    a = 0.5 + rng.uniform(-spread, spread, n) + np.linspace(-trend, trend, n)
    a[0], a[-1] = 0.0, 1.0
    b = 1.0 - a
    b[-1] = 0.0
    held = held_on(n, pattern)
    tri = green.Tridiagonal(a, b, held)
    assert (tri._sym is not None) is symmetric
    A, F = dense_a(a, b, held)
    C = rng.standard_normal((len(F), 2))
    np.testing.assert_allclose(tri.solve(C), np.linalg.solve(A, C), rtol=1e-8, atol=1e-12)


def factor(problem, monkeypatch, threshold, checked=True):
    monkeypatch.setattr(active_laplace, "TRIDIAGONAL_FROM", threshold)
    monkeypatch.setattr(active_laplace, "CHECKED_TRIDIAGONAL", checked)
    n = len(problem.reference)
    held = held_on(n, problem.fixed)
    base = problem.reference.copy()
    base[problem.fixed] = problem.fixed_targets
    return active_laplace.LaplacianFactor(problem, base, held)


@pytest.mark.parametrize("checked", [False, True])
def test_the_factor_takes_the_same_columns_either_way(monkeypatch, checked):
    # checked: below TRIDIAGONAL_FROM, the tridiagonal rows checked by their backward
    # error (no augmented LU); else checked against the augmented factor's column
    problem, _ = random_case(1)
    fast = factor(problem, monkeypatch, 10**9 if checked else 0, checked)
    slow = factor(problem, monkeypatch, 10**9, checked=False)
    assert fast.tri is not None and slow.tri is None
    assert (fast.lu is None) and (slow.lu is not None)
    samples = np.array([1, 7, 8, 20, 39])
    np.testing.assert_allclose(fast.green_rows(samples), slow.green_rows(samples), rtol=1e-10,
                               atol=1e-10 * float(np.abs(slow.green_rows(samples)).max()))
    rng = np.random.default_rng(2)
    R = rng.standard_normal((problem.reference.size, 3))
    np.testing.assert_allclose(fast.solve_many(R), slow.solve_many(R), rtol=1e-10,
                               atol=1e-10 * float(np.abs(slow.solve_many(R)).max()))
    if checked:
        assert fast.semiseparable() is None  # (OnSamples only from TRIDIAGONAL_FROM on)


def test_a_soft_target_keeps_the_augmented_factor(monkeypatch):
    problem, _ = random_case(1)
    soft = dataclasses.replace(problem, soft=np.array([5]),
                               soft_targets=problem.reference[[5]] + 0.1,
                               soft_penalties=np.array([2.0]))
    assert factor(soft, monkeypatch, 10**9).tri is None


@pytest.mark.parametrize("seed", range(4))
def test_the_checked_tridiagonal_reaches_the_augmented_optimum(seed, monkeypatch):
    problem, hs = random_case(seed)
    monkeypatch.setattr(active_laplace, "CHECKED_TRIDIAGONAL", False)
    X, slow = active_laplace.solve(dataclasses.replace(problem), hs)
    monkeypatch.setattr(active_laplace, "CHECKED_TRIDIAGONAL", True)
    fresh = dataclasses.replace(problem)
    Y, fast = active_laplace.solve(fresh, hs)
    assert fresh.__dict__["_active"].factor.tri is not None
    assert sorted(fast["working"]) == sorted(slow["working"])
    assert qp.objective(problem, Y) == pytest.approx(qp.objective(problem, X), rel=1e-12)
    size = float(np.abs(X - problem.reference).max())
    np.testing.assert_allclose(Y, X, rtol=0, atol=1e-10 * size)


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
    held = held_on(n, [0])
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
    assert green.build(a, b, rows, held, w) is not None   # checked by its backward error
    assert exact.backward_error() < 1e-14
    ends_free = rows.copy()
    ends_free[[0, -1]] = False
    soft = w.copy()
    soft[5] = 1.0
    many = np.zeros(n, dtype=bool)
    many[: green.MAX_HELD + 2] = True
    for args in ((a, b, ends_free, held, w), (a, b, rows, held, soft),
                 (a, b, rows, np.zeros(n, dtype=bool), w), (a, b, rows, many, w)):
        assert green.build(*args, check) is None
        assert green.build(*args) is None
    # a check that disagrees (another matrix's column) is declined too
    assert green.build(a, b, rows, held, w, lambda s: 2.0 * check(s)) is None


def _thomas(lower, diag, upper, R):
    """``T X = R`` in extended precision (np.longdouble), no pivoting (``T`` an M-matrix)."""
    m = len(diag)
    c = np.zeros(m, np.longdouble)
    X = np.array(R, np.longdouble)
    d = np.array(diag, np.longdouble)
    lo, up = np.array(lower, np.longdouble), np.array(upper, np.longdouble)
    c[0] = d[0]
    for r in range(1, m):
        f = lo[r - 1] / c[r - 1]
        c[r] = d[r] - f * up[r - 1]
        X[r] -= f * X[r - 1]
    X[-1] /= c[-1]
    for r in range(m - 2, -1, -1):
        X[r] = (X[r] - up[r] * X[r + 1]) / c[r]
    return X


def _extended_green(a, b, held, sources):
    """``A^-1 e_s`` on the free samples for free samples ``sources``, in extended precision:
    ``B^-1 = T^-1 T^-T`` by two solves and Woodbury's formula, as the module does."""
    n = len(a)
    F = np.flatnonzero(~held)
    near = np.diff(F) == 1
    lower = np.where(near, -a[F[1:]], 0.0)
    upper = np.where(near, -b[F[:-1]], 0.0)
    ones = np.ones(len(F))

    def b_inverse(V):
        return _thomas(lower, ones, upper, _thomas(upper, ones, lower, V))

    place = np.full(n, -1)
    place[F] = np.arange(len(F))
    H = np.flatnonzero(held)
    U = np.zeros((len(F), len(H)), np.longdouble)
    for k, h in enumerate(H):
        for j, coef in ((h - 1, a[h]), (h + 1, b[h])):
            if 0 <= j < n and not held[j]:
                U[place[j], k] = -coef
    E = np.zeros((len(F), len(sources)), np.longdouble)
    E[place[sources], np.arange(len(sources))] = 1
    Z = b_inverse(E)
    if len(H):
        Y = b_inverse(U)
        S = np.eye(len(H), dtype=np.longdouble) + U.T @ Y
        # S is at most 2 x 2 here: its inverse by the adjugate, in extended precision
        inv = np.array([[1 / S[0, 0]]]) if len(H) == 1 else np.array(
            [[S[1, 1], -S[0, 1]], [-S[1, 0], S[0, 0]]]) / (S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0])
        Z = Z - Y @ (inv @ (U.T @ Z))
    return Z


def scale_laplacian(n, rng):
    """The scale-dependent weights of a path with random segment lengths (0.2 to 5):
    ``a_i = l_i / (l_{i-1} + l_i)``, as :func:`laptraj.solvers.laplace.coefficients_from_edges`
    gives them (independent random ``a_i`` would make the harmonic functions grow
    exponentially, which no path's weights do)."""
    lengths = np.exp(rng.uniform(np.log(0.2), np.log(5.0), n - 1))
    a = np.zeros(n)
    a[1:-1] = lengths[1:] / (lengths[:-1] + lengths[1:])
    a[-1] = 1.0
    b = 1.0 - a
    b[-1] = 0.0
    return a, b


@pytest.mark.parametrize("pattern", [[0], [0, 2999], [1500, 1501], [0, 1000]])
def test_entries_match_an_extended_precision_solve(pattern):
    """The semiseparable entries against the same operator solved in long double (n = 3000:
    ``cond(A)`` about 1e13, where a float64 solve keeps only a few digits)."""
    rng = np.random.default_rng(7)
    n = 3000
    a, b = scale_laplacian(n, rng)
    held = held_on(n, pattern)
    tri = green.Tridiagonal(a, b, held)
    semi = green.Semiseparable.of(tri)
    assert semi is not None
    sources = tri.free[[0, 1, 700, len(tri.free) // 2, -2, -1]]
    exact = _extended_green(a, b, held, sources)
    mine = semi.entries(np.arange(len(tri.free)), tri.place[sources])
    size = np.abs(exact).max(axis=0).astype(float)
    error = np.abs(mine - exact.astype(float)).max(axis=0) / size
    # Next to a held sample the column is small against B^-1's (the Woodbury correction
    # cancels most of it, in any float64 form: Tridiagonal.solve's two solves lose as much).
    near = np.min(np.abs(sources[:, None] - np.array(pattern)[None, :]), axis=1) <= 2
    assert float(error[~near].max()) < 1e-10
    assert float(error.max()) < 1e-6
    unit = np.zeros((len(tri.free), len(sources)))
    unit[tri.place[sources], np.arange(len(sources))] = 1.0
    solved = np.abs(tri.solve(unit) - exact.astype(float)).max(axis=0) / size
    assert float(error[near].max(initial=0.0)) <= 20.0 * float(solved[near].max(initial=1e-300))


def test_entries_decline_a_generator_that_is_not_positive():
    rng = np.random.default_rng(0)
    a, b = laplacian(30, rng)
    held = np.zeros(30, dtype=bool)
    held[0] = True
    a[10], b[10] = -0.5, 1.5     # not an M-matrix: a row with a negative weight
    tri = green.Tridiagonal(a, b, held)
    assert green.Semiseparable.of(tri) is None


@pytest.mark.parametrize("seed", range(4))
def test_the_active_set_on_the_touched_samples_reaches_the_same_optimum(seed, monkeypatch):
    """Without bounds the rows touch a few samples: the active set runs on those
    (active_laplace.OnSamples, the Green's entries of Semiseparable) and refines on the
    whole path; the same optimum and working set as the banded augmented factor's."""
    problem, hs = random_case(seed, n=60)
    problem = dataclasses.replace(problem, bounds=None)
    X, slow = active_laplace.solve(dataclasses.replace(problem), hs)
    seen = []
    original = active_laplace.OnSamples.__init__

    def record(self, full, semi, samples):
        seen.append(len(samples))
        original(self, full, semi, samples)

    monkeypatch.setattr(active_laplace.OnSamples, "__init__", record)
    monkeypatch.setattr(active_laplace, "TRIDIAGONAL_FROM", 0)
    Y, fast = active_laplace.solve(dataclasses.replace(problem), hs)
    assert seen and seen[0] < 60
    assert sorted(fast["working"]) == sorted(slow["working"])
    assert qp.objective(problem, Y) == pytest.approx(qp.objective(problem, X), rel=1e-12)
    size = float(np.abs(X - problem.reference).max())
    np.testing.assert_allclose(Y, X, rtol=0, atol=1e-10 * size)


def test_kept_columns_stay_within_their_budget():
    kept = active_laplace.Columns(10)
    for key in range(4):
        kept.put(key, np.full(4, float(key)))
        kept.trim(1)
    assert list(kept) == [2, 3] and kept.held == 8
    kept.take([2])                       # 2 is now the most recently used
    kept.put(9, np.zeros(4))
    kept.trim(1)
    assert list(kept) == [2, 9] and kept.held == 8
    kept.put(5, np.zeros(30))            # larger than the budget: the call's own column stays
    kept.trim(1)
    assert list(kept) == [5] and kept.held == 30


@pytest.mark.parametrize("pattern", [[0], [0, 29], [3, 20, 27], [14, 15]])
def test_entries_at_fixed_targets_are_the_entries(pattern):
    rng = np.random.default_rng(3)
    a, b = scale_laplacian(30, rng)
    held = np.zeros(30, dtype=bool)
    held[pattern] = True
    semi = green.Semiseparable.of(green.Tridiagonal(a, b, held))
    m = int(np.count_nonzero(~held))
    targets = np.sort(rng.choice(m, 11, replace=False))
    sources = np.array([0, targets[3], targets[3] + 1, m - 1])
    np.testing.assert_allclose(semi.on(targets).columns(sources),
                               semi.entries(targets, sources), rtol=1e-13, atol=0)


@pytest.mark.parametrize("pattern", [[0], [29], [11], [0, 29]])
def test_the_correction_and_the_stored_columns_are_the_woodbury_formulas(pattern):
    """One held sample's in-place correction gives the formula's numbers bit for bit, and
    the factor's stored Green's columns are its solve's columns, zero on the held samples."""
    rng = np.random.default_rng(7)
    n = 30
    a, b = laplacian(n, rng)
    held = held_on(n, pattern)
    tri = green.Tridiagonal(a, b, held)
    for k in (1, 2, 5):
        C = rng.standard_normal((len(tri.free), k))
        Z = tri._b_inverse(C)
        assert np.array_equal(tri.solve(C), Z - tri.W @ (tri.U.T @ Z))
    problem = qp.Problem(rng.standard_normal((n, 2)), a, b, np.ones(n, dtype=bool),
                         fixed=np.array(pattern), fixed_targets=np.zeros((len(pattern), 2)))
    factor = active_laplace.LaplacianFactor(problem, problem.reference, held)
    assert factor.tri is not None
    samples = tri.free[[0, 3, len(tri.free) - 1]]
    rows = factor.green_rows(samples)
    unit = np.zeros((len(tri.free), len(samples)))
    unit[tri.place[samples], np.arange(len(samples))] = 1.0
    assert np.array_equal(rows[:, tri.free], tri.solve(unit).T)
    assert not rows[:, held].any()


def test_bjorcks_scale_is_the_banded_estimate():
    from laptraj._validate import unique_sorted
    from laptraj.solvers.banded import _alpha

    rng = np.random.default_rng(3)
    for _ in range(200):
        n = int(rng.integers(3, 3000))
        anchors = rng.integers(0, n, int(rng.integers(1, 6)))
        assert active_laplace._alpha(n, anchors) == _alpha(n, unique_sorted(anchors))


@pytest.mark.parametrize("d", [2, 3])
def test_the_balls_rows_have_the_pair_rows_layout(d):
    """step_rows' ball rows: pair_rows' columns on the ball's sample, the tangent's values."""
    from laptraj.constraints.system import Ball, Box
    from laptraj.solvers import active_set

    rng = np.random.default_rng(d)
    n = 12
    points = rng.standard_normal((n, d))
    held = np.zeros(n * d, dtype=bool)
    held[:d] = True
    balls = (Ball(4, points[4] + 0.3, 0.1, "ball"), Ball(9, points[9] - 0.2, 0.05, "ball"))
    system = qp.Problem(points, np.full(n, 0.5), np.full(n, 0.5), np.ones(n, dtype=bool),
                        balls=balls, regions=(Box(6, points[6] - 1, points[6] + 1, "r"),))
    rows, rows_balls = active_set.step_rows(system, points, held)
    idx = [b.index for b in balls]
    zeros = np.zeros((2, d))
    ref = active_set.pair_rows(idx, idx, zeros, zeros, np.zeros(2), d, held)
    first = rows_balls[0].row
    assert [b.row for b in rows_balls] == [first, first + 1]
    assert np.array_equal(rows.cols[first:], ref.cols)
    assert rows.cols.dtype == ref.cols.dtype and not rows.equal[first:].any()
    for b, ball in zip(rows_balls, balls, strict=True):
        off = points[ball.index] - ball.center
        assert np.allclose(rows.vals[b.row, :d], -off / np.linalg.norm(off), rtol=0, atol=1e-15)
        assert not rows.vals[b.row, d:].any()
