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


def test_loose_coarse_level_and_pushes_reach_the_same_optimum(monkeypatch):
    """Coarse to fine (above 60 samples here) on a 91-sample edit past two obstacles: the
    coarse level ended at the fine tolerance instead, or no step pushed out of an obstacle
    (PUSH_KEEPS 2: every such step linearised again), reach the same eq-21 cost."""
    from laptraj.solvers.arap import arap_cost
    from tests.unit.test_arap_constrained import edit

    P = straight(91)
    monkeypatch.setattr(module, "MULTILEVEL_SIZE", 60)
    levels = module._descend
    sizes = []

    def counted(start, *args):
        sizes.append(len(start))
        return levels(start, *args)

    monkeypatch.setattr(module, "_descend", counted)
    costs = []
    for setting, value in [(None, None), ("COARSE_TOLERANCE", 1e-10), ("PUSH_KEEPS", 2.0)]:
        if setting is not None:
            monkeypatch.setattr(module, setting, value)
        state, system = edit(P, OBSTACLES)
        assert state.reports[-1].figures["converged"]
        assert_meets(system, state.points)
        costs.append(arap_cost(state.points, P, MU))
    assert sizes[:2] == [sizes[0], 91] and sizes[0] < 91 // 2  # coarse, then fine
    assert costs[1] == pytest.approx(costs[0], rel=1e-9)
    assert costs[2] == pytest.approx(costs[0], rel=1e-9)


@pytest.mark.parametrize("retry", [True, False])
def test_warm_start_that_gives_up_is_retried_cold_only_when_asked(monkeypatch, retry):
    """Below ILL_CONDITIONED damping the descent asks for no cold retry: the step is then
    rejected (not decided) after one solve; with a retry the cold solve's step is the
    active set's own cold optimum."""
    from tests.unit.test_arap_constrained_warm import _model

    P, system, J, r, diag, factor, halfspaces, rows_and_balls = _model(0, 1e-3)
    n, d = P.shape
    extent = float(np.ptp(P))
    stepper = module._Stepper(system, system.indices, system.clearance * (1 + 1e-10), n, d,
                              extent)
    first, _, decided = stepper.active_step(P, factor, 0.0)
    assert decided and stepper.warm.among(*stepper_rows(stepper, P), d)
    solve = module._active_set
    calls = []

    def warm_gives_up(factor, rows, tol, start=(), balls=()):
        calls.append(len(start))
        return None if len(start) else solve(factor, rows, tol, start, balls)

    monkeypatch.setattr(module, "_active_set", warm_gives_up)
    trial, solves, decided = stepper.active_step(P, factor, 0.0, retry=retry)
    if not retry:
        assert (trial, solves, decided) == (None, 1, False) and len(calls) == 1
        return
    assert decided and calls[:2] == [calls[0], 0] and calls[0] > 0
    np.testing.assert_allclose(trial, first, atol=1e-9 * extent)


def stepper_rows(stepper, P):
    """The rows and balls the stepper builds at ``P`` (its obstacles linearised there)."""
    return module._step_rows(stepper.system, P, stepper.held, stepper._halfspaces(P, 0.0))


@pytest.mark.parametrize("delta", [-0.05, -1e-7, 0.0, 1e-12, 1e-9, 1e-7, 1e-5, 0.5])
def test_start_state_is_that_of_every_constraint_checked_in_full(delta):
    """:func:`_start_state` measures obstacle segments only where they may touch: the same
    (met, touching) as the full check (:func:`worst`, every segment exactly), for a zigzag
    of long segments whose nearest one is ``delta`` beyond the clearance of a sphere."""
    from laptraj.constraints.check import worst
    from laptraj.solvers.obstacles import segment_distances

    rng = np.random.default_rng(3)
    X = np.column_stack([np.linspace(0.0, 20.0, 9), rng.uniform(-3.0, 3.0, 9)])
    centre = np.array([10.3, 0.7])
    point = system_of("obstacles:\n- sphere: {center: [10.3, 0.7], radius: 1e-3}\n", X)
    reach = float(segment_distances(X, point.obstacles[0])[0].min()) + 1e-3
    radius = reach - 0.25 - delta
    text = (f"constraints:\n  - {{index: 0, position: {X[0].tolist()}}}\n"
            f"obstacles:\n- sphere: {{center: {centre.tolist()}, radius: {radius!r}}}\n"
            "clearance: 0.25\n")
    system = system_of(text, X)
    extent = float(np.max(np.ptp(X, axis=0)))
    found = worst(system, X).values()
    expected = (all(v.amount <= module.ACCEPT_SLACK * v.slack for v in found),
                any(v.amount >= -module.TOUCHING * extent for v in found))
    assert module._start_state(system, X) == expected


def test_segment_geometry_of_several_point_sets_is_kept_apart():
    """The stepper keeps the geometry of its last few point arrays (by identity): asked
    about them in turn, each answer is that of a fresh stepper."""
    P = straight()
    system = system_of(OBSTACLES, P)
    arrays = [P + np.array([0.0, y]) for y in (2.3, 2.26, 1.0, 2.4, 2.3 + 1e-6)]
    stepper = _stepper(system, len(P), 2)
    for X in arrays + arrays[::-1] + arrays:
        fresh = _stepper(system, len(P), 2)
        assert stepper.meets(X) == fresh.meets(X)
        near = np.arange(len(P) - 1)
        for k in range(len(system.obstacles)):
            np.testing.assert_array_equal(stepper._segments(X, k, near)[0],
                                          fresh._segments(X, k, near)[0])


def test_planar_system_of_the_descent_is_the_generic_one():
    """2-D open paths: the descent's damped system straight from the residuals (as the
    unconstrained solver builds it) is the one assembled from the linearization, to
    rounding: the same band, gradient and scaling."""
    from laptraj.solvers.arap.geometry import _columns
    from laptraj.solvers.arap.lm import _start
    from laptraj.solvers.arap.normal import _NormalEquations
    from laptraj.solvers.arap.objective import _reference_terms

    P = wave()
    X = P + 0.05 * np.sin(np.arange(len(P)))[:, None] * np.array([0.3, 1.0])
    system = system_of(OBSTACLES, P)
    free = np.ones(len(P), dtype=bool)
    free[system.indices] = False
    found = []
    for planar in (True, False):
        terms = _reference_terms(P)
        normal = _NormalEquations(len(P), 2, free)
        begin = _start(_columns(X), terms, np.sqrt(MU), normal)
        descent = module._ConstrainedDescent(X, begin, terms, normal,
                                             _stepper(system, len(P), 2, system.indices),
                                             np.sqrt(MU))
        assert descent.planar
        descent.planar = planar
        descent.build()
        found.append((np.array(descent.band), descent.grad.copy(),
                      descent.damping.weights.copy(), descent.r.copy()))
    for a, b in zip(*found, strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * np.abs(b).max())
