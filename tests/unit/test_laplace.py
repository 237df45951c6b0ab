"""Tests of the Laplacian editing stage (eqs 1-3, 13-15)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from laptraj import ConstraintError, InputError, differential_coordinates, laplace, laplacian_matrix
from tests.lasa import lasa_demo
from tests.oracles import dense_laplace, piecewise_cubic_laplace


def random_walk(n, d, seed):
    return np.cumsum(np.random.default_rng(seed).normal(size=(n, d)), axis=0)


def test_hand_solved_four_sample_case():
    # 1-D, reference at zero, sample 0 held at 0 and sample 3 moved to 1.
    # Minimising D1^2 + (D1 - D2/2)^2 + (D2 - D1/2 - 1/2)^2 + (1 - D2)^2 by hand
    # gives D1 = 3/13 and D2 = 10/13.
    result = laplace(np.zeros((4, 1)), [0, 3], [[0.0], [1.0]])
    np.testing.assert_allclose(result.ravel(), [0.0, 3 / 13, 10 / 13, 1.0], atol=1e-15)


def test_laplacian_matrix_matches_eq3():
    points = np.array([[0.0, 0.0], [1.0, 0.0], [3.0, 0.0], [6.0, 0.0]])
    L = laplacian_matrix(points, "uniform").toarray()
    expected = np.array([[1, -1, 0, 0], [-0.5, 1, -0.5, 0], [0, -0.5, 1, -0.5], [0, 0, -1, 1]])
    np.testing.assert_array_equal(L, expected)
    S = laplacian_matrix(points, "scale").toarray()
    # Row 1: neighbours at distances 1 and 2, weights 1 and 1/2 -> 2/3 and 1/3.
    np.testing.assert_allclose(S[1], [-2 / 3, 1, -1 / 3, 0])
    np.testing.assert_allclose(differential_coordinates(points, "scale"), S @ points, atol=1e-15)


@pytest.mark.parametrize(
    ("hard", "weights", "ends"), list(itertools.product([True, False], ["uniform", "scale"],
                                                        ["keep", "free"]))
)
def test_matches_dense_least_squares(hard, weights, ends):
    rng = np.random.default_rng(7)
    for trial in range(15):
        n = int(rng.integers(3, 60))
        d = int(rng.integers(1, 4))
        points = random_walk(n, d, trial)
        k = int(rng.integers(2, n + 1))
        idx = rng.choice(n, size=k, replace=False)
        targets = points[idx] + rng.normal(size=(k, d))
        w = rng.uniform(0.5, 2.0, size=k)
        ours = laplace(points, idx, targets, hard=hard, omega=3.0, weights=weights, ends=ends,
                       constraint_weights=w)
        L = laplacian_matrix(points, weights).toarray()
        ref = dense_laplace(points, idx, targets, hard=hard, omega=3.0, ends=ends, weights=w,
                            laplacian=L)
        np.testing.assert_allclose(ours, ref, atol=1e-9 * (1 + np.abs(ref).max()))


def test_hard_constraints_are_met_exactly():
    points, _ = lasa_demo("Sshape", 1)
    idx = np.array([0, 250, 500, 999])
    targets = points[idx] + [[3.0, 1.0], [-2.0, 4.0], [1.0, 1.0], [0.0, -5.0]]
    result = laplace(points, idx, targets)
    assert np.abs(result[idx] - targets).max() <= 1e-12


@pytest.mark.parametrize("ends", ["keep", "free"])
def test_agrees_with_the_piecewise_cubic_oracle_on_a_long_path(ends):
    n = 20000
    points = random_walk(n, 3, 11) * 0.01
    idx = np.array([0, 4000, 13000, n - 1])
    targets = points[idx] + [[1.0, 2.0, 3.0], [-2.0, 1.0, 0.5], [0.0, 0.0, 2.0], [3.0, 3.0, -1.0]]
    ours = laplace(points, idx, targets, ends=ends)
    ref = piecewise_cubic_laplace(points, idx, targets, ends=ends)
    scale = np.abs(ref - points).max()
    assert np.abs(ours - ref).max() / scale < 1e-9


def test_oracle_agrees_with_dense_solution():
    rng = np.random.default_rng(5)
    for trial in range(30):
        n = int(rng.integers(3, 50))
        points = random_walk(n, 2, 100 + trial)
        k = int(rng.integers(2, min(n, 6) + 1))
        idx = np.sort(rng.choice(n, size=k, replace=False))
        targets = points[idx] + rng.normal(size=(k, 2))
        for ends in ("keep", "free"):
            np.testing.assert_allclose(
                piecewise_cubic_laplace(points, idx, targets, ends=ends),
                dense_laplace(points, idx, targets, ends=ends),
                atol=1e-9,
            )


def test_displacement_is_cubic_between_constraints():
    n = 400
    points = random_walk(n, 2, 3)
    idx = np.array([0, 150, 399])
    result = laplace(points, idx, points[idx] + [[1.0, 0.0], [0.0, 5.0], [2.0, 2.0]])
    fourth = np.diff(result - points, n=4, axis=0)
    away = np.ones(len(fourth), dtype=bool)
    for i in idx:
        away[max(i - 4, 0): i + 1] = False
    assert np.abs(fourth[away]).max() < 1e-12


def test_soft_constraints_approach_hard_ones_as_omega_grows():
    points, _ = lasa_demo("Angle", 0)
    idx = np.array([0, 500, 999])
    targets = points[idx] + [[2.0, 2.0], [-3.0, 0.0], [0.0, 4.0]]
    hard = laplace(points, idx, targets)
    gaps = [np.abs(laplace(points, idx, targets, hard=False, omega=w) - hard).max()
            for w in (1.0, 10.0, 100.0, 1000.0)]
    assert all(b < a for a, b in itertools.pairwise(gaps))
    assert gaps[-1] < 1e-3 * gaps[0]


def test_unmodified_reference_is_returned():
    points, _ = lasa_demo("CShape", 0)
    idx = np.array([0, 300, 999])
    for hard, weights in itertools.product([True, False], ["uniform", "scale"]):
        result = laplace(points, idx, points[idx], hard=hard, weights=weights)
        np.testing.assert_allclose(result, points, atol=1e-12)


def test_translation_of_all_constraints_translates_the_path():
    points = random_walk(300, 3, 9)
    idx = np.array([0, 100, 299])
    result = laplace(points, idx, points[idx] + [1.0, -2.0, 0.5])
    np.testing.assert_allclose(result, points + [1.0, -2.0, 0.5], atol=1e-10)


def test_duplicate_samples_and_near_zero_segments_give_finite_results():
    points, _ = lasa_demo("Multi_Models_1", 3)
    standstill = np.repeat(points, 3, axis=0)  # every sample three times
    for weights in ("uniform", "scale"):
        for data in (points, standstill):
            ids = np.array([0, len(data) // 2, len(data) - 1])
            result = laplace(data, ids, data[ids] + 1.0, weights=weights)
            assert np.all(np.isfinite(result))


def test_any_dimension():
    for d in (1, 2, 5):
        points = random_walk(50, d, d)
        result = laplace(points, [0, 49], points[[0, 49]] + 1.0)
        assert result.shape == (50, d)


def test_bad_inputs_are_explained():
    points = random_walk(10, 2, 0)
    with pytest.raises(ConstraintError, match="at least one constraint"):
        laplace(points, [], np.zeros((0, 2)))
    with pytest.raises(ConstraintError, match="out of range"):
        laplace(points, [10], [[0.0, 0.0]])
    with pytest.raises(ConstraintError, match="unique"):
        laplace(points, [1, 1], [[0.0, 0.0], [0.0, 0.0]])
    with pytest.raises(InputError, match=r"shape \(1, 2\)"):
        laplace(points, [1], [[0.0, 0.0, 0.0]])
    with pytest.raises(ConstraintError, match="at least 2 constraints"):
        laplace(points, [3], [[0.0, 0.0]], ends="free")
    with pytest.raises(InputError, match="omega"):
        laplace(points, [3], [[0.0, 0.0]], hard=False, omega=0.0)
    with pytest.raises(InputError, match="weights"):
        laplace(points, [3], [[0.0, 0.0]], weights="cotangent")
    with pytest.raises(InputError, match="non-finite"):
        laplace(np.full((3, 2), np.nan), [0], [[0.0, 0.0]])


@pytest.mark.parametrize("omega", [1.0, 100.0, 1e9])
def test_soft_agrees_with_the_oracle_for_small_and_huge_weights(omega):
    n = 20000
    points = random_walk(n, 3, 12) * 0.01
    idx = np.array([0, 7000, n - 1])
    targets = points[idx] + [[1.0, 2.0, 3.0], [-2.0, 1.0, 0.5], [3.0, 3.0, -1.0]]
    ours = laplace(points, idx, targets, hard=False, omega=omega)
    ref = piecewise_cubic_laplace(points, idx, targets, hard=False, omega=omega)
    assert np.abs(ours - ref).max() / np.abs(ref - points).max() < 1e-9
