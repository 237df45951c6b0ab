"""Laplacian editing on a loop (``closed: true``) with position constraints only.

The direct banded solve (:mod:`laptraj.solvers.cyclic_banded`) is checked
against an exact rational reference (the normal equations of the same
objective, eliminated in :class:`fractions.Fraction` arithmetic: an
independent formulation, free of rounding) and against the Clarabel path it
replaces; that it never imports Clarabel is checked in a fresh interpreter.
"""

from __future__ import annotations

import io
import subprocess
import sys
from fractions import Fraction

import numpy as np
import pytest

from laptraj import Trajectory, read_constraints, resolve
from laptraj.solvers import qp
from laptraj.solvers.constrained import coefficients, laplace_constrained


def loop(n, seed=0):
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False) + 0.2 * rng.random(n)
    return np.column_stack([5.0 * np.cos(t), 2.0 * np.sin(2.0 * t)])


def system_of(P, indices, targets, weights=None):
    lines = ["closed: true", "constraints:"]
    for j, (i, c) in enumerate(zip(indices, targets, strict=True)):
        w = "" if weights is None else f", weight: {float(weights[j])!r}"
        lines.append(f"  - {{index: {int(i)}, position: [{float(c[0])!r}, {float(c[1])!r}]{w}}}")
    text = "\n".join(lines) + "\n" if len(indices) else "closed: true\n"
    return resolve(read_constraints(io.StringIO(text), "c.yaml"), Trajectory(("x", "y"), P, None))


def exact_optimum(P, a, b, indices, targets, penalties=None):
    """argmin ||L D||^2 (+ sum p^2 |D_c - shift_c|^2), D_c = shift_c when hard; exact."""
    n, d = P.shape
    F = Fraction
    L = [[F(0)] * n for _ in range(n)]
    for i in range(n):
        L[i][i] += 1
        L[i][(i - 1) % n] -= F(float(a[i]))
        L[i][(i + 1) % n] -= F(float(b[i]))
    M = [[sum((L[r][i] * L[r][j] for r in range(n) if L[r][i] and L[r][j]), F(0))
          for j in range(n)] for i in range(n)]
    shifts = {int(i): [F(float(t)) - F(float(p)) for t, p in zip(targets[j], P[i], strict=True)]
              for j, i in enumerate(indices)}
    rhs = [[F(0)] * d for _ in range(n)]
    if penalties is not None:
        for j, i in enumerate(indices):
            w2 = F(float(penalties[j])) ** 2
            M[i][i] += w2
            rhs[i] = [w2 * s for s in shifts[i]]
        unknowns = list(range(n))
    else:
        unknowns = [i for i in range(n) if i not in shifts]
        for i in unknowns:
            rhs[i] = [-sum((M[i][c] * shifts[c][q] for c in shifts), F(0)) for q in range(d)]
    A = [[M[i][j] for j in unknowns] + rhs[i] for i in unknowns]
    m = len(unknowns)
    for col in range(m):  # Gauss-Jordan, exact
        piv = next(r for r in range(col, m) if A[r][col] != 0)
        A[col], A[piv] = A[piv], A[col]
        inv = 1 / A[col][col]
        A[col] = [v * inv for v in A[col]]
        for r in range(m):
            if r != col and A[r][col] != 0:
                f = A[r][col]
                A[r] = [v - f * u for v, u in zip(A[r], A[col], strict=True)]
    D = np.zeros((n, d))
    for i, s in shifts.items():
        D[i] = [float(v) for v in s]
    for row, i in enumerate(unknowns):
        D[i] = [float(v) for v in A[row][m:]]
    return P + D


CASES = {
    "one constraint": [4],
    "neighbours": [5, 6],
    "neighbours across the seam": [0, 12],
    "spread": [1, 5, 9],
    "all but one": [i for i in range(13) if i != 7],
}


@pytest.mark.parametrize("weights", ["uniform", "scale"])
@pytest.mark.parametrize("hard", [True, False])
@pytest.mark.parametrize("case", sorted(CASES))
def test_direct_loop_solve_is_the_exact_optimum(case, hard, weights):
    n = 13
    P = loop(n)
    rng = np.random.default_rng(len(case))
    indices = np.array(CASES[case])
    targets = P[indices] + rng.normal(scale=0.7, size=(len(indices), 2))
    penalties = None if hard else rng.uniform(0.3, 3.0, len(indices))
    system = system_of(P, indices, targets, penalties)
    points, figures = laplace_constrained(P, system, hard=hard, weights=weights)
    # The reduction to the constrained samples needs 3 free ones ("all but one" has 1).
    path = "banded" if n - len(indices) < 3 else "reduced"
    assert figures["solver"] == f"cyclic {path} (direct)"
    a, b = coefficients(P, weights, True)
    exact = exact_optimum(P, a, b, system.indices, system.targets,
                          None if hard else system.weights)
    edit = np.abs(exact - P).max()
    assert edit > 0.01
    assert np.abs(points - exact).max() <= 1e-10 * edit
    if hard:
        np.testing.assert_array_equal(points[system.indices], system.targets)


@pytest.mark.parametrize(("n", "indices"), [(3, [1]), (3, [0, 2]), (4, [2]), (4, [0, 1, 3])])
@pytest.mark.parametrize("hard", [True, False])
def test_direct_solve_on_the_smallest_loops(n, indices, hard):
    P = loop(n, seed=n)
    targets = P[indices] + 0.5
    penalties = None if hard else [2.0] * len(indices)
    system = system_of(P, indices, targets, penalties)
    points, _ = laplace_constrained(P, system, hard=hard, weights="scale")
    a, b = coefficients(P, "scale", True)
    exact = exact_optimum(P, a, b, system.indices, system.targets,
                          None if hard else system.weights)
    assert np.abs(points - exact).max() <= 1e-10 * np.abs(exact - P).max()


