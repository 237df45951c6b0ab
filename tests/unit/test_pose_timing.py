"""Retiming pose trajectories: orientations follow the positions' timing."""

import warnings

import numpy as np
import pytest
from scipy.integrate import cumulative_trapezoid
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


def peak_norms(pose):
    return (np.linalg.norm(pose.angular_velocities, axis=1).max(),
            np.linalg.norm(pose.angular_accelerations, axis=1).max())


@pytest.mark.parametrize("w_share, a_share", [(0.5, None), (None, 0.3), (0.5, 0.3), (0.9, 0.1)])
def test_toppra_angular_limits_are_time_optimal_constraints(w_share, a_share):
    points, q = pose_path()
    vmax, amax = 1.0, 2.0
    free = retime_pose(points, q, method="toppra", vmax=vmax, amax=amax, dt=1e-3)
    w_free, a_free = peak_norms(free)
    wmax = None if w_share is None else w_share * w_free
    alphamax = None if a_share is None else a_share * a_free
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        pose = retime_pose(points, q, method="toppra", vmax=vmax, amax=amax, dt=1e-3,
                           wmax=wmax, alphamax=alphamax)
    assert not [w for w in caught if "uniformly" in str(w.message)]  # no stretch fallback
    w, a = peak_norms(pose)
    ratios = {"v": np.abs(pose.velocities).max() / vmax,
              "a": np.abs(pose.accelerations).max() / amax,
              "w": None if wmax is None else w / wmax,
              "alpha": None if alphamax is None else a / alphamax}
    # every limit holds on the written samples (1% as for the position limits) ...
    assert max(r for r in ratios.values() if r is not None) <= 1.01, ratios
    # ... an angular one binds ...
    assert max(r for k, r in ratios.items() if k in ("w", "alpha") and r is not None) >= 0.97
    # ... and the motion is faster than the free one stretched uniformly into the limits
    stretch = max(1.0, w_free / wmax if wmax else 0.0,
                  np.sqrt(a_free / alphamax) if alphamax else 0.0)
    assert free.duration < pose.duration <= free.duration * stretch
    assert pose.duration < 0.8 * free.duration * stretch
    # time-optimal: at (almost) every sample some limit is active (a uniform stretch
    # leaves every limit slack wherever it did not bind)
    active = np.max(np.column_stack([
        np.abs(pose.velocities) / vmax, np.abs(pose.accelerations) / amax,
        np.linalg.norm(pose.angular_velocities, axis=1) / (wmax or np.inf),
        np.linalg.norm(pose.angular_accelerations, axis=1) / (alphamax or np.inf)]), axis=1)
    assert np.percentile(active, 5) >= 0.95


def test_toppra_angular_rates_match_finite_differences():
    points, q = pose_path()
    pose = retime_pose(points, q, method="toppra", vmax=1.0, amax=2.0, dt=1e-4, wmax=1.5,
                       alphamax=30.0)
    h = 1e-4
    fd_w = ori.log(ori.multiply(pose.orientations[2:],
                                ori.conjugate(pose.orientations[:-2]))) / (2 * h)
    scale = np.abs(pose.angular_velocities).max()
    assert np.max(np.abs(fd_w - pose.angular_velocities[1:-1])) < 1e-3 * scale
    # alpha jumps where toppra's path acceleration does: compare its integral with omega
    integral = cumulative_trapezoid(pose.angular_accelerations, pose.t, axis=0, initial=0)
    assert np.max(np.abs(pose.angular_velocities - pose.angular_velocities[0] - integral)) \
        < 2e-3 * scale
    # the samples' orientations are passed, and the motion starts and ends at rest
    assert np.max(ori.angle_between(pose.orientations[[0, -1]], q[[0, -1]])) < 1e-12
    np.testing.assert_allclose(pose.angular_velocities[[0, -1]], 0.0, atol=1e-12)
    knots = retime_pose(points, q, method="toppra", vmax=1.0, amax=2.0, at_knots=True,
                        wmax=1.5, alphamax=30.0)
    assert np.max(ori.angle_between(knots.orientations, q)) < 1e-12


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


def test_toppra_uniform_stretch_is_only_the_last_resort(monkeypatch):
    """Were toppra blind to the angular limits, the written samples' check would still
    hold them, by a uniform stretch with a warning."""
    from laptraj.errors import LaptrajWarning
    from laptraj.pose_timing import AngularLimits

    points, q = pose_path()
    kwargs = dict(method="toppra", vmax=1.0, amax=2.0, dt=1e-3, wmax=1.0, alphamax=20.0)
    inside = retime_pose(points, q, **kwargs)
    monkeypatch.setattr(AngularLimits, "constraints", lambda self, problem: [])
    monkeypatch.setattr(AngularLimits, "stage_ratios",
                        lambda self, problem, grid, speeds: np.zeros(len(grid) - 1))
    with pytest.warns(LaptrajWarning, match="exceeded `wmax`/`alphamax` on the written "
                                            "samples; stretched its time uniformly"):
        stretched = retime_pose(points, q, **kwargs)
    w, a = peak_norms(stretched)
    assert max(w / 1.0, a / 20.0) <= 1.01
    assert inside.duration < stretched.duration


def test_toppra_grid_follows_the_orientation_spline():
    """The grid rule densifies where the rotation spline bends fast, so toppra needs
    no second solve for the angular acceleration on the bundled pose sample (which it
    needed, exceeding by 8-38% between gridpoints, with a grid from the positions only)."""
    from pathlib import Path

    table = np.loadtxt(Path(__file__).resolve().parents[2] / "samples" / "pose.csv",
                       delimiter=",", skiprows=3)
    points, q = table[:, 1:4], table[:, 4:8]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        pose = retime_pose(points, q, method="toppra", vmax=0.5, amax=2.0, dt=1e-3,
                           wmax=3.0, alphamax=2.0)
    assert np.linalg.norm(pose.angular_accelerations, axis=1).max() <= 2.0 * 1.01
