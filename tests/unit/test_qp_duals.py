"""The half-space multipliers of :func:`laptraj.solvers.qp.solve`.

Checked by stationarity: the objective's gradient at the optimum, by
central differences of :func:`laptraj.solvers.qp.objective` (independent of
the solver), equals the multipliers' combination of the rows' gradients on
every free sample; the multipliers are non-negative and vanish on the rows
that are not active.
"""

from __future__ import annotations

import numpy as np
import pytest

from laptraj.solvers import qp
from tests.constraint_problems import wave


def halfspace_case(n=30):
    """Samples 8-14 and the segments 16-20 pushed up by 1 (plus two slack rows)."""
    P = wave(n)
    samples = np.arange(8, 15)
    segs = np.arange(16, 21)
    index = np.concatenate([samples, segs, [3, 25]])
    other = np.concatenate([samples, segs + 1, [3, 25]])
    t = np.concatenate([np.zeros(len(samples)), np.full(len(segs), 0.3), [0.0, 0.0]])
    normals = np.tile([[0.2, 1.0]], (len(index), 1))
    normals /= np.linalg.norm(normals, axis=1)[:, None]
    hs = qp.Halfspaces(index, normals, np.zeros(len(index)), other, t)
    pts = hs.points(P)
    hs.offsets = np.einsum("ij,ij->i", normals, pts) + 1.0
    hs.offsets[-2:] -= 50.0  # far from active
    return P, hs


def row_gradients(hs, n, d):
    """grad_p (n_k . point_k(p)) for every row, shape (m, n, d)."""
    G = np.zeros((len(hs.index), n, d))
    for k in range(len(hs.index)):
        G[k, hs.index[k]] += (1 - hs.t[k]) * hs.normals[k]
        G[k, hs.other[k]] += hs.t[k] * hs.normals[k]
    return G


def fd_gradient(value, X, h=1e-4):
    g = np.zeros_like(X)
    for i in range(X.shape[0]):
        for j in range(X.shape[1]):
            E = np.zeros_like(X)
            E[i, j] = h
            g[i, j] = (value(X + E) - value(X - E)) / (2 * h)
    return g


def check_stationarity(X, info, hs, value, free):
    n, d = X.shape
    duals = info["halfspace_duals"]
    assert duals.shape == (len(hs.index),)
    assert np.all(duals >= 0)
    gap = np.einsum("ij,ij->i", hs.normals, hs.points(X)) - hs.offsets
    assert gap.min() >= -1e-8
    scale = duals.max()
    assert scale > 0
    np.testing.assert_array_less(duals[gap > 1e-3], 1e-7 * scale)
    grad = fd_gradient(value, X)
    combo = np.einsum("k,kij->ij", duals, row_gradients(hs, n, d))
    np.testing.assert_allclose(grad[free], combo[free], atol=1e-6 * np.abs(grad).max())


@pytest.mark.parametrize("solver, name", [(qp.solve, "banded interior point"),
                                          (qp.solve_clarabel, "clarabel")])
def test_laplacian_halfspace_duals_satisfy_stationarity(solver, name):
    P, hs = halfspace_case()
    n = len(P)
    a = np.full(n, 0.5)
    a[0], a[-1] = 0.0, 1.0
    fixed = np.array([0, n - 1])
    problem = qp.Problem(P, a, 1 - a, np.ones(n, dtype=bool), fixed=fixed,
                         fixed_targets=P[fixed] + [0.0, 0.5])
    X, info = solver(problem, hs)
    assert info["solver"] == name
    free = np.ones(n, dtype=bool)
    free[fixed] = False
    check_stationarity(X, info, hs, lambda Y: qp.objective(problem, Y), free)


@pytest.mark.parametrize("banded", [True, False])
def test_least_squares_halfspace_duals_satisfy_stationarity(banded):
    """A banded Jacobian by the banded solver, a scattered one by Clarabel."""
    import scipy.sparse as sp

    P, hs = halfspace_case()
    n, d = P.shape
    rng = np.random.default_rng(3)
    if banded:
        offsets = range(-2 * d, 2 * d + 1)
        J = sp.diags([rng.standard_normal(n * d) for _ in offsets], list(offsets),
                     shape=(n * d, n * d), format="csr") + 3.0 * sp.eye(n * d)
    else:
        J = sp.random(3 * n, n * d, density=0.05, random_state=4, format="csr")
        J = J + sp.eye(3 * n, n * d)
    r = rng.standard_normal(J.shape[0])
    diag = rng.uniform(0.1, 1.0, n * d)
    ls = qp.LeastSquares(J, r, diag, scale=1.0)
    problem = qp.Problem(P, np.zeros(n), np.zeros(n), np.ones(n, dtype=bool))
    X, info = (qp.solve if banded else qp.solve_clarabel)(problem, hs, least_squares=ls)
    assert info["solver"] == ("banded interior point" if banded else "clarabel")
    check_stationarity(X, info, hs, lambda Y: ls.value(Y - P), np.ones(n, dtype=bool))

def test_no_halfspaces_gives_empty_duals():
    P, _ = halfspace_case()
    n = len(P)
    problem = qp.Problem(P, np.full(n, 0.5), np.full(n, 0.5), np.ones(n, dtype=bool),
                         fixed=np.array([0]), fixed_targets=P[:1] + 1.0)
    problem.a[0], problem.b[-1] = 0.0, 0.0
    _, info = qp.solve(problem)
    assert info["halfspace_duals"].shape == (0,)
    assert info["solver"]
