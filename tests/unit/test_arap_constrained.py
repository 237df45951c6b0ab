"""Relaxed ARAP under tolerance balls, regions, bounds, directions and obstacles.

Every result is checked geometrically (brute-force clearance of samples and
of points along every segment, every convex block) and for local optimality:
the KKT conditions with non-negative multipliers of the active constraints
(fitted by NNLS to the cost's gradient, an independent computation) and a
finite-difference probe (no feasible small step lowers the cost).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.optimize import nnls

from laptraj import ConstraintError, Trajectory
from laptraj.constraints.check import worst
from laptraj.errors import ConvergenceWarning, InputError
from laptraj.pipeline import build_pipeline, run_pipeline
from laptraj.solvers.arap import arap, arap_constrained, arap_cost, cost_gradient
from laptraj.solvers.obstacles import segment_distances
from tests.constraint_problems import lowering_steps
from tests.unit.test_constrained_laplace import (
    CONVEX,
    OBSTACLES,
    brute_clearance,
    straight,
    system_of,
    wave,
)

pytest.importorskip("clarabel", reason="clarabel is a test dependency (the 'test' extra)")

MU = 0.1


def edit(P, text, stages=("laplace", "arap"), **arap_params):
    traj = Trajectory(tuple("xyz"[: P.shape[1]]), P, None)
    system = system_of(text, P)
    params = {"arap": arap_params} if arap_params else None
    state = run_pipeline(build_pipeline(stages=list(stages), overrides=params), traj, system)
    return state, system


def assert_meets(system, X):
    for kind, v in worst(system, X).items():
        assert v.amount <= v.slack, (kind, v)
    for ob in system.obstacles:
        assert brute_clearance(X, ob) >= system.clearance - 1e-9 * max(system.clearance, 1.0)


def active_gradients(system, X, free, tol, closed=False):
    """Columns: gradients (on the free samples) of the active constraints written g(X) >= 0.

    Equality-like rows (directions across) come as +/- pairs. ``closed``: a loop (the
    segment from the last sample to the first is one more, a direction may be at the last).
    """
    n, d = X.shape
    cols = []

    def column(parts):
        v = np.zeros((n, d))
        for i, g in parts:
            v[i] += g
        return (v * free[:, None]).ravel()

    for b in system.balls:
        off = X[b.index] - b.center
        if np.linalg.norm(off) >= b.radius - tol:
            cols.append(column([(b.index, -off / np.linalg.norm(off))]))
    boxes = [(r.lo, r.hi, [r.index]) for r in system.regions]
    if system.bounds is not None:
        boxes.append((system.bounds.lo, system.bounds.hi, range(n)))
    for lo, hi, idx in boxes:
        for i in idx:
            for c in range(d):
                e = np.eye(d)[c]
                if X[i, c] <= lo[c] + tol:
                    cols.append(column([(i, e)]))
                if X[i, c] >= hi[c] - tol:
                    cols.append(column([(i, -e)]))
    for dr in system.directions:
        i, j = dr.index, (dr.index + 1) % n
        for e in np.linalg.svd(np.eye(d) - np.outer(dr.unit, dr.unit))[0][:, : d - 1].T:
            cols += [column([(j, e), (i, -e)]), column([(j, -e), (i, e)])]
    for ob in system.obstacles:
        dist, nearest, t = segment_distances(X, ob, closed)
        for k in np.flatnonzero(dist <= system.clearance + tol):
            q = nearest[k]  # the segment's point nearest to the obstacle
            normal = q - (ob.center if ob.shape == "sphere" else np.clip(q, ob.lo, ob.hi))
            normal /= np.linalg.norm(normal)
            cols.append(column([(k, (1 - t[k]) * normal), ((k + 1) % n, t[k] * normal)]))
    return np.array(cols).T if cols else np.zeros((n * d, 0))


def kkt_residual(system, X, P, free, closed=False):
    """Relative residual of grad f = sum lambda_k grad g_k, lambda >= 0 (NNLS)."""
    g = cost_gradient(X, P, free, MU, closed).ravel()
    G = active_gradients(system, X, free, 1e-7 * np.ptp(P), closed)
    if G.shape[1] == 0:
        return float(np.linalg.norm(g)), float(np.linalg.norm(g))
    _, residual = nnls(G, g, maxiter=50 * G.shape[1])
    return residual / np.linalg.norm(g), float(np.linalg.norm(g))


def probe_lowers(system, X, P, free, rng, trials=120, closed=False):
    """How many random small feasible steps lower the cost (relative 1e-9)."""
    f0 = arap_cost(X, P, MU, closed)

    def lowers(Y):
        return (all(w.amount <= 0 for w in worst(system, Y).values())
                and arap_cost(Y, P, MU, closed) < f0 * (1 - 1e-9))

    return lowering_steps(X, free, rng, trials, lowers, scale=np.ptp(P))


CASES = {
    "obstacles": (straight, OBSTACLES),
    "convex": (wave, CONVEX),
    "convex+sphere": (wave, CONVEX.replace("[22, 2], tolerance: 0.5", "[22, 2], tolerance: 0.2")
                      + "obstacles:\n- sphere: {center: [13.5, -0.5], radius: 1}\n"
                      "clearance: 0.1\n"),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_result_meets_every_constraint_and_is_a_local_optimum(name):
    make, text = CASES[name]
    P = make()
    state, system = edit(P, text)
    X = state.points
    report = state.reports[-1].figures
    assert report["converged"] and report["constraints_active"]
    assert_meets(system, X)
    np.testing.assert_array_equal(X[system.indices], system.targets)
    # never worse than laplace's result, and much better here
    laplace_cost = arap_cost(state.reports and run_pipeline(
        build_pipeline(stages=["laplace"]), Trajectory(tuple("xy"), P, None), system).points,
        P, MU)
    assert report["cost_end"] <= 0.9 * laplace_cost
    assert arap_cost(X, P, MU) == pytest.approx(report["cost_end"], rel=1e-12)
    free = np.ones(len(P), dtype=bool)
    free[system.indices] = False
    residual, gnorm = kkt_residual(system, X, P, free)
    assert gnorm > 1e-3  # the constraints hold the gradient: not an unconstrained optimum
    assert residual <= 1e-4
    assert probe_lowers(system, X, P, free, np.random.default_rng(5)) == 0


def test_probe_and_kkt_see_a_point_that_is_not_optimal():
    """The checks above can fail: laplace's result is feasible but not ARAP-optimal."""
    P = straight()
    system = system_of(OBSTACLES, P)
    traj = Trajectory(("x", "y"), P, None)
    X = run_pipeline(build_pipeline(stages=["laplace"]), traj, system).points
    free = np.ones(len(P), dtype=bool)
    free[system.indices] = False
    assert kkt_residual(system, X, P, free)[0] > 0.1
    # the probe finds lower feasible points near the optimum moved off it
    Z, _ = edit(P, OBSTACLES)
    Z = np.array(Z.points)
    Z[5:8, 1] += 0.05
    assert probe_lowers(system, Z, P, free, np.random.default_rng(5), trials=50) > 0


