"""Stages on pose trajectories: orientations follow the positions' edit."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from laptraj import orientation as ori
from laptraj.constraints import Resolved, System
from laptraj.pipeline import build_pipeline, result_trajectory, run_pipeline
from laptraj.trajectory import Trajectory


def pose_helix(n=50, seed=0):
    s = np.linspace(0, 3, n)
    points = np.column_stack((np.cos(s), np.sin(s), 0.3 * s))
    rng = np.random.default_rng(seed)
    q = ori.make_continuous(Rotation.from_rotvec(
        np.cumsum(rng.normal(scale=0.1, size=(n, 3)), axis=0)).as_quat())
    columns = ("x", "y", "z", "qx", "qy", "qz", "qw")
    return Trajectory(columns, points, None, q, ("qx", "qy", "qz", "qw"))


def run(traj, indices, targets, stages):
    resolved = Resolved(np.asarray(indices), np.asarray(targets, float), np.ones(len(indices)),
                        np.ones(len(indices), dtype=bool))
    return run_pipeline(build_pipeline(stages=stages), traj, resolved)


def test_align_rotates_orientations_with_positions():
    traj = pose_helix()
    turn = Rotation.from_rotvec([0.2, -0.4, 0.9])
    indices = [0, 20, 49]
    targets = turn.apply(traj.points[indices]) + [1.0, 2.0, 3.0]
    state = run(traj, indices, targets, ["align"])
    np.testing.assert_allclose(state.points, turn.apply(traj.points) + [1, 2, 3], atol=1e-12)
    expected = (turn * Rotation.from_quat(traj.orientation)).as_quat()
    assert np.max(ori.angle_between(state.orientation.current, expected)) < 1e-12
    assert np.max(ori.angle_between(state.orientation.reference, expected)) < 1e-12
    assert state.reports[0].figures["orientation_rotation"] == \
        pytest.approx(turn.magnitude(), abs=1e-12)
    out = result_trajectory(state, traj)
    assert np.array_equal(out.orientation, state.orientation.current)


def run_posed(traj, indices, targets, o_indices, o_targets, stages):
    extra = {"orientation": [(int(i), np.asarray(q, float), "test")
                             for i, q in zip(o_indices, o_targets, strict=True)]}
    resolved = System(np.asarray(indices, dtype=np.intp),
                      np.asarray(targets, float).reshape(len(indices), traj.d),
                      np.ones(len(indices)), np.ones(len(indices), dtype=bool), extra=extra)
    return run_pipeline(build_pipeline(stages=stages), traj, resolved)


def test_laplace_edits_orientation_to_the_optimum():
    traj = pose_helix()
    goal = ori.multiply(ori.exp([0.0, 0.9, 0.0]), traj.orientation[-1])
    targets = traj.points[[0, -1]] + [[0, 0, 0], [0.2, 0.1, 0.0]]
    state = run_posed(traj, [0, 49], targets, [0, 49], [traj.orientation[0], goal],
                      ["laplace", "arap"])
    out = state.orientation.current
    expected = ori.edit_orientations(traj.orientation, [0, 49], [traj.orientation[0], goal])
    np.testing.assert_array_equal(out, expected)
    assert ori.angle_between(out[-1], goal) == 0
    figures = state.reports[0].figures
    assert figures["orientation_constraint_error"] == 0
    assert figures["orientation_shape_deviation_max"] == pytest.approx(0.9 / 49, rel=1e-9)
    # arap moved positions but left the orientations as laplace made them
    assert state.reports[1].stage == "arap"


def test_orientation_constraints_only():
    traj = pose_helix()
    goal = ori.multiply(ori.exp([0.3, 0.0, 0.0]), traj.orientation[10])
    state = run_posed(traj, [], [], [10], [goal], ["align", "laplace", "arap"])
    np.testing.assert_array_equal(state.points, traj.points)
    # align turns all orientations by the one correction; laplace has nothing left
    turn = ori.multiply(goal, ori.conjugate(traj.orientation[10]))
    assert np.max(ori.angle_between(state.orientation.current,
                                    ori.multiply(turn, traj.orientation))) < 1e-12
    assert state.reports[0].figures["orientation_rotation"] == pytest.approx(0.3)
    assert state.reports[2].figures == {"skipped": "no positional constraints"}


def test_shear_spreads_orientation_in_arc_length():
    n = 5
    points = np.array([[0.0, 0], [3, 0], [3, 0], [3.5, 0], [4, 0]])
    q = np.tile(ori.IDENTITY, (n, 1))
    traj = Trajectory(("x", "y", "qx", "qy", "qz", "qw"), points, None, q,
                      ("qx", "qy", "qz", "qw"))
    goal = ori.exp([0.0, 0.0, 1.0])
    state = run_posed(traj, [0, 4], points[[0, 4]], [0, 4], [ori.IDENTITY, goal],
                      ["shear"])
    np.testing.assert_allclose(ori.angle_between(ori.IDENTITY, state.orientation.current),
                               [0, 0.75, 0.75, 0.875, 1.0], atol=1e-15)


def test_orientation_metrics_known_values():
    traj = pose_helix(n=11)
    goal = ori.multiply(ori.exp([0.0, 0.0, 0.5]), traj.orientation[-1])
    out = ori.edit_orientations(traj.orientation, [0, 10], [traj.orientation[0], goal])
    m = ori.orientation_metrics(traj.orientation, out, [0, 10], [traj.orientation[0], goal])
    assert m["orientation_constraints"] == 2
    assert m["orientation_constraint_error_max"] == 0
    assert m["orientation_shape_deviation_rms"] == pytest.approx(0.05, rel=1e-10)
    assert m["orientation_shape_deviation_max"] == pytest.approx(0.05, rel=1e-10)
    assert m["max_rotation"] == pytest.approx(0.5, rel=1e-12)
    assert set(m) == set(ori.ORIENTATION_METRIC_KEYS)


def test_plot_draws_rotation_vectors_below_the_path():
    from laptraj.plot import plot_trajectories, rotation_vectors

    traj = pose_helix(n=20)
    out = ori.edit_orientations(traj.orientation, [19], [ori.IDENTITY])
    figure = plot_trajectories(traj.points, [traj.points], orientations=(traj.orientation,
                                                                         [out]))
    assert len(figure.axes) == 6  # xy, xz, yz, then rx, ry, rz
    assert [ax.get_ylabel() for ax in figure.axes[3:]] == ["rx [rad]", "ry [rad]", "rz [rad]"]
    np.testing.assert_allclose(figure.axes[5].lines[1].get_ydata(), rotation_vectors(out)[:, 2])
    # continuous through a half turn (angles up to 2 pi, no jump at pi)
    turn = ori.exp(np.outer(np.linspace(0, 1.5 * np.pi, 50), [0, 0, 1]))
    rv = rotation_vectors(ori.make_continuous(turn))
    np.testing.assert_allclose(rv[:, 2], np.linspace(0, 1.5 * np.pi, 50), atol=1e-12)