def test_direct_loop_solve_with_a_long_stretch_and_a_stiff_soft_row():
    n = 40
    P = loop(n, seed=3)
    indices = np.array([3, 4, 20])
    targets = P[indices] + np.array([[0.5, -0.2], [0.4, 0.1], [-1.0, 0.3]])
    system = system_of(P, indices, targets, [1e6, 0.5, 2.0])
    a, b = coefficients(P, "uniform", True)
    for hard in (True, False):
        points, _ = laplace_constrained(P, system, hard=hard)
        exact = exact_optimum(P, a, b, system.indices, system.targets,
                              None if hard else system.weights)
        assert np.abs(points - exact).max() <= 1e-10 * np.abs(exact - P).max()


@pytest.mark.parametrize("weights", ["uniform", "scale"])
@pytest.mark.parametrize("hard", [True, False])
@pytest.mark.parametrize("indices", [[0, 1, 1700, 4999], [300, 2500, 2501]],
                         ids=["neighbours across the seam", "cut inside"])
def test_loop_reduction_matches_the_banded_solve(indices, hard, weights):
    # Stretches of up to 3300 samples; the two direct solves share no step.
    from laptraj.solvers.cyclic_banded import (
        CyclicBandedLaplace,
        CyclicReducedLaplace,
        loop_edges,
        loop_solver,
    )

    n = 5000
    rng = np.random.default_rng(7)
    t = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False) + (0.5 / n) * rng.random(n)
    P = np.column_stack([5.0 * np.cos(t), 2.0 * np.sin(2.0 * t)])  # uneven spacing
    indices = np.array(indices)
    rng = np.random.default_rng(len(indices))
    shifts = rng.normal(scale=0.5, size=(len(indices), 2))
    penalties = None if hard else rng.uniform(0.5, 50.0, len(indices))
    a, b = coefficients(P, weights, True)
    edges = loop_edges(P, weights)
    solver = loop_solver(a, b, edges, indices, penalties)
    assert isinstance(solver, CyclicReducedLaplace)
    reduced = solver.solve(shifts)
    banded = CyclicBandedLaplace(a, b, indices, penalties).solve(shifts)
    assert np.abs(banded).max() > 0.1
    assert np.abs(reduced - banded).max() <= 1e-11 * np.abs(banded).max()
    # Many constrained samples: the banded solve.
    many = np.arange(0, n, n // 70)
    assert isinstance(loop_solver(a, b, edges, many), CyclicBandedLaplace)


def test_direct_loop_solve_agrees_with_the_clarabel_path():
    pytest.importorskip("clarabel")
    n = 200
    P = loop(n, seed=5)
    indices = np.array([0, 1, 70, 150, 199])
    rng = np.random.default_rng(9)
    targets = P[indices] + rng.normal(size=(5, 2))
    system = system_of(P, indices, targets)
    for weights in ("uniform", "scale"):
        points, figures = laplace_constrained(P, system, weights=weights)
        a, b = coefficients(P, weights, True)
        problem = qp.Problem(P, a, b, np.ones(n, dtype=bool), closed=True,
                             fixed=system.indices, fixed_targets=system.targets)
        clarabel_points, _ = qp.solve(problem)
        clarabel_points[system.indices] = system.targets
        edit = np.abs(points - P).max()
        assert np.abs(points - clarabel_points).max() <= 1e-7 * edit
        # The direct solve is the optimum: Clarabel's point is no better.
        assert figures["objective"] <= qp.objective(problem, clarabel_points) * (1 + 1e-12)


def test_all_samples_held_and_no_constraint():
    n = 9
    P = loop(n)
    targets = P + 0.25
    points, _ = laplace_constrained(P, system_of(P, np.arange(n), targets))
    np.testing.assert_array_equal(points, targets)
    points, figures = laplace_constrained(P, system_of(P, [], []))
    np.testing.assert_array_equal(points, P)
    assert figures["unchanged"]


def test_inequality_kinds_on_a_loop_take_the_interior_point_path():
    P = loop(20)
    text = ("closed: true\nconstraints:\n  - {index: 2, position: [1.0, 1.0]}\n"
            "  - {index: 9, position: [0.0, 0.0], tolerance: 0.1}\n")
    system = resolve(read_constraints(io.StringIO(text), "c.yaml"),
                     Trajectory(("x", "y"), P, None))
    _, figures = laplace_constrained(P, system)
    assert figures["solver"] == "banded interior point"


def test_the_loop_edit_does_not_import_clarabel(tmp_path):
    (tmp_path / "c.yaml").write_text("closed: true\nconstraints:\n"
                                     "  - {index: 3, position: [1.0, 2.0]}\n"
                                     "  - {index: 30, position: [-1.0, 0.5], weight: 2}\n")
    script = f"""
import sys, numpy as np
from laptraj import Trajectory, read_constraints, resolve
from laptraj.pipeline import build_pipeline, run_pipeline
t = np.linspace(0, 2 * np.pi, 50, endpoint=False)
traj = Trajectory(("x", "y"), np.column_stack([np.cos(t), np.sin(t)]), None)
with open({str(tmp_path / "c.yaml")!r}) as f:
    system = resolve(read_constraints(f, "c.yaml"), traj)
for hard in (True, False):
    pipeline = build_pipeline(stages=["laplace"], overrides={{"laplace": {{"hard": hard}}}})
    state = run_pipeline(pipeline, traj, system)
    assert state.reports[-1].figures["solver"] == "cyclic reduced (direct)"
    assert np.isfinite(state.points).all()
print(any(name.split(".")[0] == "clarabel" for name in sys.modules))
"""
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "False"
