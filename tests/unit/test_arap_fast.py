"""relaxed-fast's normal equations: the restricted system against the generic assembly."""

from __future__ import annotations

import numpy as np
import pytest

from laptraj.solvers.arap import fast
from laptraj.solvers.arap.cyclic import normal_equations
from laptraj.solvers.arap.geometry import _columns, _wrapped
from laptraj.solvers.arap.linearization import _linearize, _sample_gradients
from laptraj.solvers.arap.objective import _reference_terms


def _case(n, d, seed):
    rng = np.random.default_rng(seed)
    s = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    reference = np.column_stack([np.cos(s), np.sin(2 * s)] + [np.sin(s + j) for j in range(d - 2)])
    reference = reference[:, :d] + 0.01 * rng.normal(size=(n, d))
    points = reference + 0.05 * rng.normal(size=(n, d))
    return points, reference, rng


def _generic(system, points, terms, sqrt_mu):
    """The band from the per-sample gradient blocks, every block summed on its own."""
    edges, residuals = fast._cost_parts(system.columns(points), terms, sqrt_mu)[1:]
    lin = _linearize(edges, terms, sqrt_mu, residuals=residuals)
    g, _ = _sample_gradients(lin)
    band, grad, diag = system.assemble(g, lin.r)
    return band.copy(), grad.copy(), diag.copy()


@pytest.mark.parametrize(("d", "closed"), [(1, False), (2, False), (2, True), (1, True)])
def test_restricted_system_is_the_generic_one_with_the_held_samples_removed(d, closed):
    n = 40
    points, reference, rng = _case(n, d, seed=d + 2 * closed)
    columns = _columns(points)
    terms = _reference_terms(_wrapped(reference, closed))
    sqrt_mu = np.sqrt(0.1)
    free = np.ones(n, dtype=bool)
    free[[0, n // 2]] = False
    system = normal_equations(n, d, free, closed)
    active = free & (rng.random(n) < 0.7)  # restriction 2: a partial active set
    at = fast._cost_parts(system.columns(columns), terms, sqrt_mu)[1:]
    updated, basis, band, grad, diag = fast._restricted_system(
        system, at, columns, terms, sqrt_mu, False, closed, free, active)
    assert basis is None and not np.array_equal(updated, free) and updated.any()
    expected = normal_equations(n, d, updated, closed)
    want_band, want_grad, want_diag = _generic(expected, columns, terms, sqrt_mu)
    scale = np.abs(want_band).max()
    np.testing.assert_allclose(band, want_band, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(grad, want_grad, rtol=0, atol=1e-12 * np.abs(want_grad).max())
    np.testing.assert_allclose(diag, want_diag, rtol=0, atol=1e-12 * scale)
    held = np.flatnonzero(~np.repeat(updated, d) if not closed
                          else ~np.repeat(updated[expected.order], d))
    assert np.all(grad[held] == 0.0) and np.all(band[-1, held] == 1.0)
