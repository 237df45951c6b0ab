"""Tests of reading and resolving constraints."""

from __future__ import annotations

import io

import numpy as np
import pytest

from laptraj import ConstraintError, InputError, Trajectory, read_constraints, resolve


def traj(n=10, times=True):
    points = np.column_stack([np.arange(n, dtype=float), np.zeros(n)])
    t = np.linspace(0, 1, n) if times else None
    cols = ("t", "x", "y") if times else ("x", "y")
    return Trajectory(cols, points, t)


def load(text, fmt="yaml"):
    return read_constraints(io.StringIO(text), "moves.yaml", fmt)


def test_index_time_offset_position_and_align():
    text = """
constraints:
  - index: -1
    position: [20, 1]
  - time: 0.34
    offset: [0, 2]
  - index: start
    position: [0, 0]
    weight: 2.5
align: [0, -1]
"""
    r = resolve(load(text), traj())
    np.testing.assert_array_equal(r.indices, [0, 3, 9])
    np.testing.assert_array_equal(r.targets, [[0, 0], [3, 2], [20, 1]])
    np.testing.assert_array_equal(r.weights, [2.5, 1, 1])
    np.testing.assert_array_equal(r.align_mask, [True, False, True])


def test_identical_duplicates_merge_and_conflicts_fail():
    same = "constraints:\n- {index: 9, position: [1, 1]}\n- {index: -1, position: [1, 1]}\n"
    assert len(resolve(load(same), traj()).indices) == 1
    clash = "constraints:\n- {index: 9, position: [1, 1]}\n- {index: -1, position: [1, 2]}\n"
    with pytest.raises(ConstraintError, match=r"moves.yaml:3: constraints\[1\]: conflicts"):
        resolve(load(clash), traj())


def test_csv_constraints_match_columns_by_name():
    r = resolve(load("index,y,x\n0,1,2\n-1,5,6\n", "csv"), traj())
    np.testing.assert_array_equal(r.indices, [0, 9])
    np.testing.assert_array_equal(r.targets, [[2, 1], [6, 5]])
    message = r"moves.yaml:1: column 'a' is not a coordinate of the trajectory \(x, y\)"
    with pytest.raises(ConstraintError, match=message):
        resolve(load("index,a,b\n0,1,2\n", "csv"), traj())


def test_exponent_numbers_are_numbers():
    r = resolve(load("constraints:\n- {index: 0, position: [1e3, 2.5E-1]}\n"), traj())
    np.testing.assert_array_equal(r.targets, [[1000.0, 0.25]])


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("constraints:\n- {index: 10, position: [1, 1]}\n", "index 10 is out of range"),
        ("constraints:\n- {index: -11, position: [1, 1]}\n", "index -11 is out of range"),
        ("constraints:\n- {index: 1, position: [1, 1, 1]}\n", "has 3 coordinates"),
        ("constraints:\n- {time: 0.5, position: [1, 1]}\n", "needs a time column"),
        ("constraints:\n- {index: 1, position: [1, 1]}\nalign: [2]\n", "align lists sample 2"),
    ],
)
def test_resolution_errors(text, message):
    with pytest.raises(ConstraintError, match=message):
        resolve(load(text), traj(times="time" not in text))


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("constraints: 3\n", "must be a list"),
        ("foo: []\n", "'constraints' list"),
        ("constraints: []\nextra: 1\n", "unknown key 'extra'"),
        ("constraints:\n- {index: 1}\n", "exactly one of 'position' or 'offset'"),
        ("constraints:\n- {position: [1, 1]}\n", "exactly one of 'index' or 'time'"),
        ("constraints:\n- {index: 1.5, position: [1, 1]}\n", "whole sample number"),
        ("constraints:\n- {index: 1, position: [far, 1]}\n", "expected a number, got 'far'"),
        ("constraints:\n- {index: 1, index: 2, position: [1, 1]}\n",
         "moves.yaml:2: duplicate key 'index'"),
        ("constraints:\n- 5\n", r"moves.yaml:2: constraints\[0\]: expected a mapping"),
        ("constraints:\n- {index: 1, position: [1, 1], weight: 0}\n", "weight must be positive"),
        ("constraints:\n- {index: 1, position: [1, 1], colour: red}\n", "unknown key 'colour'"),
        ("constraints:\n- {index: true, position: [1, 1]}\n", "whole sample number"),
    ],
)
def test_reading_errors_name_the_line(text, message):
    with pytest.raises(InputError, match=message):
        load(text)