def test_inactive_constraints_give_todays_arap_result():
    """Bounds and an obstacle the unconstrained optimum keeps clear of: today's arap."""
    P = wave()
    text = ("constraints:\n- {index: 0, position: [0, 0]}\n- {index: -1, position: [22, 2]}\n"
            "- {index: 20, position: [9, 3]}\n"
            "bounds: {min: [-100, -100], max: [100, 100]}\n"
            "obstacles:\n- sphere: {center: [10, -20], radius: 1}\n")
    state, system = edit(P, text)
    start = run_pipeline(build_pipeline(stages=["laplace"]),
                         Trajectory(("x", "y"), P, None), system).points
    expected = arap(start, P, system.indices, mu=MU)
    np.testing.assert_array_equal(state.points, expected)
    assert state.reports[-1].figures["constraints_active"] is False
    # and the equality-only pipeline (banded laplace) agrees to the solvers' tolerance
    eq_only = system_of(text.split("bounds")[0], P)
    plain = run_pipeline(build_pipeline(stages=["laplace", "arap"]),
                         Trajectory(("x", "y"), P, None), eq_only).points
    np.testing.assert_allclose(state.points, plain, atol=1e-6 * np.ptp(P))


def test_three_dimensional_spheres_across_the_path():
    s = np.linspace(0.0, 1.0, 60)
    P = np.column_stack([20 * s, 3 * np.sin(5 * s), 2 * np.cos(3 * s)])
    c1, c2 = (P[20] + [0, 0.3, 0]).tolist(), P[40].tolist()
    text = (f"constraints:\n- {{index: 0, position: [0, 0, 2]}}\n"
            f"- {{index: -1, position: [20, 1, -1], tolerance: 0.3}}\n"
            f"obstacles:\n- sphere: {{center: [{c1[0]!r}, {c1[1]!r}, {c1[2]!r}], radius: 1.0}}\n"
            f"- sphere: {{center: [{c2[0]!r}, {c2[1]!r}, {c2[2]!r}], radius: 0.7}}\n"
            "clearance: 0.05\n")
    state, system = edit(P, text)
    assert_meets(system, state.points)
    f = state.reports[-1].figures
    assert f["converged"] and f["cost_end"] < 1e-3 * f["cost_start"]


def test_iteration_limit_warns_and_keeps_a_feasible_iterate():
    P = straight()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        state, system = edit(P, OBSTACLES, max_iterations=2)
    assert any(issubclass(w.category, ConvergenceWarning) and "obstacle constraints did not "
               "converge in 2 iterations" in str(w.message) for w in caught)
    f = state.reports[-1].figures
    assert not f["converged"] and f["stop"] == "iteration limit"
    assert f["cost_end"] < f["cost_start"]
    assert_meets(system, state.points)


