"""Laplacian editing under convex constraints and obstacles.

Convex cases are checked against the same problem written in cvxpy (an
independent modelling of the objective and of every constraint); obstacle
cases geometrically (brute-force clearance of samples and of points along
every segment) and for local optimality (a finite-difference probe along
feasible directions).
"""

from __future__ import annotations

import io

import numpy as np
import pytest

from laptraj import ConstraintError, Trajectory, read_constraints, resolve
from laptraj.constraints.check import worst
from laptraj.pipeline import build_pipeline, run_pipeline
from laptraj.solvers import qp
from laptraj.solvers.constrained import laplace_constrained
from laptraj.solvers.obstacles import segment_distances
from tests.constraint_problems import lowering_steps, system_of, wave

cp = pytest.importorskip("cvxpy", reason="cvxpy is a test dependency (the 'test' extra)")


def cvxpy_optimum(points, system, closed=False, soft=None):
    """The same problem in cvxpy: minimise ||L (Y - P)||^2 under every constraint."""
    n, d = points.shape
    a = np.full(n, 0.5)
    if not closed:
        a[0], a[-1] = 0.0, 1.0
    L = qp.laplacian_operator(a, 1 - a, np.ones(n, dtype=bool), closed).toarray()
    Y = cp.Variable((n, d))
    cost = cp.sum_squares(L @ (Y - points))
    cons = []
    if soft is None:
        cons += [Y[i] == t for i, t in zip(system.indices, system.targets, strict=True)]
    else:
        cost = cost + sum(soft**2 * cp.sum_squares(Y[i] - t)
                          for i, t in zip(system.indices, system.targets, strict=True))
    cons += [cp.norm(Y[b.index] - b.center) <= b.radius for b in system.balls]
    cons += [Y[r.index] >= r.lo for r in system.regions] + [Y[r.index] <= r.hi
                                                           for r in system.regions]
    for dr in system.directions:
        w = Y[(dr.index + 1) % n] - Y[dr.index]
        basis = qp._complement(dr.unit)
        cons += [basis.T @ w == 0, w @ dr.unit >= 0]
    if system.bounds is not None:
        lo, hi = system.bounds.lo[None], system.bounds.hi[None]
        cons += [lo <= Y, hi >= Y]
    problem = cp.Problem(cp.Minimize(cost), cons)
    problem.solve(solver="CLARABEL", tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
    return problem.value, Y.value


CONVEX = """\
constraints:
  - {index: 0, position: [0, 0], direction: [1, 1]}
  - {index: -1, position: [22, 2], tolerance: 0.5}
  - {index: 20, region: {min: [9, -1], max: [10, 0]}}
bounds: {min: [-1, -3], max: [30, 2.5]}
"""


@pytest.mark.parametrize("closed", [False, True])
def test_convex_optimum_matches_cvxpy(closed):
    P = wave()
    text = CONVEX + ("closed: true\n" if closed else "")
    if closed:
        text = text.replace("direction: [1, 1]", "direction: [1, 0.2]")
    system = system_of(text, P)
    points, figures = laplace_constrained(P, system)
    value, Y = cvxpy_optimum(P, system, closed)
    assert figures["objective"] == pytest.approx(value, rel=1e-7)
    np.testing.assert_allclose(points, Y, atol=1e-4 * np.ptp(P))
    assert all(v.amount <= v.slack for v in worst(system, points).values())
    # the constraints are active: the problem is not the unconstrained one
    assert figures["objective"] > 1e-6
    np.testing.assert_array_equal(points[0], [0, 0])


def test_soft_targets_under_a_region_match_cvxpy():
    P = wave()
    system = system_of("constraints:\n- {index: -1, position: [22, 4]}\n"
                       "- {index: 10, region: {min: [4, 1], max: [5, 1.5]}}\n", P)
    points, figures = laplace_constrained(P, system, hard=False, omega=2.0)
    value, _ = cvxpy_optimum(P, system, soft=2.0)
    assert figures["objective"] == pytest.approx(value, rel=1e-7)


def test_reference_meeting_every_constraint_is_returned_unchanged():
    P = wave()
    system = system_of("constraints:\n- {index: 5, region: {min: [-100, -100], max: [100, 100]}}\n"
                       "closed: true\n", P)
    points, figures = laplace_constrained(P, system)
    np.testing.assert_array_equal(points, P)
    assert figures["unchanged"]


def test_infeasible_constraints_are_one_clear_error():
    P = wave()
    system = system_of("constraints:\n- {index: 0, position: [0, 0], direction: [1, 0]}\n"
                       "- {index: 1, region: {min: [0, 1], max: [1, 2]}}\n", P)
    with pytest.raises(ConstraintError, match="cannot all be met"):
        laplace_constrained(P, system)


def brute_clearance(points, obstacle, closed=False):
    """Smallest distance of 2001 points along every segment (and every sample)."""
    t = np.linspace(0.0, 1.0, 2001)[:, None, None]
    nxt = np.roll(points, -1, axis=0)
    if not closed:
        points, nxt = points[:-1], nxt[:-1]
    along = points[None] + t * (nxt - points)[None]
    return float(obstacle.distance(along.reshape(-1, points.shape[1])).min())


def straight(n=41):
    return np.column_stack([np.linspace(0.0, 20.0, n), np.zeros(n)])


OBSTACLES = """\
constraints:
  - {index: 0, position: [0, 0]}
  - {index: -1, position: [20, 0.5]}
obstacles:
  - sphere: {center: [10, 0], radius: 2}
  - box: {min: [14, -0.5], max: [15, 1.5]}
clearance: 0.25
"""


def objective(P, X):
    n = len(P)
    a = np.full(n, 0.5)
    a[0], a[-1] = 0.0, 1.0
    return qp.objective(qp.Problem(P, a, 1 - a, np.ones(n, dtype=bool)), X)


def test_path_through_obstacles_is_pushed_out_consistently_and_clear():
    P = straight()  # sample 20 sits exactly at the sphere's centre
    system = system_of(OBSTACLES, P)
    X, figures = laplace_constrained(P, system)
    assert figures["scp_converged"]
    for ob in system.obstacles:
        assert brute_clearance(X, ob) >= 0.25 - 1e-9 * 2
        assert segment_distances(X, ob)[0].min() >= 0.25 - 1e-9 * 2
    # one side for the whole crossing: every sample near the sphere on the same side
    near = np.abs(X[:, 0] - 10) < 2.5
    assert np.all(np.sign(X[near, 1]) == np.sign(X[20, 1]))
    assert np.linalg.norm(X[20] - [10, 0]) >= 2.25 - 1e-9
    # the iteration ended at a fixed point: its last change is below the test's tolerance
    assert figures["scp_objective_change"] <= 1e-8 and figures["scp_step"] <= 1e-5


def test_obstacle_result_is_a_local_optimum():
    P = straight()
    system = system_of(OBSTACLES, P)
    X, _ = laplace_constrained(P, system)
    f0 = objective(P, X)
    rng = np.random.default_rng(3)
    free = np.ones(len(P), dtype=bool)
    free[system.indices] = False

    def lowers(Y):
        clear = all(segment_distances(Y, ob)[0].min() >= 0.25 for ob in system.obstacles)
        return clear and objective(P, Y) < f0 * (1 - 1e-7)

    assert lowering_steps(X, free, rng, 200, lowers) == 0
    # and the probe can find lower feasible points near a point that is not optimal
    Z = X.copy()
    Z[5:8, 1] += 0.05
    fz = objective(P, Z)
    found = 0
    for _ in range(200):
        v = rng.standard_normal(X.shape) * free[:, None]
        Y = Z + 1e-3 * v / np.linalg.norm(v)
        if all(segment_distances(Y, ob)[0].min() >= 0.25 for ob in system.obstacles) and \
                objective(P, Y) < fz * (1 - 1e-7):
            found += 1
    assert found > 0


def test_lasa_demo_with_obstacles_across_the_recorded_path():
    from tests.lasa import lasa_demo

    P, _ = lasa_demo("Angle", 0)
    P = P[::4]  # 250 samples keep the test fast
    P0 = P[0].tolist()
    c1, c2 = P[75].tolist(), P[162].tolist()
    text = f"""constraints:
  - {{index: 0, position: [{P0[0]!r}, {P0[1]!r}]}}
  - {{index: -1, position: [1.0, 2.0], tolerance: 0.5}}
obstacles:
  - sphere: {{center: [{c1[0]!r}, {c1[1]!r}], radius: 2.0}}
  - box: {{min: [{c2[0] - 1:.17g}, {c2[1] - 1:.17g}], max: [{c2[0] + 1:.17g}, {c2[1] + 1:.17g}]}}
clearance: 0.1
"""
    t = Trajectory(("x", "y"), P, None)
    system = resolve(read_constraints(io.StringIO(text), "c.yaml"), t)
    state = run_pipeline(build_pipeline(stages=["align", "laplace"]), t, system)
    for ob in system.obstacles:
        assert brute_clearance(state.points, ob) >= 0.1 - 1e-9 * 2
    assert np.linalg.norm(state.points[-1] - [1.0, 2.0]) <= 0.5 * (1 + 1e-9)
    np.testing.assert_array_equal(state.points[0], P[0])
    assert state.reports[-1].figures["scp_converged"]


def test_accelerated_obstacle_iteration_reaches_the_plain_iterations_optimum(monkeypatch):
    """The accelerated linearisation point changes the path taken, not the fixed point.

    The benchmark's edit (LASA Angle, 1000 samples, a disc and a box across
    the recorded path, a tolerance goal): the plain iteration converges
    linearly there.
    """
    import laptraj.solvers.obstacles as obstacles
    from benchmarks.constraints_bench import _constraints, _demo

    P = _demo()
    system = system_of(_constraints(P), P)
    pipeline = build_pipeline(stages=["align", "laplace"])
    runs = {}
    for memory in (0, obstacles.MEMORY):
        monkeypatch.setattr(obstacles, "MEMORY", memory)
        state = run_pipeline(pipeline, Trajectory(("x", "y"), P, None), system)
        runs[memory] = state.points, state.reports[-1].figures
    (X0, plain), (X, fast) = runs[0], runs[obstacles.MEMORY]
    assert plain["scp_converged"] and fast["scp_converged"]
    assert fast["scp_iterations"] < plain["scp_iterations"]
    assert fast["objective"] == pytest.approx(plain["objective"], rel=1e-8)
    np.testing.assert_allclose(X, X0, atol=1e-4)
    for ob in system.obstacles:
        assert brute_clearance(X, ob) >= 0.1 - 1e-9 * 2


def test_convex_edit_needs_no_clarabel_and_its_fallback_names_the_install(monkeypatch):
    import sys

    from laptraj import InputError

    monkeypatch.setitem(sys.modules, "clarabel", None)
    P = wave()
    system = system_of(CONVEX, P)
    points, figures = laplace_constrained(P, system)
    assert figures["solver"] == "active set"
    assert all(v.amount <= v.slack for v in worst(system, points).values())
    problem = qp.Problem(P, np.full(len(P), 0.5), np.full(len(P), 0.5),
                         np.ones(len(P), dtype=bool), balls=system.balls)
    with pytest.raises(InputError, match=r"pip install 'laptraj\[constraints\]'"):
        qp.solve_clarabel(problem)


def run_edit(tmp_path, constraints, stages, points=None):
    from click.testing import CliRunner
    from laptraj_cli.main import cli

    P = straight() if points is None else points
    (tmp_path / "in.csv").write_text("x,y\n" + "".join(f"{x!r},{y!r}\n" for x, y in P.tolist()))
    (tmp_path / "c.yaml").write_text(constraints)
    out = tmp_path / "out.csv"
    result = CliRunner().invoke(cli, ["edit", str(tmp_path / "in.csv"), "-c",
                                      str(tmp_path / "c.yaml"), "--stages", stages, "-o", str(out)])
    return result, out


def test_edit_command_goes_around_obstacles(tmp_path):
    result, out = run_edit(tmp_path, OBSTACLES, "align,laplace")
    assert result.exit_code == 0, result.stderr
    X = np.loadtxt(out, delimiter=",", skiprows=1)
    system = system_of(OBSTACLES, straight())
    for ob in system.obstacles:
        assert brute_clearance(X, ob) >= 0.25 - 2e-9


def test_a_result_that_breaks_a_constraint_is_not_written(tmp_path):
    ok = ("constraints:\n- {index: 0, position: [0, 0]}\n- {index: -1, position: [40, 0]}\n"
          "bounds: {min: [-1, -1], max: [41, 1]}\n")
    result, out = run_edit(tmp_path, ok, "align")  # scaled along x: inside the bounds
    assert result.exit_code == 0, result.stderr
    out.unlink()
    text = ("constraints:\n- {index: 0, position: [0, 0]}\n- {index: -1, position: [20, 0]}\n"
            "- {index: 10, region: {min: [6, 0], max: [7, 1]}}\n")
    result, out = run_edit(tmp_path, text, "align")  # align leaves sample 10 at (5, 0)
    assert result.exit_code == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1
    assert "c.yaml:4: constraints[2]: sample 10 is 1 outside the region after stage 'align'" \
        in lines[0]
    assert not out.exists()


def test_closed_reference_without_constraints_is_returned_unchanged():
    t = np.linspace(0, 2 * np.pi, 30, endpoint=False)
    P = np.column_stack([np.cos(t), np.sin(2 * t)])
    traj = Trajectory(("x", "y"), P, None)
    system = resolve(read_constraints(io.StringIO("closed: true\n"), "c.yaml"), traj)
    state = run_pipeline(build_pipeline(stages=["laplace"]), traj, system)
    np.testing.assert_array_equal(state.points, P)


def test_metrics_report_clearance_and_violations():
    from pathlib import Path

    from click.testing import CliRunner
    from laptraj_cli.main import cli

    case = Path(__file__).resolve().parent.parent / "golden" / "edit_obstacles"
    runner = CliRunner()
    rows = {}
    for result in ("expected.csv", "path.csv"):
        out = runner.invoke(cli, ["metrics", str(case / "path.csv"), str(case / result), "-c",
                                  str(case / "moves.yaml"), "--format", "json"])
        assert out.exit_code == 0, out.stderr
        import json

        rows[result] = json.loads(out.stdout)
    assert rows["expected.csv"]["clearance_min"] == pytest.approx(0.1, abs=1e-9)
    assert rows["expected.csv"]["violation_obstacle"] == 0.0
    # the unedited path runs through the disc: negative clearance, a positive shortfall
    assert rows["path.csv"]["clearance_min"] < 0
    assert rows["path.csv"]["violation_obstacle"] == pytest.approx(
        0.1 - rows["path.csv"]["clearance_min"])


def test_plot_draws_obstacles_balls_regions_and_bounds():
    pytest.importorskip("matplotlib")
    from laptraj.plot import plot_trajectories

    P = wave()
    system = system_of(CONVEX + "obstacles:\n- sphere: {center: [5, 0], radius: 0.5}\n"
                       "- box: {min: [12, -3], max: [13, -2]}\n", P)
    figure = plot_trajectories(P, [P], system.indices, system.targets, system=system)
    (ax,) = figure.axes
    labels = {p.get_label() for p in ax.patches}
    assert {"obstacles", "tolerances", "regions", "bounds"} <= labels
    assert len(ax.patches) == 2 + 1 + 1 + 1


def test_retime_refuses_a_timed_motion_that_cuts_into_an_obstacle(tmp_path):
    from pathlib import Path

    from click.testing import CliRunner
    from laptraj_cli.main import cli

    case = Path(__file__).resolve().parent.parent / "golden" / "edit_obstacles"
    out = tmp_path / "timed.csv"
    args = ["edit", str(case / "path.csv"), "-c", str(case / "moves.yaml"), "--stages",
            "align,laplace,retime", "--duration", "3", "-o", str(out)]
    result = CliRunner().invoke(cli, args)
    # the edited path keeps 0.1 at its samples and segments; the quintic between them
    # bulges 0.0016 into the clearance of the disc
    assert result.exit_code == 1
    assert "moves.yaml:5: obstacles[0]: the timed motion between timed samples" in result.stderr
    assert "short by 0.0016" in result.stderr
    assert not out.exists()


def test_generic_least_squares_objective_matches_cvxpy():
    """qp.solve with a banded least-squares objective ||J u + r||^2 + diag u^2 (u = P' - P)."""
    import scipy.sparse as sp

    P = wave(30)
    n, d = P.shape
    rng = np.random.default_rng(7)
    # rows each touching three consecutive samples, as relaxed ARAP's Jacobian
    rows, cols, vals = [], [], []
    for t in range(n - 2):
        for k in range(2):
            c = np.arange(t * d, (t + 3) * d)
            rows += [2 * t + k] * len(c)
            cols += list(c)
            vals += list(rng.standard_normal(len(c)))
    J = sp.csr_matrix((vals, (rows, cols)), shape=(2 * (n - 2), n * d))
    r = rng.standard_normal(2 * (n - 2))
    diag = rng.uniform(0.1, 1.0, n * d)
    system = system_of(CONVEX, P)
    problem = qp.Problem(P, np.zeros(n), np.zeros(n), np.ones(n, dtype=bool),
                         fixed=system.indices, fixed_targets=system.targets,
                         balls=system.balls, regions=system.regions,
                         directions=system.directions, bounds=system.bounds)
    ls = qp.LeastSquares(J, r, diag, scale=1.0)
    X, info = qp.solve(problem, least_squares=ls)
    U = cp.Variable(n * d)
    Y = cp.reshape(U, (n, d), order="C") + P
    cons = [Y[i] == t for i, t in zip(system.indices, system.targets, strict=True)]
    cons += [cp.norm(Y[b.index] - b.center) <= b.radius for b in system.balls]
    cons += [Y[x.index] >= x.lo for x in system.regions]
    cons += [Y[x.index] <= x.hi for x in system.regions]
    for dr in system.directions:
        w = Y[dr.index + 1] - Y[dr.index]
        cons += [qp._complement(dr.unit).T @ w == 0, w @ dr.unit >= 0]
    lo, hi = system.bounds.lo[None], system.bounds.hi[None]
    cons += [lo <= Y, hi >= Y]
    ref = cp.Problem(cp.Minimize(cp.sum_squares(J @ U + r) + diag @ cp.square(U)), cons)
    ref.solve(solver="CLARABEL", tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
    assert info["status"] == "Solved"
    assert ls.value(X - P) == pytest.approx(ref.value, rel=1e-7)
    # the constraints are active: far from the unconstrained minimum
    free_value = float(r @ r - r @ (J @ np.linalg.solve(
        (J.T @ J).toarray() + np.diag(diag), J.T @ r)))
    assert ref.value > 1.01 * free_value
    np.testing.assert_array_equal(X[system.indices], system.targets)


INFEASIBLE = """constraints:
  - {index: 0, position: [0, 0]}
  - {index: 20, position: [4, 0], tolerance: 0.1}
  - {index: 20, region: {min: [8, 5], max: [9, 6]}}
"""


@pytest.mark.parametrize("with_clarabel", [True, False])
def test_infeasible_constraints_are_one_clear_error_with_or_without_clarabel(monkeypatch,
                                                                            with_clarabel):
    import sys

    from laptraj import ConstraintError

    P = np.column_stack([np.linspace(0, 10, 50), np.zeros(50)])
    system = system_of(INFEASIBLE, P)
    if with_clarabel:
        # Clarabel proves it: the ball and the box of sample 20 are 5 apart.
        with pytest.raises(ConstraintError, match="cannot all be met at once .*proved"):
            laplace_constrained(P, system)
        return
    monkeypatch.setitem(sys.modules, "clarabel", None)
    with pytest.raises(ConstraintError, match=r"probably cannot all be met at once; to decide "
                                              r"it, install the Clarabel solver: pip install "
                                              r"'laptraj\[constraints\]'"):
        laplace_constrained(P, system)
