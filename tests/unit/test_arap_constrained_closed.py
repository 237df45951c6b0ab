"""Relaxed ARAP under the inequality kinds on a closed path (``closed: true``).

The loop's terms of eq 21 wrap (a term at every sample) and so do its
segments: the closing segment from the last sample to the first is kept
clear of the obstacles like any other. Every result is checked
geometrically (brute-force clearance of points along every segment, the
closing one included; every convex block), for local optimality (KKT with
non-negative multipliers fitted by NNLS, and a finite-difference probe along
feasible directions, as for open paths) and, on a small loop, against an
independent dense solve (scipy's SLSQP on the same problem).
"""

from __future__ import annotations

import numpy as np
import pytest

from laptraj import Trajectory
from laptraj.constraints.check import worst
from laptraj.pipeline import build_pipeline, run_pipeline
from laptraj.solvers.arap import arap_cost, cost_gradient
from laptraj.solvers.blas_threads import one_blas_thread
from laptraj.solvers.obstacles import segment_distances
from tests.unit.test_arap_constrained import MU, kkt_residual, probe_lowers
from tests.unit.test_constrained_laplace import brute_clearance, system_of

pytest.importorskip("clarabel", reason="clarabel is a test dependency (the 'test' extra)")


def wavy_loop(n):
    """A wavy circle (radius 10 +- 1, five waves), its first sample one step past angle 0:
    the segment from the last sample to the first crosses the x axis."""
    t = np.linspace(0, 2 * np.pi, n, endpoint=False) + 2 * np.pi / n
    r = 10 + np.sin(5 * t)
    return np.column_stack([r * np.cos(t), r * np.sin(t)])


