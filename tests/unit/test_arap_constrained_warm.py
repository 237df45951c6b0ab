"""Warm starts and coarse to fine in constrained relaxed ARAP: the same optimum, sooner.

The active-set QP warm-started from any working set (the right one, a wrong
one, one holding a tolerance ball together with its own earlier tangent)
reaches the cold start's optimum, which Clarabel confirms independently; the
descent with warm working sets reaches at most the eq-21 cost the descent
reached before them (recorded below, 2026-12-22), and coarse to fine ends
at a point that meets every constraint and is a local optimum (KKT and a
feasible-direction probe, as in :mod:`tests.unit.test_arap_constrained`).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import lapack

from laptraj.solvers import qp
from laptraj.solvers.arap import arap_cost
from laptraj.solvers.arap import constrained as arap_constrained_module
from laptraj.solvers.arap.constrained import _active_set, _Factor, _step_rows
from laptraj.solvers.obstacles import linearise, segment_distances
from tests.unit.test_arap_active_set import SPHERE, banded_model, factorised
from tests.unit.test_arap_constrained import (
    CASES,
    MU,
    assert_meets,
    edit,
    kkt_residual,
    probe_lowers,
)
from tests.unit.test_constrained_laplace import CONVEX, OBSTACLES, straight, system_of, wave

pytest.importorskip("clarabel", reason="clarabel is a test dependency (the 'test' extra)")

#: eq-21 costs the constrained descent reached before warm working sets
#: (cold active set at every step, no coarse level), 2026-12-22.
EARLIER_COST = {"convex": 0.01671668961199187, "convex+sphere": 0.02995561486122554,
                "obstacles": 0.23950750797376108}


def _model(seed=0, damping=1e-3, text=CONVEX + SPHERE):
    P = wave()
    system = system_of(text, P)
    n, d = P.shape
    J, r, diag, H, g, held = banded_model(P, system.indices, np.random.default_rng(seed),
                                          damping)
    width = 3 * d - 1
    band, factor = factorised(H, diag, width)
    step = lapack.dpbtrs(factor, -g[:, None])[0][:, 0]
    halfspaces = None
    if system.obstacles:
        active = [np.flatnonzero(segment_distances(P, ob)[0] < 3.0) for ob in system.obstacles]
        halfspaces = linearise(P, system.obstacles, system.clearance, active)

    def rows_and_balls():
        return _step_rows(system, P, held, halfspaces)

    factor = _Factor(factor, step, band, width, diag, g)
    return P, system, J, r, diag, factor, halfspaces, rows_and_balls


@pytest.mark.parametrize("seed, damping", [(0, 1e-3), (1, 1e-2), (2, 1e-1)])
def test_warm_started_active_set_reaches_the_cold_optimum(seed, damping):
    P, system, J, r, diag, factor, halfspaces, rows_and_balls = _model(seed, damping)
    n, d = P.shape
    rows, balls = rows_and_balls()
    tol = 1e-14 * np.ptp(P)
    cold, work = _active_set(factor, rows, tol, (), balls)
    assert work
    rng = np.random.default_rng(seed)
    starts = [work, list(rng.choice(len(rows.rhs), size=4, replace=False)),
              [k for k in range(len(rows.rhs)) if k not in work][:3]]
    for start in starts:
        rows, balls = rows_and_balls()
        found = _active_set(factor, rows, tol, start, balls)
        assert found is not None
        np.testing.assert_allclose(found[0], cold, atol=1e-9 * np.abs(cold).max())
    # the cold optimum is Clarabel's
    problem = qp.Problem(P, np.zeros(n), np.zeros(n), np.ones(n, dtype=bool),
                         fixed=system.indices, fixed_targets=P[system.indices],
                         balls=system.balls, regions=system.regions,
                         directions=system.directions, bounds=system.bounds)
    ls = qp.LeastSquares(J, r, diag, scale=float(np.abs(factor.step).max()))
    reference, _ = qp.solve(problem, halfspaces, ls)
    np.testing.assert_allclose(cold, (reference - P).ravel(),
                               atol=1e-6 * np.abs(reference - P).max())


def test_ball_held_with_its_own_earlier_tangent_is_solved_on_its_sphere():
    """A ball's cut (an earlier tangent) held together with the ball: the sample on the sphere."""
    text = ("constraints:\n- {index: 0, position: [0, 0]}\n"
            "- {index: -1, position: [21, 2.5], tolerance: 0.4}\n")
    P, system, J, r, diag, factor, halfspaces, rows_and_balls = _model(4, 1e-3, text)
    n, d = P.shape
    ball = system.balls[0]
    rows, balls = rows_and_balls()
    tol = 1e-14 * np.ptp(P)
    cold, work = _active_set(factor, rows, tol, (), balls)
    X = P + cold.reshape(n, d)
    assert np.linalg.norm(X[ball.index] - ball.center) == pytest.approx(ball.radius, rel=1e-12)
    # a cut at another point of the sphere, tight there, held with the ball's row
    rows, balls = rows_and_balls()
    b = balls[0]
    turn = np.array([[np.cos(0.3), -np.sin(0.3)], [np.sin(0.3), np.cos(0.3)]])
    normal = turn @ (X[ball.index] - ball.center) / ball.radius
    b.cuts.append(len(rows.rhs))
    rows.append(b.row)
    b.place(rows, normal)
    b.cuts.append(len(rows.rhs))
    rows.append(b.row)
    b.place(rows, (X[ball.index] - ball.center) / ball.radius)
    found = _active_set(factor, rows, tol, [b.row, len(rows.rhs) - 2], balls)
    assert found is not None
    np.testing.assert_allclose(found[0], cold, atol=1e-9 * np.abs(cold).max())


@pytest.mark.parametrize("name", sorted(CASES))
def test_descent_reaches_at_most_the_earlier_cost(name):
    make, text = CASES[name]
    P = make()
    state, system = edit(P, text)
    assert state.reports[-1].figures["converged"]
    assert arap_cost(state.points, P, MU) <= EARLIER_COST[name] * (1 + 1e-9)


def test_coarse_to_fine_ends_at_a_feasible_local_optimum(monkeypatch):
    """Coarse to fine (here above 60 samples) on a 161-sample edit past two obstacles."""
    P = straight(161)
    fine, _ = edit(P, OBSTACLES)
    monkeypatch.setattr(arap_constrained_module, "MULTILEVEL_SIZE", 60)
    calls = []
    levels = arap_constrained_module._descend

    def counted(start, *args):
        calls.append(len(start))
        return levels(start, *args)

    monkeypatch.setattr(arap_constrained_module, "_descend", counted)
    state, system = edit(P, OBSTACLES)
    assert calls[:2] == [21, 161]  # the coarse level, then the fine one from its guess
    X = state.points
    assert state.reports[-1].figures["converged"]
    assert_meets(system, X)
    np.testing.assert_array_equal(X[system.indices], system.targets)
    free = np.ones(len(P), dtype=bool)
    free[system.indices] = False
    residual, gnorm = kkt_residual(system, X, P, free)
    assert gnorm > 1e-3 and residual <= 1e-4
    assert probe_lowers(system, X, P, free, np.random.default_rng(7), trials=60) == 0
    assert arap_cost(X, P, MU) <= arap_cost(fine.points, P, MU) * (1 + 1e-6)
