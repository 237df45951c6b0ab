"""Tests of the similarity alignment (eqs 4-12)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize
from scipy.spatial.transform import Rotation

from laptraj import ConstraintError, InputError, align, similarity_from_correspondences
from laptraj.stages.align import minimal_rotation
from tests.lasa import lasa_demo


def random_rotation(d, rng):
    q, r = np.linalg.qr(rng.normal(size=(d, d)))
    q *= np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    return q


@pytest.mark.parametrize("d", [2, 3, 4, 6])
def test_similarity_copy_with_all_samples_constrained_is_reproduced(d):
    rng = np.random.default_rng(d)
    points = rng.normal(size=(40, d))
    R = random_rotation(d, rng)
    moved = 1.7 * points @ R.T + rng.normal(size=d)
    aligned, transform = align(points, np.arange(40), moved)
    np.testing.assert_allclose(aligned, moved, atol=1e-12)
    assert transform.scale == pytest.approx(1.7, rel=1e-12)
    np.testing.assert_allclose(transform.rotation, R, atol=1e-12)


def test_lasa_demo_rotated_and_scaled_is_recovered_from_three_samples():
    points, _ = lasa_demo("GShape", 2)
    R = Rotation.from_euler("z", 40, degrees=True).as_matrix()[:2, :2]
    moved = 0.5 * points @ R.T + [3.0, -2.0]
    idx = [0, 400, 999]
    aligned, _ = align(points, idx, moved[idx])
    np.testing.assert_allclose(aligned, moved, atol=1e-10)


def test_reflection_is_never_returned():
    rng = np.random.default_rng(1)
    points = rng.normal(size=(30, 3))
    mirrored = points * [1, 1, -1]
    _, transform = align(points, np.arange(30), mirrored)
    assert np.linalg.det(transform.rotation) == pytest.approx(1.0)


def test_least_squares_optimality_against_a_generic_optimizer():
    rng = np.random.default_rng(2)
    src = rng.normal(size=(12, 2))
    dst = rng.normal(size=(12, 2))
    transform = similarity_from_correspondences(src, dst)

    def cost(params):
        c, th, tx, ty = params
        R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        return np.sum((c * src @ R.T + [tx, ty] - dst) ** 2)

    best = min(
        (minimize(cost, [1.0, th0, 0.0, 0.0], method="BFGS") for th0 in np.linspace(-3, 3, 7)),
        key=lambda r: r.fun,
    )
    ours = np.sum((transform.apply(src) - dst) ** 2)
    assert ours <= best.fun + 1e-9


def test_one_point_gives_translation_only():
    points = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, 3.0], [2.0, 0.0, 1.0]])
    aligned, transform = align(points, [1], [[5.0, 5.0, 5.0]])
    assert transform.scale == 1.0
    np.testing.assert_array_equal(transform.rotation, np.eye(3))
    np.testing.assert_allclose(aligned, points + [4.0, 3.0, 2.0])


def test_two_points_in_3d_use_the_smallest_rotation():
    rng = np.random.default_rng(3)
    points = rng.normal(size=(20, 3))
    targets = np.array([[0.0, 0.0, 0.0], [0.0, 2.0, 0.0]])
    aligned, transform = align(points, [0, 7], targets)
    np.testing.assert_allclose(aligned[[0, 7]], targets, atol=1e-12)
    u = points[7] - points[0]
    v = targets[1] - targets[0]
    # The rotation fixes every direction orthogonal to both u and v.
    w = np.cross(u, v)
    np.testing.assert_allclose(transform.rotation @ w, w, atol=1e-12)
    assert np.linalg.det(transform.rotation) == pytest.approx(1.0)


def test_collinear_points_in_3d_align_without_nan():
    line = np.outer(np.linspace(0, 1, 10), [1.0, 1.0, 0.0])
    targets = np.outer(np.linspace(0, 2, 10), [0.0, 0.0, 1.0]) + 1.0
    aligned, transform = align(line, np.arange(10), targets)
    assert np.all(np.isfinite(aligned))
    np.testing.assert_allclose(aligned, targets, atol=1e-12)


def test_minimal_rotation_of_opposite_directions_is_a_half_turn():
    R = minimal_rotation([1.0, 0.0, 0.0], [-1.0, 0.0, 0.0])
    np.testing.assert_allclose(R @ [1.0, 0, 0], [-1.0, 0, 0], atol=1e-15)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-15)
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_zero_spread_gives_no_scale():
    points = np.array([[1.0, 1.0], [1.0, 1.0], [3.0, 0.0]])
    _, transform = align(points, [0, 1], [[0.0, 0.0], [2.0, 2.0]])
    assert transform.scale == 1.0
    _, transform = align(points, [0, 2], [[5.0, 5.0], [5.0, 5.0]])
    assert transform.scale == 1.0
    np.testing.assert_array_equal(transform.rotation, np.eye(2))


def test_options_disable_scale_and_rotation():
    rng = np.random.default_rng(4)
    points = rng.normal(size=(15, 2))
    targets = 3.0 * points[:5] @ random_rotation(2, rng).T
    _, t1 = align(points, np.arange(5), targets, scale=False)
    assert t1.scale == 1.0
    _, t2 = align(points, np.arange(5), targets, rotation=False)
    np.testing.assert_array_equal(t2.rotation, np.eye(2))


def test_bad_input_messages():
    with pytest.raises(ConstraintError, match="at least one"):
        align(np.zeros((3, 2)), [], np.zeros((0, 2)))
    with pytest.raises(InputError, match="same shape"):
        align(np.zeros((3, 2)), [0], np.zeros((1, 3)))


def test_directions_the_constraints_do_not_span_are_left_alone_in_4d():
    rng = np.random.default_rng(6)
    points = rng.normal(size=(30, 4))
    idx = np.arange(5)
    points[idx] = np.column_stack([rng.normal(size=(5, 2)), np.zeros((5, 2))])
    R = np.eye(4)
    R[:2, :2] = [[np.cos(0.5), -np.sin(0.5)], [np.sin(0.5), np.cos(0.5)]]
    aligned, transform = align(points, idx, points[idx] @ R.T)
    np.testing.assert_allclose(transform.rotation, R, atol=1e-12)
    np.testing.assert_allclose(aligned, points @ R.T, atol=1e-12)


def test_minimal_rotation_stays_orthogonal_for_nearly_opposite_directions():
    R = minimal_rotation([1.0, 0.0, 0.0], [-1.0, 3e-6, 0.0])
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-14)
    # u + v loses digits to cancellation here, so the image is good to ~1e-11 only.
    np.testing.assert_allclose(R @ [1.0, 0.0, 0.0], np.array([-1.0, 3e-6, 0.0]) / np.hypot(1, 3e-6),
                               atol=1e-10)
    np.testing.assert_allclose(R @ [0.0, 0.0, 1.0], [0.0, 0.0, 1.0], atol=1e-14)