def wrap_problem(n, radius=2.0, box=True):
    """A loop with a disc across its closing segment, a box across it a third of the way
    round, a moved target, a tolerance ball and a region (the constraints YAML)."""
    P = wavy_loop(n)
    w = 0.5 * (P[-2] + P[-1])  # on the path: the closing segment's neighbourhood
    q = P[n // 3]
    f = n // 8
    text = (f"constraints:\n- {{index: {f}, position: [{P[f, 0] + 1:.4f}, {P[f, 1] + 0.5:.4f}]}}\n"
            f"- {{index: {n // 2}, position: [-10.5, 1.0], tolerance: 0.4}}\n"
            f"- {{index: {3 * n // 4}, region: {{min: [-1, -12], max: [1, -10.8]}}}}\n"
            f"obstacles:\n- sphere: {{center: [{w[0]:.6f}, {w[1]:.6f}], radius: {radius}}}\n")
    if box:
        text += (f"- box: {{min: [{q[0] - 1:.6f}, {q[1] - 1:.6f}], "
                 f"max: [{q[0] + 1:.6f}, {q[1] + 1:.6f}]}}\n")
    return P, text + "clearance: 0.1\nclosed: true\n"


def run(P, text, stages=("laplace", "arap")):
    system = system_of(text, P)
    trajectory = Trajectory(("x", "y"), P, None)
    return run_pipeline(build_pipeline(stages=list(stages)), trajectory, system), system


def assert_meets_loop(system, X):
    for kind, v in worst(system, X).items():
        assert v.amount <= v.slack, (kind, v)
    for ob in system.obstacles:  # every segment, the closing one included
        assert brute_clearance(X, ob, closed=True) >= system.clearance * (1 - 1e-9)


def free_of(system, n):
    free = np.ones(n, dtype=bool)
    free[system.indices] = False
    return free


def test_loop_with_a_disc_across_the_closing_segment_is_clear_and_locally_optimal():
    n = 200
    P, text = wrap_problem(n)
    state, system = run(P, text)
    X = state.points
    f = state.reports[-1].figures
    assert f["converged"] and f["constraints_active"] and f["qp_solves"] > 0
    assert_meets_loop(system, X)
    np.testing.assert_array_equal(X[system.indices], system.targets)
    # the disc holds the closing segment itself (the wrap's half-space rows are active)
    disc = system.obstacles[0]
    dist = segment_distances(X, disc, True)[0]
    assert dist[n - 1] == pytest.approx(system.clearance, abs=1e-8)
    # the region and the ball hold their samples
    ball = system.balls[0]
    assert np.linalg.norm(X[ball.index] - ball.center) == pytest.approx(ball.radius, rel=1e-9)
    laplace, _ = run(P, text, stages=("laplace",))
    start_cost = arap_cost(laplace.points, P, MU, closed=True)
    assert f["cost_start"] == pytest.approx(start_cost, rel=1e-12)
    assert f["cost_end"] == pytest.approx(arap_cost(X, P, MU, closed=True), rel=1e-12)
    assert f["cost_end"] <= 0.1 * start_cost
    free = free_of(system, n)
    residual, gnorm = kkt_residual(system, X, P, free, closed=True)
    assert gnorm > 1e-4  # held by the constraints, not an unconstrained optimum
    assert residual <= 1e-4
    assert probe_lowers(system, X, P, free, np.random.default_rng(7), trials=60,
                        closed=True) == 0
    # the checks can fail: laplace's feasible result is not a constrained optimum
    assert kkt_residual(system, laplace.points, P, free, closed=True)[0] > 0.1


def test_direction_across_the_wrap_and_bounds_on_a_loop():
    """A direction at the last sample (its next sample is sample 0) and bounds that cut
    the loop: both active at the result, which is a first-order point."""
    n = 120
    P = wavy_loop(n)
    text = ("constraints:\n- {index: 30, position: [1.0, 10.4]}\n"
            "- {index: 90, position: [-0.5, -10.4]}\n"
            f"- {{index: {n - 1}, direction: [0.0, 1.0]}}\n"
            "bounds: {min: [-10.5, -10.5], max: [10.5, 10.5]}\nclosed: true\n")
    state, system = run(P, text)
    X = state.points
    f = state.reports[-1].figures
    assert f["converged"] and f["constraints_active"]
    assert_meets_loop(system, X)
    w = X[0] - X[n - 1]
    assert abs(w[0]) <= 1e-9 * np.linalg.norm(w) and w[1] > 0
    inside = np.concatenate([X - system.bounds.lo, system.bounds.hi - X])
    assert inside.min() == pytest.approx(0.0, abs=1e-9)  # a sample on the bounds
    laplace, _ = run(P, text, stages=("laplace",))
    assert f["cost_end"] < arap_cost(laplace.points, P, MU, closed=True)
    free = free_of(system, n)
    assert kkt_residual(system, X, P, free, closed=True)[0] <= 1e-4
    assert probe_lowers(system, X, P, free, np.random.default_rng(3), trials=40,
                        closed=True) == 0


def _slsqp(P, system, start):
    """The same problem (one disc, one ball, one region, held samples) by dense SLSQP."""
    from scipy.optimize import minimize

    n = len(P)
    free = free_of(system, n)
    where = np.full(n, -1)
    where[free] = np.arange(int(free.sum()))
    scale = arap_cost(start, P, MU, closed=True)

    def full(z):
        Y = start.copy()
        Y[free] = z.reshape(-1, 2)
        return Y

    (disc,), (ball,), (region,) = system.obstacles, system.balls, system.regions
    c, reach = disc.center, disc.radius + system.clearance

    def segments(z):  # nearest point of every segment (the closing one too) to the centre
        a = full(z)
        e = np.roll(a, -1, axis=0) - a
        t = np.clip(np.einsum("ij,ij->i", c - a, e) / np.einsum("ij,ij->i", e, e), 0, 1)
        v = a + t[:, None] * e - c
        dist = np.linalg.norm(v, axis=1)
        return dist, v / dist[:, None], t

    def clear_jac(z):
        _, normal, t = segments(z)
        J = np.zeros((n, len(z)))
        for k in range(n):
            for s, weight in ((k, 1 - t[k]), ((k + 1) % n, t[k])):
                if where[s] >= 0:
                    J[k, 2 * where[s]: 2 * where[s] + 2] += weight * normal[k]
        return J

    b = 2 * where[ball.index]

    def ball_jac(z):
        J = np.zeros((1, len(z)))
        J[0, b: b + 2] = -2 * (z[b: b + 2] - ball.center)
        return J

    bounds = [(None, None)] * (2 * int(free.sum()))
    for c2 in range(2):
        bounds[2 * where[region.index] + c2] = (region.lo[c2], region.hi[c2])
    with one_blas_thread():  # SLSQP's small dense solves: 10x the CPU with BLAS threads
        found = minimize(
            lambda z: arap_cost(full(z), P, MU, closed=True) / scale, start[free].ravel(),
            jac=lambda z: cost_gradient(full(z), P, free, MU, closed=True)[free].ravel() / scale,
            method="SLSQP", bounds=bounds,
            constraints=[{"type": "ineq", "fun": lambda z: segments(z)[0] - reach,
                          "jac": clear_jac},
                         {"type": "ineq", "fun": lambda z: [ball.radius ** 2 - np.sum(
                             (z[b: b + 2] - ball.center) ** 2)], "jac": ball_jac}],
            options={"ftol": 1e-14, "maxiter": 1000})
    assert found.success, found.message
    return full(found.x)


def test_small_loop_matches_a_dense_slsqp_solve():
    """n = 30: the closed result's cost equals that of SLSQP (from laplace's result, on
    the same constraints, the closing segment's clearance included) to 1e-6 relative."""
    P, text = wrap_problem(30, box=False)
    state, system = run(P, text)
    X = state.points
    assert segment_distances(X, system.obstacles[0], True)[0][-1] == pytest.approx(
        system.clearance, abs=1e-8)  # the closing segment touches the disc
    laplace, _ = run(P, text, stages=("laplace",))
    Z = _slsqp(P, system, laplace.points)
    ours, theirs = arap_cost(X, P, MU, closed=True), arap_cost(Z, P, MU, closed=True)
    assert ours == pytest.approx(theirs, rel=1e-6)
    assert ours <= theirs * (1 + 1e-9)
    np.testing.assert_allclose(X, Z, atol=1e-4 * np.ptp(P))


def test_interior_point_fallback_on_a_loop(monkeypatch):
    """Every constrained step through the interior-point QP (the active set made to give
    up): the wrapped Jacobian on the loop's samples reaches the active set's optimum."""
    import laptraj.solvers.arap.constrained as constrained

    P, text = wrap_problem(60, box=False)
    exact, system = run(P, text)
    import laptraj.solvers.qp as qp

    monkeypatch.setattr(constrained, "_active_set", lambda *args, **kwargs: None)
    solved = []
    solve = qp.solve

    def counted(problem, halfspaces=None, least_squares=None):
        out = solve(problem, halfspaces, least_squares)
        if least_squares is not None:  # arap's steps (laplace's QPs have none)
            solved.append(out[1]["solver"])
        return out

    monkeypatch.setattr(qp, "solve", counted)
    state, _ = run(P, text)
    assert solved and set(solved) == {"banded interior point"}  # the loop's band, no Clarabel
    X = state.points
    assert state.reports[-1].figures["converged"]
    assert_meets_loop(system, X)
    assert arap_cost(X, P, MU, closed=True) == pytest.approx(
        arap_cost(exact.points, P, MU, closed=True), rel=1e-6)


def test_coarse_to_fine_on_a_loop(monkeypatch):
    """A long loop is solved coarse to fine (here from 100 samples): the coarse level is a
    loop, its move interpolated periodically; the result is clear and a first-order point
    (another local minimum than the single level's here: 4% above it, the same
    contacts)."""
    import laptraj.solvers.arap.constrained as constrained

    P, text = wrap_problem(240)
    single, system = run(P, text)  # one level
    monkeypatch.setattr(constrained, "MULTILEVEL_SIZE", 100)
    calls = []
    descend = constrained._descend

    def counted(start, *args, **kwargs):
        calls.append(len(start))
        return descend(start, *args, **kwargs)

    monkeypatch.setattr(constrained, "_descend", counted)
    state, _ = run(P, text)
    assert min(calls) < 100 < max(calls)  # the coarse loop ran
    X = state.points
    assert state.reports[-1].figures["converged"]
    assert_meets_loop(system, X)
    cost = arap_cost(X, P, MU, closed=True)
    assert cost <= 1.1 * arap_cost(single.points, P, MU, closed=True)
    assert cost <= 0.1 * state.reports[-1].figures["cost_start"]
    free = free_of(system, len(P))
    assert kkt_residual(system, X, P, free, closed=True)[0] <= 1e-4
    assert probe_lowers(system, X, P, free, np.random.default_rng(7), trials=30,
                        closed=True) == 0


def test_golden_closed_default_pipeline_case_meets_every_constraint():
    """tests/golden/edit_closed_obstacles_default: `laptraj edit` of a closed wavy loop
    with a disc across its closing segment, a box, a tolerance ball and a region, the
    default stages (align, laplace, arap)."""
    from pathlib import Path

    from laptraj import read_constraints, resolve

    case = Path(__file__).resolve().parent.parent / "golden" / "edit_closed_obstacles_default"
    assert (case / "command").read_text().split() == ["edit", "loop.csv", "-c", "moves.yaml"]
    P = np.loadtxt(case / "loop.csv", delimiter=",", skiprows=1)
    np.testing.assert_allclose(P, wavy_loop(150), atol=1e-6)
    out = np.loadtxt(case / "expected.csv", delimiter=",", skiprows=1)
    trajectory = Trajectory(("x", "y"), P, None)
    with open(case / "moves.yaml") as f:
        system = resolve(read_constraints(f, "moves.yaml"), trajectory)
    assert system.closed
    for ob in system.obstacles:  # the recorded loop runs through both
        assert segment_distances(P, ob, True)[0].min() < 0
    assert segment_distances(P, system.obstacles[0], True)[0][-1] < 0  # the closing one
    assert_meets_loop(system, out)
    laplace = run_pipeline(build_pipeline(stages=["align", "laplace"]), trajectory, system)
    assert arap_cost(out, laplace.reference, MU, closed=True) < 0.1 * arap_cost(
        laplace.points, laplace.reference, MU, closed=True)


def test_three_dimensional_loop_with_spheres_across_it():
    """d = 3 (the cone rows of eq 17 on a loop): spheres across the closing segment and a
    third of the way round, a moved target and a tolerance ball; the loop twists clear of
    both to eq 21's rounding floor."""
    n = 90
    t = np.linspace(0, 2 * np.pi, n, endpoint=False) + 2 * np.pi / n
    P = np.column_stack([10 * np.cos(t), 10 * np.sin(t), 2 * np.sin(3 * t)])
    w, q = (0.5 * (P[-2] + P[-1])).tolist(), P[n // 3].tolist()
    text = (f"constraints:\n- {{index: {n // 8}, offset: [0.5, 0.5, 0.5]}}\n"
            f"- {{index: {n // 2}, offset: [0, 0.5, -0.5], tolerance: 0.3}}\n"
            f"obstacles:\n- sphere: {{center: [{w[0]!r}, {w[1]!r}, {w[2]!r}], radius: 1.5}}\n"
            f"- sphere: {{center: [{q[0]!r}, {q[1]!r}, {q[2]!r}], radius: 1.0}}\n"
            "clearance: 0.05\nclosed: true\n")
    system = system_of(text, P)
    trajectory = Trajectory(("x", "y", "z"), P, None)
    state = run_pipeline(build_pipeline(stages=["laplace", "arap"]), trajectory, system)
    X = state.points
    f = state.reports[-1].figures
    assert f["converged"] and f["constraints_active"]
    assert_meets_loop(system, X)
    for ob in system.obstacles:  # both held the descent
        assert segment_distances(X, ob, True)[0].min() == pytest.approx(system.clearance,
                                                                         abs=1e-8)
    assert f["cost_end"] <= 1e-12 * f["cost_start"]


def test_inactive_constraints_on_a_loop_give_the_unconstrained_loop_result():
    """Bounds and an obstacle that the unconstrained loop optimum keeps clear of: the result
    is arap(closed=True)'s, bit for bit; and a closed reference with them and no target
    comes out of the default pipeline unchanged."""
    from laptraj.solvers.arap import arap

    n = 80
    P = wavy_loop(n)
    kept = ("bounds: {min: [-100, -100], max: [100, 100]}\n"
            "obstacles:\n- sphere: {center: [0, 0], radius: 2}\nclosed: true\n")
    text = "constraints:\n- {index: 0, offset: [0.5, 0.3]}\n- {index: 40, offset: [0, 0]}\n" + kept
    state, system = run(P, text)
    laplace, _ = run(P, text, stages=("laplace",))
    expected = arap(laplace.points, P, system.indices, mu=MU, closed=True)
    np.testing.assert_array_equal(state.points, expected)
    assert state.reports[-1].figures["constraints_active"] is False
    system = system_of(kept, P)
    trajectory = Trajectory(("x", "y"), P, None)
    default = run_pipeline(build_pipeline(), trajectory, system)
    np.testing.assert_array_equal(default.points, P)


def test_lasa_demo_closed_with_discs_across_the_path_and_the_closing_segment():
    """Real data: LASA GShape demo 0 (every 5th sample) taken as a loop (its closing
    segment, from the end back to the start, is 17% of the path's length), a disc across
    the recorded path and one across the closing segment, a moved target and a tolerance
    goal, the default pipeline; both discs hold the result, which is clear and a
    first-order point."""
    from tests.lasa import lasa_demo

    P = lasa_demo("GShape", 0)[0][::5]
    n = len(P)
    m, c, q = P[int(0.6 * n)], 0.5 * (P[0] + P[-1]), P[n // 3]
    text = (f"constraints:\n- {{index: {n // 3}, position: [{q[0] + 1:.4f}, {q[1]:.4f}]}}\n"
            "- {index: -1, position: [0.5, 0.5], tolerance: 2.0}\n"
            f"obstacles:\n- sphere: {{center: [{m[0]:.4f}, {m[1]:.4f}], radius: 2.0}}\n"
            f"- sphere: {{center: [{c[0]:.4f}, {c[1]:.4f}], radius: 1.0}}\n"
            "clearance: 0.2\nclosed: true\n")
    system = system_of(text, P)
    trajectory = Trajectory(("x", "y"), P, None)
    for ob in system.obstacles:  # the recorded loop runs through both
        assert segment_distances(P, ob, True)[0].min() < 0
    state = run_pipeline(build_pipeline(), trajectory, system)
    X, R = state.points, state.reference
    f = state.reports[-1].figures
    assert f["converged"] and f["constraints_active"]
    assert_meets_loop(system, X)
    touching = [segment_distances(X, ob, True)[0] <= system.clearance + 1e-8
                for ob in system.obstacles]
    assert touching[0].any() and touching[1][n - 1]  # the closing segment on its disc
    assert f["cost_end"] <= 0.02 * f["cost_start"]
    free = free_of(system, n)
    assert kkt_residual(system, X, R, free, closed=True)[0] <= 1e-4
    assert probe_lowers(system, X, R, free, np.random.default_rng(1), trials=30,
                        closed=True) == 0
