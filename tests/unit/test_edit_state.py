"""EditState.replace: the same result as dataclasses.replace, without re-freezing."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from laptraj.stages.base import EditState


def _state() -> EditState:
    points = np.arange(12.0).reshape(4, 3)
    return EditState.start(points, [0, 3], [[0, 0, 0], [1, 1, 1]], times=np.arange(4.0))


def test_replace_equals_dataclasses_replace_and_freezes_what_it_is_given():
    state = _state()
    moved = np.ones((4, 3))
    fast = state.replace(points=moved, figures={"a": 1})
    slow = dataclasses.replace(state, points=moved, figures={"a": 1})
    for field in dataclasses.fields(EditState):
        a, b = getattr(fast, field.name), getattr(slow, field.name)
        if isinstance(a, np.ndarray):
            np.testing.assert_array_equal(a, b)
            assert not a.flags.writeable
        else:
            assert a == b
    assert not np.shares_memory(fast.points, moved)  # a writeable input is copied
    moved[0, 0] = 5.0
    assert fast.points[0, 0] == 1.0
    assert fast.reference is state.reference and fast.times is state.times
    assert state.points[0, 0] == 0.0 and state.figures == {}


def test_replace_refuses_an_unknown_field():
    with pytest.raises(TypeError, match="pointz"):
        _state().replace(pointz=np.zeros((4, 3)))
