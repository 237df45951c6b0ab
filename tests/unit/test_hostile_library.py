"""Hostile arguments to the library are a LaptrajError with a clear message.

Text or objects where numbers belong raised numpy's bare ValueError or TypeError,
and complex points were cast to floats with their imaginary parts dropped (a
ComplexWarning, and an edit of other numbers than given); a negative hold for
``laptraj.retime`` was said to leave nothing to time.
"""

from __future__ import annotations

import numpy as np
import pytest

import laptraj
from laptraj.errors import InputError

P = np.column_stack([np.linspace(0.0, 10.0, 12), np.sin(np.linspace(0.0, 3.0, 12))])


@pytest.mark.parametrize("points, message", [
    ([["a", "b"], ["c", "d"], ["e", "f"]],
     "`points` must hold real numbers (could not convert string to float: 'a')"),
    (np.array([[object(), 1], [2, 3], [4, 5]]),
     "`points` must hold real numbers (float() argument must be a string or a real number, "
     "not 'object')"),
    (P + 1j, "`points` must hold real numbers, got dtype complex128"),
])
def test_points_that_are_not_real_numbers(points, message):
    with pytest.raises(InputError) as caught:
        laptraj.edit(points, [0], [[0.0, 0.0]], stages="align,laplace")
    assert str(caught.value) == message


def test_targets_that_are_not_real_numbers():
    with pytest.raises(InputError) as caught:
        laptraj.laplace(P, [0, -1], [[0.0, 0.0], ["far", 1.0]])
    assert str(caught.value) == ("targets must hold real numbers (could not convert string "
                                 "to float: 'far')")
    with pytest.raises(InputError) as caught:
        laptraj.laplace(P, [0, -1], np.array([[0.0, 0.0], [1.0, 1j]]))
    assert str(caught.value) == "targets must hold real numbers, got dtype complex128"


def test_real_points_edit_as_before():
    as_ints = np.rint(P * 10).astype(int)
    got = laptraj.laplace(as_ints, [0, -1], [[0, 0], [100, 3]])
    want = laptraj.laplace(as_ints.astype(float), [0, -1], [[0.0, 0.0], [100.0, 3.0]])
    np.testing.assert_array_equal(got, want)


def test_a_negative_hold_is_out_of_range():
    times = np.linspace(0.0, 1.1, 12)
    with pytest.raises(InputError) as caught:
        laptraj.retime(P, times, hold_until=-3)
    assert str(caught.value) == ("a hold until sample -3 is out of range for 12 samples "
                                 "(valid: 0..10, leaving a sample to time)")


def test_a_stage_list_as_one_text_is_split_at_commas():
    """``stages="align,laplace"`` runs those two stages (it was split into letters)."""
    as_text = laptraj.edit(P, [0, -1], [[0.0, 0.0], [10.0, 2.0]], stages="align, laplace")
    as_list = laptraj.edit(P, [0, -1], [[0.0, 0.0], [10.0, 2.0]], stages=["align", "laplace"])
    np.testing.assert_array_equal(as_text.points, as_list.points)
    with pytest.raises(InputError) as caught:
        laptraj.edit(P, [0], [[0.0, 0.0]], stages="foo")
    assert str(caught.value).startswith("pipeline: unknown stage 'foo' (expected one of ")
