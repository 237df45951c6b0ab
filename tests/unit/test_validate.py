"""The library's one set of input checks: indices, targets and weights."""

from __future__ import annotations

import numpy as np
import pytest

from laptraj import ConstraintError, InputError, arap, edit, laplace, shear, smooth
from laptraj._validate import sample_indices


def _walk(n=30, seed=3):
    return np.cumsum(np.random.default_rng(seed).normal(size=(n, 2)), axis=0)


def test_negative_indices_count_from_the_end_everywhere():
    points = _walk()
    n = len(points)
    targets = points[[0, -1]] + [[1.0, 0.0], [0.0, 2.0]]
    for negative, positive in (([0, -1], [0, n - 1]), ([-n, -1], [0, n - 1])):
        assert np.array_equal(laplace(points, negative, targets),
                              laplace(points, positive, targets))
        assert np.array_equal(shear(points, negative, targets), shear(points, positive, targets))
        assert np.array_equal(smooth(points, negative), smooth(points, positive))
        start = laplace(points, positive, targets)
        assert np.array_equal(arap(start, points, negative), arap(start, points, positive))
        assert np.array_equal(edit(points, negative, targets).points,
                              edit(points, positive, targets).points)


@pytest.mark.parametrize("call", [
    lambda p, i: laplace(p, i, np.zeros((len(i), 2))),
    lambda p, i: shear(p, i, np.zeros((len(i), 2))),
    lambda p, i: edit(p, i, np.zeros((len(i), 2))),
], ids=["laplace", "shear", "edit"])
def test_one_index_rule_and_one_message(call):
    points = _walk(10)
    with pytest.raises(ConstraintError,
                       match=r"^constraint index -11 is out of range: expected -10 <= index < 10$"):
        call(points, [-11])
    with pytest.raises(ConstraintError, match=r"^constraint index 10 is out of range"):
        call(points, [10])
    with pytest.raises(ConstraintError, match=r"^constraint indices must be unique$"):
        call(points, [9, -1])  # the same sample twice
    with pytest.raises(InputError, match=r"^constraint indices must be integers, got dtype"):
        call(points, [1.0])


def test_sample_indices_returns_non_negative_ints():
    out = sample_indices([-1, 0, -3], 5, "x")
    assert out.dtype == np.intp and out.tolist() == [4, 0, 2]
    assert sample_indices([], 5, "x").size == 0


def test_edit_input_checks():
    points = _walk(12)
    targets = points[[0, -1]]
    with pytest.raises(InputError, match=r"shape \(n, d\), n >= 2, got shape \(12,\)"):
        edit(points[:, 0], [0, -1], targets)
    with pytest.raises(InputError, match=r"Expected targets with shape \(2, 2\), got shape"):
        edit(points, [0, -1], targets[:1])
    with pytest.raises(InputError, match=r"targets contain non-finite values"):
        edit(points, [0, -1], [[0.0, np.nan], [1.0, 1.0]])
    with pytest.raises(InputError, match=r"Expected 2 constraint weights, got 3"):
        edit(points, [0, -1], targets, constraint_weights=[1.0, 1.0, 1.0])


@pytest.mark.parametrize("bad", [0.0, -1.0, np.inf, np.nan])
def test_soft_weights_must_be_positive_and_finite(bad):
    points = _walk(12)
    targets = points[[0, -1]] + 1.0
    message = r"^constraint weights must be positive finite numbers$"
    with pytest.raises(InputError, match=message):
        edit(points, [0, -1], targets, constraint_weights=[1.0, bad])
    with pytest.raises(InputError, match=message):
        laplace(points, [0, -1], targets, hard=False, constraint_weights=[1.0, bad])
    middle = points[[0, 6, -1]] + [[0.0, 0.0], [3.0, 0.0], [0.0, 0.0]]
    options = {"stages": ("laplace",), "params": {"laplace": {"hard": False}}}
    heavy = edit(points, [0, 6, -1], middle, constraint_weights=[1.0, 4.0, 1.0], **options)
    even = edit(points, [0, 6, -1], middle, **options)
    # A heavier weight pulls its sample closer to its target.
    assert 0 < np.linalg.norm(heavy.points[6] - middle[1]) < np.linalg.norm(
        even.points[6] - middle[1])


@pytest.mark.parametrize("call", [
    lambda p: smooth(p, [0]),
    lambda p: arap(p, p, [0]),
    lambda p: edit(p, [0], p[:1]),
], ids=["smooth", "arap", "edit"])
def test_one_points_check_and_one_message(call):
    points = _walk(6)
    with pytest.raises(InputError, match=r"^Expected `points` with shape \(n, d\)(, n >= 2)?, "
                       r"got shape \(6,\)$"):
        call(points[:, 0])
    points[3, 1] = np.nan
    with pytest.raises(InputError, match=r"^`points` contains a non-finite value in row 3$"):
        call(points)


def test_edit_weights_is_a_deprecated_name_of_constraint_weights():
    points = _walk(12)
    targets = points[[0, 6, -1]] + [[0.0, 0.0], [3.0, 0.0], [0.0, 0.0]]
    options = {"stages": ("laplace",), "params": {"laplace": {"hard": False}}}
    new = edit(points, [0, 6, -1], targets, constraint_weights=[1.0, 4.0, 1.0], **options)
    with pytest.warns(DeprecationWarning, match=r"edit\(weights=\.\.\.\) is renamed "
                      r"constraint_weights=\.\.\."):
        old = edit(points, [0, 6, -1], targets, weights=[1.0, 4.0, 1.0], **options)
    assert np.array_equal(old.points, new.points)
    with pytest.raises(InputError, match=r"^edit\(\) takes constraint_weights, not both"):
        edit(points, [0, 6, -1], targets, weights=[1.0, 4.0, 1.0],
             constraint_weights=[1.0, 4.0, 1.0], **options)
