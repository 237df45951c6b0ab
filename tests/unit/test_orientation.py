"""Orientation edits: quaternion algebra, the closed-form optimum and its checks."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from laptraj import orientation as ori
from laptraj.errors import InputError


def wobbly_path(n, seed, step=0.08):
    """A random smooth-ish orientation path (random walk of body rotations)."""
    rng = np.random.default_rng(seed)
    steps = Rotation.from_rotvec(rng.normal(scale=step, size=(n - 1, 3)))
    rots = [Rotation.from_quat(ori.exp(rng.normal(size=3)))]
    for s in steps:
        rots.append(rots[-1] * s)
    return ori.make_continuous(Rotation.concatenate(rots).as_quat())


def test_algebra_matches_scipy():
    rng = np.random.default_rng(0)
    a, b = Rotation.random(50, random_state=1), Rotation.random(50, random_state=2)
    np.testing.assert_allclose(
        np.abs(np.einsum("ij,ij->i", ori.multiply(a.as_quat(), b.as_quat()),
                         (a * b).as_quat())), 1.0, atol=1e-14)
    v = rng.normal(size=(50, 3)) * np.array([[1e-9], [1.0], [3.0]] * 16 + [[1], [2]])
    assert np.max(ori.angle_between(ori.exp(v), Rotation.from_rotvec(v).as_quat())) < 1e-15
    q = Rotation.random(50, random_state=3).as_quat()
    np.testing.assert_allclose(ori.log(q), Rotation.from_quat(q).as_rotvec(), atol=1e-14)
    assert np.array_equal(ori.exp(np.zeros(3)), ori.IDENTITY)
    # angles near pi and near 0 stay accurate
    half_turn = np.array([0.0, 0.0, 1.0, 1e-13])
    assert ori.angle_between(ori.IDENTITY, half_turn / np.linalg.norm(half_turn)) == \
        pytest.approx(np.pi - 2e-13, abs=1e-15)
    tiny = ori.exp(np.array([1e-12, 0.0, 0.0]))
    assert ori.angle_between(ori.IDENTITY, tiny) == pytest.approx(1e-12, rel=1e-12)


def test_gradient_matches_finite_differences():
    n = 12
    reference = wobbly_path(n, 4)
    result = wobbly_path(n, 5)
    g = ori.objective_gradient(reference, result)
    h = 1e-6
    fd = np.zeros_like(g)
    for i in range(n):
        for j in range(3):
            e = np.zeros(3)
            e[j] = h
            plus, minus = result.copy(), result.copy()
            plus[i] = ori.multiply(ori.exp(e), result[i])
            minus[i] = ori.multiply(ori.exp(-e), result[i])
            fd[i, j] = (ori.objective(reference, plus) - ori.objective(reference, minus)) / (2 * h)
    np.testing.assert_allclose(g, fd, atol=1e-7)


def body_frame_linear(reference, indices, targets):
    """The one-step tangent-space solve: R'_i = R_i exp(w_i), w piecewise linear."""
    w_c = ori.log(ori.multiply(ori.conjugate(reference[indices]), targets))
    n = len(reference)
    w = np.stack([np.interp(np.arange(n), indices, w_c[:, j]) for j in range(3)], axis=1)
    return ori.multiply(reference, ori.exp(w))


def full_residual_solve(reference, indices, targets, start):
    """Independent slow solver: scipy least_squares on the rotational residual.

    Unknowns: body-frame rotation vectors of the free samples relative to
    ``start``; residuals: rotvec(a_i^T a'_i) through scipy's Rotation.
    """
    n = len(reference)
    free = np.setdiff1d(np.arange(n), indices)
    ref = Rotation.from_quat(reference)
    a = ref[:-1].inv() * ref[1:]
    base = Rotation.from_quat(start)

    def rotations(x):
        rv = np.zeros((n, 3))
        rv[free] = x.reshape(-1, 3)
        r = base * Rotation.from_rotvec(rv)
        quat = r.as_quat()
        quat[indices] = targets
        return Rotation.from_quat(quat)

    def residual(x):
        r = rotations(x)
        return (a.inv() * (r[:-1].inv() * r[1:])).as_rotvec().ravel()

    def jacobian(x):
        # residual j depends on samples j and j + 1 only, so perturbing every third free
        # sample at once gives the whole Jacobian in 9 pairs of central differences
        x = np.asarray(x, dtype=float)
        out = np.zeros((3 * (n - 1), x.size))
        rows = np.arange(3 * (n - 1)).reshape(n - 1, 3)
        for group in range(3):
            members = np.flatnonzero(free % 3 == group)
            for axis in range(3):
                cols = 3 * members + axis
                h = np.cbrt(np.finfo(float).eps) * np.maximum(1.0, np.abs(x[cols]))
                up, down = x.copy(), x.copy()
                up[cols] += h
                down[cols] -= h
                diff = (residual(up) - residual(down)).reshape(n - 1, 3)
                for m, c, step in zip(members, cols, h, strict=True):
                    near = [j for j in (free[m] - 1, free[m]) if 0 <= j < n - 1]
                    out[rows[near].ravel(), c] = diff[near].ravel() / (2 * step)
        return out

    fit = least_squares(residual, np.zeros(3 * len(free)), jac=jacobian, xtol=1e-15,
                        ftol=1e-15, gtol=1e-15, method="lm")
    return rotations(fit.x).as_quat(), 2 * fit.cost


