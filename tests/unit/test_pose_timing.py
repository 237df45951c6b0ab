"""Retiming pose trajectories: orientations follow the positions' timing."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from laptraj import orientation as ori
from laptraj.errors import InputError
from laptraj.pose_timing import retime_pose


def pose_path(n=30, seed=0):
    s = np.linspace(0, 2, n)
    points = np.column_stack((np.cos(s), np.sin(s), 0.2 * s))
    rng = np.random.default_rng(seed)
    q = ori.make_continuous(Rotation.from_rotvec(
        np.cumsum(rng.normal(scale=0.05, size=(n, 3)), axis=0) + [0, 0, 1]).as_quat())
    return points, q


def test_quintic_passes_the_samples_with_their_orientations():
    points, q = pose_path()
    times = np.linspace(0.0, 3.0, len(points))
    pose = retime_pose(points, q, times, method="quintic", at_knots=True, boundary="recorded")
    np.testing.assert_allclose(pose.t, times)
    assert np.max(ori.angle_between(pose.orientations, q)) < 1e-12
    # ramping to rest moves the knot times, and the orientations go with them
    pose = retime_pose(points, q, times, method="quintic", at_knots=True)
    assert np.max(ori.angle_between(pose.orientations, q)) < 1e-12
    assert np.max(np.abs(np.linalg.norm(pose.orientations, axis=1) - 1)) < 1e-12
    assert np.all(np.einsum("ij,ij->i", pose.orientations[1:], pose.orientations[:-1]) >= 0)


def test_angular_rates_match_finite_differences():
    points, q = pose_path()
    pose = retime_pose(points, q, None, method="quintic", duration=2.0, dt=1e-4)
    h = 1e-4
    # world-frame angular velocity: log(q_{k+1} q_{k-1}^-1) / (2 h)
    fd_w = ori.log(ori.multiply(pose.orientations[2:],
                                ori.conjugate(pose.orientations[:-2]))) / (2 * h)
    scale = np.abs(pose.angular_velocities).max()
    assert np.max(np.abs(fd_w - pose.angular_velocities[1:-1])) < 1e-5 * scale
    fd_a = (pose.angular_velocities[2:] - pose.angular_velocities[:-2]) / (2 * h)
    scale = np.abs(pose.angular_accelerations).max()
    # away from the knots, where the cubic's jerk jumps (the acceleration is continuous)
    from laptraj.retime.quintic import quintic_motion

    knots = quintic_motion(points, None, 2.0).nominal_knots
    inner = pose.t[1:-1]
    away = np.min(np.abs(inner[:, None] - knots[None, :]), axis=1) > 2 * h
    assert np.max(np.abs(fd_a - pose.angular_accelerations[1:-1])[away]) < 1e-4 * scale


def test_toppra_meets_angular_limits():
    points, q = pose_path()
    free = retime_pose(points, q, method="toppra", vmax=1.0, amax=2.0, dt=0.01)
    w_free = np.linalg.norm(free.angular_velocities, axis=1).max()
    wmax = 0.5 * w_free
    pose = retime_pose(points, q, method="toppra", vmax=1.0, amax=2.0, dt=0.01, wmax=wmax,
                       alphamax=100.0)
    w = np.linalg.norm(pose.angular_velocities, axis=1).max()
    assert w <= wmax * 1.01
    assert w >= wmax * 0.95  # the binding limit: stretched just enough
    assert pose.duration > free.duration
    assert np.abs(pose.velocities).max() <= 1.01


def test_rotation_in_place_without_times_is_refused():
    points, q = pose_path(5)
    points[2] = points[1]
    with pytest.raises(InputError, match="sample 2 repeats the position of sample 1 with "
                                         "another orientation"):
        retime_pose(points, q, method="quintic", duration=1.0)
    q[2] = q[1]
    assert retime_pose(points, q, method="quintic", duration=1.0).orientations.shape[1] == 4


def test_bad_angular_limit():
    points, q = pose_path(5)
    with pytest.raises(InputError, match="`wmax` must be positive"):
        retime_pose(points, q, method="quintic", duration=1.0, wmax=-1.0)