@pytest.mark.parametrize("method", ["svd", "relaxed-fast"])
@pytest.mark.parametrize("text, kind", [
    (OBSTACLES, "obstacle"),
    ("constraints:\n- {index: 0, position: [0, 0]}\n- {index: -1, position: [20, 1], "
     "tolerance: 0.1}\n", "ball"),
    ("constraints:\n- {index: 0, position: [0, 0]}\n- {index: 5, region: "
     "{min: [0, 0], max: [1, 1]}}\n", "region"),
])
def test_other_arap_methods_refuse_inequality_kinds_naming_kind_and_method(method, text, kind):
    with pytest.raises(ConstraintError,
                       match=rf"stage 'arap' with method '{method}' does not support {kind} "
                             "constraints"):
        edit(straight(), text, method=method)


def test_smooth_refuses_inequality_kinds():
    with pytest.raises(ConstraintError, match=r"c.yaml:5: obstacles\[0\]: stage 'smooth' does "
                                              "not support obstacle constraints"):
        edit(straight(), OBSTACLES, stages=("laplace", "smooth"))


def test_bad_input_is_an_error():
    P = straight()
    system = system_of(OBSTACLES, P)
    with pytest.raises(InputError, match="reference"):
        arap_constrained(P, P[:-1], system.indices, system)
    with pytest.raises(InputError, match="mu"):
        arap_constrained(P, P, system.indices, system, mu=-1.0)
    with pytest.raises(ConstraintError, match="out of range"):
        arap_constrained(P, P, [len(P)], system)


def test_golden_default_pipeline_case_is_lasa_data_and_meets_every_constraint():
    """tests/golden/edit_obstacles_default: LASA Angle demo 0, `laptraj edit` with two
    obstacles across the path, a tolerance goal and the default stages."""
    from pathlib import Path

    from laptraj import read_constraints, resolve
    from tests.lasa import lasa_demo

    case = Path(__file__).resolve().parent.parent / "golden" / "edit_obstacles_default"
    data = np.loadtxt(case / "angle.csv", delimiter=",", skiprows=1)
    P, t = lasa_demo("Angle", 0)
    np.testing.assert_array_equal(data[:, 1:], P[::5])
    np.testing.assert_array_equal(data[:, 0], t[::5])
    assert (case / "command").read_text().split() == ["edit", "angle.csv", "-c", "moves.yaml"]
    out = np.loadtxt(case / "expected.csv", delimiter=",", skiprows=1)[:, 1:]
    traj = Trajectory(("x", "y"), data[:, 1:], None)
    with open(case / "moves.yaml") as f:
        system = resolve(read_constraints(f, "moves.yaml"), traj)
    for ob in system.obstacles:  # the recorded path runs through both
        assert segment_distances(data[:, 1:], ob)[0].min() < 0
    assert_meets(system, out)
    laplace = run_pipeline(build_pipeline(stages=["align", "laplace"]), traj, system)
    assert arap_cost(out, laplace.reference, MU) < 0.01 * arap_cost(laplace.points,
                                                                     laplace.reference, MU)


@pytest.mark.parametrize("method", ["svd", "relaxed-fast"])
def test_other_arap_methods_refuse_inequality_kinds_on_a_closed_path(method):
    """On a loop, as on an open path, only method relaxed keeps the inequality kinds."""
    t = np.linspace(0, 2 * np.pi, 30, endpoint=False)
    P = np.column_stack([np.cos(t), np.sin(2 * t)])
    text = ("constraints:\n- {index: 0, position: [1.2, 0]}\n"
            "bounds: {min: [-2, -2], max: [2, 2]}\nclosed: true\n")
    with pytest.raises(ConstraintError, match=rf"c.yaml:3: bounds: stage 'arap' with method "
                                              rf"'{method}' does not support bounds "
                                              "constraints"):
        edit(P, text, method=method)


@pytest.mark.parametrize("d", [1, 2, 3])
def test_lower_bounds_from_coordinate_rows_are_the_row_major_ones_bit_for_bit(d):
    from laptraj.constraints.system import Obstacle
    from laptraj.solvers.arap.constrained import (
        _chord_rows,
        _chords,
        _lower_bounds,
        _lower_bounds_rows,
    )

    rng = np.random.default_rng(d)
    points = np.cumsum(rng.normal(0, 1, (500, d)), axis=0) * np.exp(rng.normal(0, 2, (500, 1)))
    mid, half = _chords(points, False)
    for closed in (False, True):
        rows, halves = _chord_rows(points, closed)
        want = _chords(points, closed)
        assert np.array_equal(rows.T, want[0]) and np.array_equal(halves, want[1])
    for ob in (Obstacle("sphere", "s", center=rng.normal(0, 1, d), radius=0.8),
               Obstacle("box", "b", lo=-np.ones(d), hi=np.linspace(1.0, 2.0, d))):
        want = _lower_bounds((mid, half), ob)
        assert np.array_equal(_lower_bounds_rows(np.ascontiguousarray(mid.T), half, ob), want)
        # and a lower bound indeed: no sample of a segment is nearer
        assert np.all(ob.distance(points[:-1]) >= want - 1e-12)
