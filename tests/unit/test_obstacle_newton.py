"""The obstacle loop's Newton point: its curvature terms against finite differences, and
the loop's optimum with and without it."""

from __future__ import annotations

import numpy as np
import pytest

from laptraj.constraints.system import Obstacle
from laptraj.solvers import obstacle_newton
from laptraj.solvers.obstacle_field import Field
from laptraj.solvers.obstacles import segment_distances


def _segment_distance(field_obstacle, flat: np.ndarray, d: int) -> float:
    """The exact distance of the one segment ``flat = (p_i, p_j)`` to the obstacle."""
    return float(segment_distances(flat.reshape(2, d), field_obstacle)[0][0])


def _fd_hessian(f, x: np.ndarray, h: float) -> np.ndarray:
    """Central second differences of ``f`` at ``x``."""
    m = len(x)
    out = np.zeros((m, m))
    for a in range(m):
        for b in range(m):
            ea, eb = np.eye(m)[a] * h, np.eye(m)[b] * h
            out[a, b] = (f(x + ea + eb) - f(x + ea - eb) - f(x - ea + eb)
                         + f(x - ea - eb)) / (4 * h * h)
    return out


@pytest.mark.parametrize("case", ["sphere-2d", "sphere-3d", "box-corner-2d", "box-edge-3d"])
def test_segment_hessian_is_the_second_derivative_of_the_segment_distance(case):
    """``min_t D((1 - t) p_i + t p_j)`` at an inner ``t``: the implicit-function Hessian."""
    if case == "sphere-2d":
        ob = Obstacle("sphere", "x", center=np.array([0.3, -1.0]), radius=0.8)
        seg = np.array([-0.5, 0.1, 0.7, 0.3])
    elif case == "sphere-3d":
        ob = Obstacle("sphere", "x", center=np.array([0.2, -1.0, 0.4]), radius=0.7)
        seg = np.array([-0.6, 0.2, 0.1, 0.8, 0.1, 0.9])
    elif case == "box-corner-2d":
        ob = Obstacle("box", "x", lo=np.array([-2.0, -2.0]), hi=np.array([0.0, 0.0]))
        seg = np.array([-0.4, 0.6, 0.7, -0.2])       # passes the corner (0, 0) outside it
    else:
        ob = Obstacle("box", "x", lo=np.array([-2.0, -2.0, -1.0]),
                      hi=np.array([0.0, 0.0, 1.0]))
        seg = np.array([-0.4, 0.6, 0.1, 0.7, -0.2, 0.3])  # near the edge x = y = 0
    d = len(seg) // 2
    field = Field([ob])
    dist, near, t = (a[0] for a in segment_distances(seg.reshape(2, d), ob))
    assert 0.05 < t < 0.95 and dist > 0.1
    found = obstacle_newton._curvature(field, near, 0, clearance=0.1)
    assert found is not None
    reach, normal, hess = found
    assert abs(reach - dist) <= 1e-12 * dist
    mine = obstacle_newton._segment_hessian(float(t), seg[d:] - seg[:d], normal, hess)
    theirs = _fd_hessian(lambda x: _segment_distance(ob, x, d), seg, 1e-4)
    np.testing.assert_allclose(mine, theirs, atol=1e-5 * np.abs(theirs).max())


def test_curvature_is_none_at_a_sharp_edge_and_zero_on_a_face():
    ob = Obstacle("box", "x", lo=np.array([-1.0, -1.0]), hi=np.array([1.0, 1.0]))
    field = Field([ob])
    _, normal, hess = obstacle_newton._curvature(field, np.array([0.3, 1.2]), 0, 0.2)
    np.testing.assert_array_equal(normal, [0.0, 1.0])
    np.testing.assert_array_equal(hess, np.zeros((2, 2)))
    # beside a corner: rounded by the clearance, curvature 1 / D; with no clearance, none
    assert obstacle_newton._curvature(field, np.array([1.1, 1.1]), 0, 0.2) is not None
    assert obstacle_newton._curvature(field, np.array([1.1, 1.1]), 0, 0.0) is None


def test_newton_point_changes_the_path_taken_not_the_optimum(monkeypatch):
    """The benchmark's edit (LASA Angle, 1000 samples, a disc and a box across the path, a
    tolerance goal): fewer iterations with the Newton point, the same optimum."""
    import laptraj.solvers.obstacles as obstacles
    from benchmarks.constraints_bench import _constraints, _demo, _problem
    from laptraj.pipeline import build_pipeline, run_pipeline

    P = _demo()
    traj, system = _problem(P, _constraints(P))
    pipeline = build_pipeline(stages=["align", "laplace"])
    runs = {}
    for newton in (False, True):
        monkeypatch.setattr(obstacles, "NEWTON", newton)
        state = run_pipeline(pipeline, traj, system)
        runs[newton] = state.points, state.reports[-1].figures
    (X0, plain), (X, fast) = runs[False], runs[True]
    assert plain["scp_converged"] and fast["scp_converged"]
    assert fast["scp_iterations"] < plain["scp_iterations"]
    assert fast["objective"] == pytest.approx(plain["objective"], rel=1e-9)
    np.testing.assert_allclose(X, X0, atol=1e-4)