@pytest.mark.parametrize("seed, angles", [(0, (0.3, 2.0, 2.9)), (1, (1.0, 0.2, 3.1))])
def test_closed_form_is_the_optimum_of_the_full_residual(seed, angles):
    n = 60
    reference = wobbly_path(n, seed)
    indices = np.array([0, 23, 59])
    rng = np.random.default_rng(seed)
    axes = rng.normal(size=(3, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    corrections = ori.exp(axes * np.array(angles)[:, None])
    targets = ori.multiply(corrections, reference[indices])
    ours = ori.edit_orientations(reference, indices, targets)
    cost = ori.objective(reference, ours)
    # From the one-step tangent-space solve, the slow solver reaches a local
    # optimum that is never better than ours (from seed 0 it is worse: it takes
    # the long way round on the second stretch).
    start = body_frame_linear(reference, indices, targets)
    _, slow_cost = full_residual_solve(reference, indices, targets, start)
    assert cost < ori.objective(reference, start) - 1e-3  # the one-step solve is not optimal
    assert cost <= slow_cost + 1e-12
    # Started near ours, it converges back to ours: a local optimum of the full residual.
    kick = ori.exp(rng.normal(scale=0.05, size=(n, 3)))
    slow, slow_cost = full_residual_solve(reference, indices, targets,
                                          ori.multiply(ours, kick))
    assert np.max(ori.angle_between(ours, slow)) < 1e-7
    assert slow_cost == pytest.approx(cost, rel=1e-12)
    # the lower bound sum_seg dist(D_a, D_b)^2 / m is met with equality (global optimum)
    bound = sum(ori.angle_between(corrections[j], corrections[j + 1]) ** 2
                / (indices[j + 1] - indices[j]) for j in range(2))
    assert cost == pytest.approx(bound, rel=1e-12)
    # stationary: the gradient vanishes at every free sample
    g = ori.objective_gradient(reference, ours)
    free = np.setdiff1d(np.arange(n), indices)
    assert np.max(np.abs(g[free])) < 1e-13


def test_world_frame_spread_is_even():
    n = 200
    reference = wobbly_path(n, 7, step=0.3)
    goal = ori.multiply(ori.exp([0.0, 0.0, np.radians(50)]), reference[-1])
    out = ori.edit_orientations(reference, [0, n - 1], np.stack((reference[0], goal)))
    dev = ori.shape_deviation(reference, out)
    np.testing.assert_allclose(dev, np.radians(50) / (n - 1), rtol=1e-10)


@st.composite
def problems(draw):
    n = draw(st.integers(2, 40))
    seed = draw(st.integers(0, 2**31))
    constant = draw(st.booleans())
    rng = np.random.default_rng(seed)
    if constant:
        reference = np.tile(ori.exp(rng.normal(size=3)), (n, 1))
    else:
        reference = wobbly_path(n, seed, step=draw(st.sampled_from([0.01, 0.5, 2.0])))
    k = draw(st.integers(1, min(n, 4)))
    indices = np.sort(rng.choice(n, size=k, replace=False))
    kinds = draw(st.lists(st.sampled_from(["keep", "flip", "half", "random", "near_half"]),
                          min_size=k, max_size=k))
    targets = []
    for i, kind in zip(indices, kinds, strict=True):
        q = reference[i]
        if kind == "keep":
            t = q
        elif kind == "flip":
            t = -q  # the same rotation in the other hemisphere
        elif kind == "half":
            axis = rng.normal(size=3)
            t = ori.multiply(ori.exp(np.pi * axis / np.linalg.norm(axis)), q)
        elif kind == "near_half":
            axis = rng.normal(size=3)
            t = -ori.multiply(ori.exp((np.pi - 1e-9) * axis / np.linalg.norm(axis)), q)
        else:
            t = ori.exp(rng.normal(size=3) * 2)
        targets.append(t)
    return reference, indices, np.array(targets)


@settings(max_examples=80, deadline=None, derandomize=True, database=None)
@given(problems())
def test_unit_continuous_and_exact(problem):
    reference, indices, targets = problem
    out = ori.edit_orientations(reference, indices, targets)
    assert out.shape == reference.shape
    assert np.all(np.isfinite(out))
    assert np.max(np.abs(np.linalg.norm(out, axis=1) - 1)) < 1e-12
    # Non-negative dot products; a 180-degree turn between neighbours has a dot product
    # of exactly 0, whose sign in another summation order is rounding (|dot| ~ 1e-17).
    assert np.all(np.einsum("ij,ij->i", out[1:], out[:-1]) >= -4 * np.finfo(float).eps)
    # constraints met exactly: the quaternion is the target up to sign
    assert np.all(np.min([np.max(np.abs(out[indices] - targets), axis=1),
                          np.max(np.abs(out[indices] + targets), axis=1)], axis=0) == 0)
    # the cost never exceeds the lower bound's configuration cost (it is the optimum)
    d = ori.multiply(targets, ori.conjugate(reference[indices]))
    bound = sum(ori.angle_between(d[j], d[j + 1]) ** 2 / (indices[j + 1] - indices[j])
                for j in range(len(indices) - 1))
    assert ori.objective(reference, out) == pytest.approx(bound, rel=1e-9, abs=1e-20)


@settings(max_examples=40, deadline=None, derandomize=True, database=None)
@given(st.integers(2, 50), st.integers(0, 2**31), st.booleans())
def test_unmodified_reference_is_returned_unchanged(n, seed, flip):
    reference = wobbly_path(n, seed, step=0.4)
    rng = np.random.default_rng(seed)
    indices = np.sort(rng.choice(n, size=min(n, 3), replace=False))
    targets = reference[indices] * (-1.0 if flip else 1.0)
    out = ori.edit_orientations(reference, indices, targets)
    assert np.array_equal(out, reference)


def test_shear_parameter_spreads_by_arc_length():
    reference = np.tile(ori.IDENTITY, (5, 1))
    goal = ori.exp([0.0, 0.0, 1.0])
    arc = np.array([0.0, 3.0, 3.0, 3.5, 4.0])  # a standstill between samples 1 and 2
    out = ori.edit_orientations(reference, [0, 4], np.stack((ori.IDENTITY, goal)), param=arc)
    np.testing.assert_allclose(ori.angle_between(ori.IDENTITY, out), arc / 4.0, atol=1e-15)


def test_check_unit_errors():
    q = np.tile(ori.IDENTITY, (3, 1))
    q[1, 3] = 1.01
    with pytest.raises(InputError, match=r"traj.csv:5: quaternion has norm 1.01.*--normalize"):
        ori.check_unit(q, "traj.csv", row_source=lambda i: f"traj.csv:{i + 4}")
    fixed = ori.check_unit(q, "traj.csv", normalise=True)
    assert np.array_equal(fixed[1], ori.IDENTITY)
    q[1] = np.nan
    with pytest.raises(InputError, match=r"sample 1: non-finite quaternion"):
        ori.check_unit(q, "x")
    with pytest.raises(InputError, match=r"norm 0 has no direction"):
        ori.check_unit(np.zeros((2, 4)), "x", normalise=True)
    flipped = ori.check_unit(np.array([[0, 0, 0, 1.0], [0, 0, 0, -1.0]]))
    assert np.array_equal(flipped[1], ori.IDENTITY)


def test_average_rotation_and_position_rotations():
    rng = np.random.default_rng(3)
    q = ori.exp(rng.normal(size=3))
    noisy = ori.multiply(ori.exp(rng.normal(scale=1e-3, size=(20, 3))), q)
    noisy[::2] *= -1
    assert ori.angle_between(ori.average_rotation(noisy), q) < 1e-3
    r = Rotation.random(random_state=4)
    assert ori.angle_between(ori.matrix_to_quaternion(r.as_matrix()), r.as_quat()) < 1e-14
    c, s = np.cos(0.3), np.sin(0.3)
    assert ori.angle_between(ori.matrix_to_quaternion([[c, -s], [s, c]]),
                             ori.exp([0, 0, 0.3])) < 1e-15
    assert ori.matrix_to_quaternion(np.eye(4)) is None


@settings(max_examples=60, deadline=None, derandomize=True, database=None)
@given(problems(), st.booleans())
def test_report_figures_from_the_corrections_match_the_measured_ones(problem, by_arc):
    """The laplace/shear report's shape deviation comes from the corrections' steps
    (correction_steps); it must equal the angle of a_i^T a'_i measured on the result."""
    reference, indices, targets = problem
    n = len(reference)
    rng = np.random.default_rng(n)
    param = None
    if by_arc:  # a non-decreasing parameter, with repeated values (zero-length steps)
        param = np.cumsum(rng.choice([0.0, 0.5, 1.0], size=n))
    out, angles = ori._edit(ori.make_continuous(reference), indices, targets, param)
    total, largest = ori.correction_steps(param, indices, angles)
    measured = ori.shape_deviation(reference, out)
    assert total == pytest.approx(np.sum(measured**2), rel=1e-9, abs=1e-24)
    assert largest == pytest.approx(measured.max(), rel=1e-7, abs=1e-12)


def test_rotation_matrix_to_quaternion_matches_scipy():
    """align's 3x3 rotation to a quaternion (Shepperd's method) against scipy, with
    180-degree turns (where the trace is -1) and near them."""
    rng = np.random.default_rng(7)
    rotations = [Rotation.random(random_state=rng) for _ in range(300)]
    for axis in (*np.eye(3), np.array([1.0, 1.0, 0.0]) / np.sqrt(2), np.ones(3) / np.sqrt(3)):
        rotations += [Rotation.from_rotvec(a * axis) for a in (np.pi, np.pi - 1e-9, 1e-12, 0.0)]
    for r in rotations:
        q = ori.matrix_to_quaternion(r.as_matrix())
        assert abs(np.linalg.norm(q) - 1) < 1e-15
        assert ori.angle_between(q, r.as_quat()) < 1e-14
