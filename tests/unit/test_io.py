"""Tests of the trajectory readers and writers."""

from __future__ import annotations

import io

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from laptraj import InputError, Trajectory, read_trajectory, write_trajectory
from laptraj.io import write_atomic


def read(text, fmt="csv"):
    return read_trajectory(io.StringIO(text), "demo.csv", fmt)


def write(trajectory, fmt="csv", precision=None):
    out = io.StringIO()
    write_trajectory(out, trajectory, fmt, precision)
    return out.getvalue()


def test_csv_with_bom_comments_and_a_time_column_in_the_middle():
    text = "\ufeff# recorded\nx,time,y\n0,0,1\n\n# pause\n1,0.5,2\r\n2,1.0,3\n"
    traj = read(text)
    assert traj.columns == ("x", "time", "y")
    assert traj.coordinate_columns == ("x", "y")
    np.testing.assert_array_equal(traj.times, [0.0, 0.5, 1.0])
    np.testing.assert_array_equal(traj.points, [[0, 1], [1, 2], [2, 3]])
    assert write(traj) == "x,time,y\n0.0,0.0,1.0\n1.0,0.5,2.0\n2.0,1.0,3.0\n"


def test_yaml_trajectory_with_times():
    text = "columns: [x, y]\nt: [0, 1]\npoints:\n  - [0, 1]\n  - [2, 3.5]\n"
    traj = read(text, "yaml")
    assert traj.columns == ("t", "x", "y")
    np.testing.assert_array_equal(traj.points, [[0, 1], [2, 3.5]])
    again = read(write(traj, "yaml"), "yaml")
    np.testing.assert_array_equal(again.table(), traj.table())


def test_precision_gives_significant_digits():
    traj = Trajectory(("x",), np.array([[1 / 3], [2 / 3]]))
    assert write(traj, precision=4) == "x\n0.3333\n0.6667\n"


finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@settings(max_examples=60, deadline=None, derandomize=True, database=None)
@given(arrays(np.float64, st.tuples(st.integers(2, 8), st.integers(1, 4)), elements=finite),
       st.sampled_from(["csv", "yaml"]))
def test_round_trip_is_exact(table, fmt):
    traj = Trajectory(tuple(f"c{j}" for j in range(table.shape[1])), table)
    again = read(write(traj, fmt), fmt)
    np.testing.assert_array_equal(again.points, table)
    assert write(again, fmt) == write(traj, fmt)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "empty"),
        ("# only\n", "no header"),
        ("x,y\n", "header only"),
        ("x,y\n1,2\n3\n", r"demo.csv:3: expected 2 values, got 1"),
        ("x,y\n1,2\n3,abc\n", r"demo.csv:3: column 'y': not a number: 'abc'"),
        ("x,y\n1,2\n3,nan\n", r"demo.csv:3: column 'y': not a finite number"),
        ("x,y\n1,2\n3,1e309\n", r"demo.csv:3: column 'y': not a finite number"),
        # 401 digits, quoted cut in the middle (the first 40 read as a finite 1e39)
        ("x,y\n1,2\n3,1" + "0" * 400 + "\n",
         r"demo.csv:3: column 'y': not a finite number: '10000+\.\.\.0000+'$"),
        ("x,y\n1,2\n", "at least 2 samples"),
        ("x,x\n1,2\n3,4\n", "appears more than once"),
        ("t,x\n0,1\n# note\n0,2\n", r"demo.csv:4: time must increase strictly, got t = 0.0"),
        ("1,2\n3,4\n", "must name the columns"),
    ],
)
def test_bad_csv_is_explained(text, message):
    with pytest.raises(InputError, match=message):
        read(text)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("- 1\n- 2\n", "expected a mapping"),
        ("columns: [x]\npoints: [[1], [abc]]\n", "expected a number, got 'abc'"),
        ("columns: [x]\npoints: [[1]]\npoints: [[2]]\n", "demo.csv:3: duplicate key 'points'"),
        ("columns: [x]\nt: [0, 1]\ntime: [0, 1]\npoints: [[1], [2]]\n", "not both"),
        ("columns: [x]\npoints: [[1], [true]]\n", "expected a number"),
        ("columns: [x, y]\npoints: [[1, 2], [3]]\n", r"points\[1\]: expected 2 values"),
        ("columns: [x]\npoints: [[1], [2]]\nextra: 1\n", "unknown key 'extra'"),
        ("!!python/object/apply:os.system [echo hi]\n", "only plain YAML"),
        ("columns: [x\n", "not valid YAML"),
    ],
)
def test_bad_yaml_is_explained(text, message):
    with pytest.raises(InputError, match=message):
        read(text, "yaml")


def test_atomic_write_leaves_the_target_alone_on_error(tmp_path):
    target = tmp_path / "out.csv"
    target.write_text("old\n")

    def broken(stream):
        stream.write("half")
        raise RuntimeError("boom")

    with pytest.raises(RuntimeError):
        write_atomic(target, broken)
    assert target.read_text() == "old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["out.csv"]
    write_atomic(target, lambda s: s.write("new\n"))
    assert target.read_text() == "new\n"
