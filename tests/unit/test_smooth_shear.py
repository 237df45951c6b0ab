"""Tests of the baselines: Laplacian smoothing (eq 24) and piecewise shearing (Fig. 5)."""

from __future__ import annotations

import numpy as np
import pytest

from laptraj.errors import ConstraintError, InputError
from laptraj.stages import shear as shear_module
from laptraj.stages import smooth as smooth_module
from laptraj.stages.base import EditState
from laptraj.stages.shear import shear
from laptraj.stages.smooth import smooth
from tests.lasa import lasa_demo

# ------------------------------------------------------------------ smooth


def slow_smooth(points, fixed, iterations):
    """Eq 24 written as a loop over samples, each pass from a frozen copy."""
    p = np.array(points, dtype=float)
    held = set(fixed) | {0, len(p) - 1}
    for _ in range(iterations):
        old = p.copy()
        for i in range(1, len(p) - 1):
            if i not in held:
                p[i] = (old[i - 1] + old[i + 1]) / 2
    return p


def test_smoothing_matches_eq_24_jacobi_iterations():
    rng = np.random.default_rng(0)
    points = np.cumsum(rng.normal(size=(30, 3)), axis=0)
    for iterations in (0, 1, 3):
        expected = slow_smooth(points, [7, 8, 20], iterations)
        assert np.allclose(smooth(points, [7, 8, 20], iterations), expected, atol=1e-14)


def test_smoothing_holds_endpoints_and_fixed_samples_and_copies():
    points, _ = lasa_demo("Angle", 0)
    fixed = np.array([100, 500])
    result = smooth(points, fixed, 5)
    assert np.array_equal(result[[0, 999]], points[[0, 999]])
    assert np.array_equal(result[fixed], points[fixed])
    assert not np.allclose(result, points)
    assert np.array_equal(smooth(points, fixed, 0), points)
    assert smooth(points, fixed, 0) is not points


def test_uniform_straight_line_is_a_fixed_point():
    line = np.linspace([0.0, 1.0], [5.0, -2.0], 40)
    assert np.allclose(smooth(line, [10], 7), line, atol=1e-14)


def test_smooth_stage_copies_targets_first():
    points = np.cumsum(np.ones((10, 2)), axis=0) ** 1.2
    state = EditState.start(points, [0, 5, 9], points[[0, 5, 9]] + [1.0, 0.0])
    out = smooth_module.STAGE.run(state, {"iterations": 2})
    assert np.array_equal(out.points[[0, 5, 9]], state.targets)
    assert smooth_module.STAGE.param("iterations").flag == "--smooth-iterations"


@pytest.mark.parametrize(
    "args,error,message",
    [
        ((np.zeros(5), [0], 1), InputError, r"Expected `points` with shape \(n, d\)"),
        ((np.zeros((5, 2)), [7], 1), ConstraintError, r"`fixed` index 7 is out of range"),
        ((np.zeros((5, 2)), [0], -1), InputError, r"`iterations` must be at least 0, got -1"),
        ((np.zeros((5, 2)), [0], 1.5), InputError, r"`iterations` must be a whole number"),
        ((np.full((5, 2), np.inf), [0], 1), InputError, r"non-finite"),
    ],
)
def test_smooth_invalid_input(args, error, message):
    with pytest.raises(error, match=message):
        smooth(*args)


# ------------------------------------------------------------------- shear


def test_fig5_straight_line_bends_only_at_the_constrained_samples():
    line = np.column_stack((np.linspace(0, 10, 21), np.zeros(21)))
    result = shear(line, [0, 10, 20], [[0, 0], [5, 2], [10, 0]])
    assert np.allclose(result[:, 0], line[:, 0])
    assert np.allclose(result[:11, 1], np.linspace(0, 2, 11))
    assert np.allclose(result[10:, 1], np.linspace(2, 0, 11))
    turns = np.abs(np.diff(np.diff(result[:, 1])))
    assert np.flatnonzero(turns > 1e-12).tolist() == [9]  # one kink, at sample 10


def test_displacement_is_linear_in_arc_length_and_constant_outside():
    rng = np.random.default_rng(1)
    reference = np.cumsum(rng.uniform(0.1, 2.0, size=(50, 2)), axis=0)
    indices, targets = np.array([30, 10]), np.array([[3.0, 4.0], [-1.0, 2.0]])
    targets = reference[indices] + targets
    result = shear(reference, indices, targets)
    shift = result - reference
    arc = np.concatenate(([0], np.cumsum(np.linalg.norm(np.diff(reference, axis=0), axis=1))))
    weight = (arc[10:31] - arc[10]) / (arc[30] - arc[10])
    expected = (1 - weight)[:, None] * [-1.0, 2.0] + weight[:, None] * [3.0, 4.0]
    assert np.allclose(shift[10:31], expected, atol=1e-12)
    assert np.allclose(shift[:10], [-1.0, 2.0]) and np.allclose(shift[31:], [3.0, 4.0])
    assert np.array_equal(result[indices], targets)


def test_unmodified_reference_and_single_constraint():
    reference, _ = lasa_demo("Sshape", 0)
    assert np.array_equal(shear(reference, [0, 999], reference[[0, 999]]), reference)
    moved = shear(reference, [400], reference[[400]] + [1.0, -2.0])
    assert np.allclose(moved - reference, [1.0, -2.0])


def test_duplicate_samples_between_constraints_are_interpolated_by_index():
    points = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    result = shear(points, [1, 3], [[1.0, 0.0], [1.0, 2.0]])
    assert np.all(np.isfinite(result))
    assert np.allclose(result[:, 1], [0.0, 0.0, 1.0, 2.0, 2.0])


def test_shear_stage_uses_the_reference_not_the_current_points():
    reference = np.column_stack((np.arange(10.0), np.zeros(10)))
    state = EditState.start(reference, [0, 9], [[0.0, 0.0], [9.0, 3.0]])
    state = state.replace(points=reference + 100.0)
    out = shear_module.STAGE.run(state, {})
    assert np.allclose(out.points[:, 1], np.linspace(0, 3, 10))
    assert shear_module.STAGE.params == ()


@pytest.mark.parametrize(
    "args,error,message",
    [
        ((np.zeros((5, 2)), [], np.zeros((0, 2))), ConstraintError, r"at least one constraint"),
        ((np.zeros((5, 2)), [5], [[0.0, 0.0]]), ConstraintError, r"index 5 is out of range"),
        ((np.zeros((5, 2)), [1, 1], np.zeros((2, 2))), ConstraintError, r"must be unique"),
        ((np.zeros((5, 2)), [1], np.zeros((1, 3))), InputError,
         r"Expected targets with shape \(1, 2\), got shape \(1, 3\)"),
        ((np.zeros((5, 2)), [1.0], np.zeros((1, 2))), InputError, r"must be integers"),
    ],
)
def test_shear_invalid_input(args, error, message):
    with pytest.raises(error, match=message):
        shear(*args)
