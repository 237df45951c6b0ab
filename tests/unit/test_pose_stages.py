"""Stages on pose trajectories: orientations follow the positions' edit."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from laptraj import orientation as ori
from laptraj.constraints import Resolved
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
