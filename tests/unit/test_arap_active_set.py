"""The exact active-set QP of constrained relaxed ARAP against Clarabel.

The constrained step minimises a damped Gauss-Newton model
``||J u + r||^2 + sum diag u^2`` over the steps that keep every constraint
(tolerance balls, regions, bounds, directions, linearised obstacles). Here
the model is a random banded least-squares form of the same shape, solved by
the active-set method on its banded factorisation
(:func:`laptraj.solvers.arap.constrained._active_set`) and, independently, by
Clarabel through :func:`laptraj.solvers.qp.solve` with a
:class:`~laptraj.solvers.qp.LeastSquares` objective (an interior-point
method on the residual form): the same optimum, to 1e-7 relative in
objective and in the step.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.linalg import lapack

from laptraj.solvers import qp
from laptraj.solvers.arap.constrained import _active_set, _Factor, _step_rows, _StepFactor
from laptraj.solvers.obstacles import linearise, segment_distances
from tests.unit.test_constrained_laplace import CONVEX, system_of, wave

pytest.importorskip("clarabel", reason="clarabel is a test dependency (the 'test' extra)")

SPHERE = "obstacles:\n- sphere: {center: [13.5, -0.5], radius: 1}\nclearance: 0.1\n"


def banded_model(P, fixed, rng, damping):
    """A random model with the band of eq 21 (each residual row on three consecutive samples)."""
    n, d = P.shape
    rows, cols, vals = [], [], []
    for t in range(n - 2):
        for k in range(2):
            rows += [2 * t + k] * (3 * d)
            cols += list(range(t * d, (t + 3) * d))
            vals += list(rng.standard_normal(3 * d))
    J = sp.csr_matrix((vals, (rows, cols)), shape=(2 * (n - 2), n * d))
    r = 0.1 * rng.standard_normal(J.shape[0])
    diag = np.full(n * d, damping)
    held = np.zeros(n * d, dtype=bool)
    held[(fixed[:, None] * d + np.arange(d)).ravel()] = True
    H = (J.T @ J).toarray()  # undamped, the held unknowns' rows and columns the identity
    g = J.T @ r
    H[held], H[:, held] = 0.0, 0.0
    H[held, held] = 1.0
    g[held] = 0.0
    return J, r, diag, H, g, held


def factorised(H, diag, width):
    """``(band of H, Cholesky factor of H + diag)`` in LAPACK upper band storage."""
    band = upper_band(H, width)
    damped = band.copy(order="F")
    damped[width] += diag
    factor, info = lapack.dpbtrf(damped)
    assert info == 0
    return band, factor


def upper_band(H, width):
    N = len(H)
    band = np.zeros((width + 1, N), order="F")
    for j in range(N):
        for i in range(max(0, j - width), j + 1):
            band[width + i - j, j] = H[i, j]
    return band


def lower_band(H, width):
    """``H`` in LAPACK lower band storage (``band[i - j, j] = H[i, j]``, ``i >= j``)."""
    N = len(H)
    band = np.zeros((width + 1, N), order="F")
    for j in range(N):
        for i in range(j, min(N, j + width + 1)):
            band[i - j, j] = H[i, j]
    return band


@pytest.mark.parametrize("lower", [False, True])
@pytest.mark.parametrize("seed, damping", [(0, 1e-2), (1, 1e-1), (2, 1e-3)])
def test_active_set_step_is_the_interior_point_optimum(seed, damping, lower):
    """``lower``: the factorization in lower band storage (:class:`_StepFactor`, what the
    constrained descent factorizes), the band for products upper as before."""
    P = wave()
    system = system_of(CONVEX + SPHERE, P)
    n, d = P.shape
    rng = np.random.default_rng(seed)
    fixed = system.indices
    J, r, diag, H, g, held = banded_model(P, fixed, rng, damping)
    width = 3 * d - 1
    band, factor = factorised(H, diag, width)
    step = lapack.dpbtrs(factor, -g[:, None])[0][:, 0]
    make = _Factor
    if lower:
        damped = lower_band(H, width)
        damped[0] += diag
        factor, info = lapack.dpbtrf(damped, lower=1)
        assert info == 0
        step = lapack.dpbtrs(factor, -g[:, None], lower=1)[0][:, 0]
        make = _StepFactor
    ob = system.obstacles[0]
    active = [np.flatnonzero(segment_distances(P, ob)[0] < 3.0)]
    halfspaces = linearise(P, system.obstacles, system.clearance, active)
    rows, balls = _step_rows(system, P, held, halfspaces)
    found = _active_set(make(factor, step, band, width, diag, g), rows, 1e-14 * np.ptp(P),
                        (), balls)
    assert found is not None
    u, work = found
    assert work  # the constraints are active at the model's optimum

    problem = qp.Problem(P, np.zeros(n), np.zeros(n), np.ones(n, dtype=bool), fixed=fixed,
                         fixed_targets=P[fixed], balls=system.balls, regions=system.regions,
                         directions=system.directions, bounds=system.bounds)
    ls = qp.LeastSquares(J, r, diag, scale=float(np.abs(step).max()))
    reference, _ = qp.solve(problem, halfspaces, ls)
    v = (reference - P).ravel()

    def model(x):
        return ls.value(x.reshape(n, d))

    assert model(u) == pytest.approx(model(v), rel=1e-7)
    assert model(u) <= model(v) * (1 + 1e-9)
    np.testing.assert_allclose(u, v, atol=1e-6 * np.abs(v).max())
    # and the active set's step meets every constraint itself
    X = P + u.reshape(n, d)
    reach = np.einsum("ij,ij->i", halfspaces.normals, halfspaces.points(X))
    assert np.all(reach >= halfspaces.offsets - 1e-12)
    for ball in system.balls:
        assert np.linalg.norm(X[ball.index] - ball.center) <= ball.radius * (1 + 1e-10)
    for idx, box in [(box.index, box) for box in system.regions] + [(slice(None),
                                                                      system.bounds)]:
        assert np.all(X[idx] >= box.lo - 1e-12) and np.all(X[idx] <= box.hi + 1e-12)
    for dr in system.directions:
        w = X[dr.index + 1] - X[dr.index]
        assert np.linalg.norm(w - (w @ dr.unit) * dr.unit) <= 1e-10 * np.linalg.norm(w)
        assert w @ dr.unit > 0


def test_unconstrained_step_is_kept_when_it_meets_every_row():
    P = wave()
    system = system_of("constraints:\n- {index: 0, position: [0, 0]}\n"
                       "bounds: {min: [-100, -100], max: [100, 100]}\n", P)
    n, d = P.shape
    J, r, diag, H, g, held = banded_model(P, system.indices, np.random.default_rng(3), 1e-2)
    band, factor = factorised(H, diag, 3 * d - 1)
    step = lapack.dpbtrs(factor, -g[:, None])[0][:, 0]
    rows, balls = _step_rows(system, P, held)
    u, work = _active_set(_Factor(factor, step, band, 3 * d - 1, diag, g), rows, 1e-14, (),
                          balls)
    assert work == []
    np.testing.assert_array_equal(u, step)


def test_unique_rows_are_numpys_unique_of_the_canonical_rows():
    """:meth:`Rows.unique_groups` (a stable lexicographic sort) against ``np.unique(axis=0)``
    of the same canonical rows (each row's entries ordered by column, unused ones last):
    the same first rows, groups and largest right-hand sides, also with repeats whose
    entries come in another order and with signed zeros."""
    from laptraj.solvers.active_set import Rows

    rng = np.random.default_rng(11)
    for _ in range(300):
        m, w = int(rng.integers(1, 60)), 4
        cols = rng.integers(0, 12, (m, w))
        vals = rng.choice([0.0, -0.0, 1.0, -1.5, 0.25, 1e-300], (m, w))
        equal = rng.random(m) < 0.2
        rhs = rng.standard_normal(m)
        twins = rng.integers(0, m, m // 3)
        swap = rng.permutation(w)
        cols[m - len(twins):] = cols[twins][:, swap]
        vals[m - len(twins):] = vals[twins][:, swap]
        equal[m - len(twins):] = equal[twins]
        found, group = Rows(cols, vals, rhs, equal).unique_groups()
        zero = vals == 0
        order = np.argsort(np.where(zero, np.iinfo(np.intp).max, cols), axis=1, kind="stable")
        canon_cols = np.take_along_axis(np.where(zero, 0, cols), order, axis=1)
        canon_vals = np.take_along_axis(vals, order, axis=1)
        key = np.concatenate([canon_cols.astype(float), canon_vals, equal[:, None]], axis=1)
        _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
        np.testing.assert_array_equal(group, inverse.ravel())
        np.testing.assert_array_equal(found.cols, canon_cols[first])
        np.testing.assert_array_equal(found.vals, canon_vals[first])
        np.testing.assert_array_equal(found.equal, equal[first])
        for g in range(len(first)):
            assert found.rhs[g] == rhs[inverse.ravel() == g].max()
