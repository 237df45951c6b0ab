"""Constrained relaxed ARAP: the order of its two solves and the push out of an obstacle.

A start that ``laplace`` pressed against a constraint runs the constrained
descent first; the unconstrained solve runs only when the descent ends with
no row held, and the result is the one the other order gives (checked by
running that order). A QP step that slides a segment along an obstacle is
pushed out along the obstacle's normal (:meth:`_Stepper.pushed`), checked
here by brute force (2001 points along every segment).
"""

from __future__ import annotations

import numpy as np
import pytest

from laptraj import Trajectory
from laptraj.pipeline import build_pipeline, run_pipeline
from laptraj.solvers.arap import arap, arap_constrained
from laptraj.solvers.arap import constrained as module
from laptraj.solvers.arap.solve import _solve
from tests.unit.test_arap_constrained import MU, assert_meets
from tests.unit.test_constrained_laplace import (
    OBSTACLES,
    brute_clearance,
    straight,
    system_of,
    wave,
)

pytest.importorskip("clarabel", reason="clarabel is a test dependency (the 'test' extra)")


def _stepper(system, n, d, fixed=()):
    fixed = np.asarray(fixed, np.intp)
    return module._Stepper(system, fixed, system.clearance * (1 + 1e-10), n, d, 20.0)


def _line(x0, y, n=41, length=20.0):
    return np.column_stack([np.linspace(x0, x0 + length, n), np.full(n, y)])


@pytest.mark.parametrize("x0, y, n, length", [(0.25, 2.249, 41, 20.0), (0.0, 2.2, 41, 20.0),
                                              (12.1, 1.749, 11, 5.0), (12.3, 1.70, 11, 5.0)])
def test_pushed_segments_keep_the_clearance_by_brute_force(x0, y, n, length):
    """A line just short of the clearance over the disc (y ~ 2.25) or the box (y ~ 1.75)."""
    system = system_of(OBSTACLES, straight())
    X = _line(x0, y, n, length)
    short = [brute_clearance(X, ob) < system.clearance for ob in system.obstacles]
    assert any(short)
    pushed = _stepper(system, *X.shape).pushed(X)
    assert pushed is not None
    for ob in system.obstacles:
        assert brute_clearance(pushed, ob) >= system.clearance * (1 - 1e-9)
    moved = np.flatnonzero(np.any(pushed != X, axis=1))
    assert 0 < len(moved) < len(X) // 2  # only the segments that were short
    # each sample moved by at most the sum of its two segments' shortfalls (from the
    # stepper's clearance, 1e-10 above the system's)
    shortfall = system.clearance * (1 + 1e-10) - min(brute_clearance(X, ob)
                                                     for ob in system.obstacles)
    assert np.abs(pushed - X).max() <= 2 * shortfall * (1 + 1e-9)


def test_no_push_through_an_obstacle_or_of_a_held_sample():
    system = system_of(OBSTACLES, straight())
    assert _stepper(system, 41, 2).pushed(_line(0.0, 0.5)) is None  # through both
    X = _line(0.25, 2.249)
    k = int(np.argmin(np.abs(X[:, 0] - 10.0)))
    assert _stepper(system, 41, 2, fixed=[k]).pushed(X) is None
    clear = _line(0.0, 3.0)
    np.testing.assert_array_equal(_stepper(system, 41, 2).pushed(clear), clear)


def _laplace(P, system):
    return run_pipeline(build_pipeline(stages=["laplace"]),
                        Trajectory(("x", "y"), P, None), system).points


def test_start_pressed_against_an_obstacle_skips_the_unconstrained_solve(monkeypatch):
    P = straight()
    system = system_of(OBSTACLES, P)
    start = _laplace(P, system)
    assert module._touches(system, start)
    fixed = system.indices
    free = np.ones(len(P), dtype=bool)
    free[fixed] = False
    calls = []

    def unconstrained(s):
        calls.append(1)
        return _solve(s, P, fixed, free, "relaxed", MU, 100, 1e-10, False)

    args = (start, P, system, fixed, np.sqrt(MU), 100, 1e-10, unconstrained)
    X, report = module.arap_constrained(*args)
    assert not calls and report.held and report.converged
    assert_meets(system, X)
    # the other order: the unconstrained result misses the obstacles, so it gives the same
    assert not module.meets(system, unconstrained(start)[0])
    monkeypatch.setattr(module, "_touches", lambda *a: False)
    Y, _ = module.arap_constrained(*args)
    np.testing.assert_array_equal(X, Y)


def test_start_pressed_against_the_bounds_that_relaxes_away_is_todays_arap():
    """laplace's result is not needed here: a start with a bump that touches the bounds,
    whose unconstrained optimum (the reference itself) lies inside them."""
    P = wave()
    start = P.copy()
    start[10:30, 1] += 0.5 * np.sin(np.linspace(0, np.pi, 20))
    top = float(start[:, 1].max())
    text = (f"constraints:\n- {{index: 0, position: {P[0].tolist()}}}\n"
            f"- {{index: -1, position: {P[-1].tolist()}}}\n"
            f"bounds: {{min: [-5, -5], max: [25, {top!r}]}}\n")
    system = system_of(text, P)
    assert module._touches(system, start) and module.meets(system, start)
    X, report, figures = arap_constrained(start, P, system.indices, system, mu=MU)
    assert figures["constraints_active"] is False
    np.testing.assert_array_equal(X, arap(start, P, system.indices, mu=MU))


@pytest.mark.parametrize("setting, value", [("COARSE_TOLERANCE", 1e-10), ("PUSH_KEEPS", 2.0)])
def test_loose_coarse_level_and_pushes_reach_the_same_optimum(monkeypatch, setting, value):
    """Coarse to fine (above 60 samples here) on a 121-sample edit past two obstacles: the
    coarse level ended at the fine tolerance instead, or no step pushed out of an obstacle
    (PUSH_KEEPS 2: every such step linearised again), reach the same eq-21 cost."""
    from laptraj.solvers.arap import arap_cost
    from tests.unit.test_arap_constrained import edit

    P = straight(121)
    monkeypatch.setattr(module, "MULTILEVEL_SIZE", 60)
    state, system = edit(P, OBSTACLES)
    assert state.reports[-1].figures["converged"]
    monkeypatch.setattr(module, setting, value)
    other, _ = edit(P, OBSTACLES)
    assert other.reports[-1].figures["converged"]
    assert_meets(system, state.points)
    assert_meets(system, other.points)
    cost, other_cost = arap_cost(state.points, P, MU), arap_cost(other.points, P, MU)
    assert cost == pytest.approx(other_cost, rel=1e-9)
