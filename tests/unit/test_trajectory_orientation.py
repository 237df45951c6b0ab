"""Orientation columns of a trajectory: found by name, checked, written back."""

import io

import numpy as np
import pytest

from laptraj.errors import InputError
from laptraj.io import read_trajectory, write_trajectory
from laptraj.trajectory import Trajectory, orientation_layout

S = 0.5 ** 0.5


def read(text, fmt="csv", **layout):
    return read_trajectory(io.StringIO(text), "pose.csv", fmt, **layout)


def test_columns_found_by_name_in_any_order():
    text = ("qw,x,qz,t,y,qy,qx,z\n"
            f"1,0,0,0,0,0,0,0\n"
            f"{S},1,{S},1,0,0,0,0\n"
            f"0,2,-1,2,0,0,0,1\n")  # a hemisphere flip: (0, 0, -1, 0) after (0, 0, S, S)
    traj = read(text)
    assert traj.coordinate_columns == ("x", "y", "z")
    assert traj.orientation_columns == ("qx", "qy", "qz", "qw")
    np.testing.assert_array_equal(traj.points, [[0, 0, 0], [1, 0, 0], [2, 0, 1]])
    # scalar last internally; the flip of the last sample is removed
    np.testing.assert_array_equal(traj.orientation, [[0, 0, 0, 1], [0, 0, S, S], [0, 0, 1, 0]])
    out = io.StringIO()
    write_trajectory(out, traj, "csv", precision=3)
    lines = out.getvalue().splitlines()
    assert lines[0] == "qw,x,qz,t,y,qy,qx,z"
    # quaternions are written exactly even with --precision
    assert lines[2] == f"{S!r},1,{S!r},1.0,0,0.0,0.0,0"
    assert lines[3] == "0.0,2,1.0,2.0,0,0.0,0.0,1"


def test_explicit_columns_scalar_first():
    text = "x,y,quat_w,quat_x,quat_y,quat_z\n0,0,1,0,0,0\n1,0,0,1,0,0\n"
    traj = read(text, orientation="quat_w,quat_x,quat_y,quat_z")
    assert traj.orientation_columns == ("quat_x", "quat_y", "quat_z", "quat_w")
    np.testing.assert_array_equal(traj.orientation, [[0, 0, 0, 1], [1, 0, 0, 0]])
    assert traj.coordinate_columns == ("x", "y")
    # without the option the four columns are positions
    assert read(text).d == 6
    # scalar last when the first name does not end in w
    assert orientation_layout(("a", "b", "c", "d", "x"), "a,b,c,d") == (("a", "b", "c", "d"),
                                                                        False)
    assert traj.orientation_scalar_first


def test_yaml_orientation_round_trip():
    text = ("columns: [x, qx, qy, qz, qw]\nt: [0, 1]\n"
            "points:\n- [0, 0, 0, 0, 1]\n- [1, 1, 0, 0, 0]\n")
    traj = read(text, "yaml")
    out = io.StringIO()
    write_trajectory(out, traj, "yaml")
    again = read(out.getvalue(), "yaml")
    np.testing.assert_array_equal(again.orientation, traj.orientation)
    np.testing.assert_array_equal(again.points, [[0], [1]])


@pytest.mark.parametrize("text, options, message", [
    ("x,qx,qy,qz\n0,0,0,0\n1,0,0,0\n", {},
     r"pose.csv: has orientation column\(s\) qx, qy, qz but not qw"),
    ("x,qx,qy,qz,qw\n0,0,0,0,1\n# note\n1,0,0,0,1.01\n", {},
     r"pose.csv:4: quaternion has norm 1.01, expected 1 within 1e-06 \(use --normalize"),
    ("x,qx,qy,qz,qw\n0,0,0,0,1\n1,0,nan,0,1\n", {},
     r"pose.csv:3: column 'qy': not a finite number"),
    ("x,qx,qy,qz,qw\n0,0,0,0,0\n1,0,0,0,1\n", {"normalize": True},
     r"pose.csv:2: quaternion of norm 0 has no direction"),
    ("qx,qy,qz,qw\n0,0,0,1\n0,0,0,1\n", {},
     r"pose.csv: no position columns besides the orientation"),
    ("x,a,b,c,d\n0,0,0,0,1\n1,0,0,0,1\n", {"orientation": "a,b,c"},
     r"expected four different column names, got 'a,b,c'"),
    ("x,a,b,c,d\n0,0,0,0,1\n1,0,0,0,1\n", {"orientation": "a,b,c,e"},
     r"pose.csv: orientation column 'e' is not among the columns"),
])
def test_bad_orientation_input(text, options, message):
    with pytest.raises(InputError, match=message):
        read(text, **options)


def test_yaml_errors_name_the_row_line():
    text = "columns: [x, qx, qy, qz, qw]\npoints:\n- [0, 0, 0, 0, 1]\n- [1, 0, 0, 0, 2]\n"
    with pytest.raises(InputError, match=r"pose.csv:4: quaternion has norm 2"):
        read(text, "yaml")


def test_normalize_accepts_and_normalises():
    traj = read("x,qx,qy,qz,qw\n0,0,0,0,2\n1,0,0,3,0\n", normalize=True)
    np.testing.assert_array_equal(traj.orientation, [[0, 0, 0, 1], [0, 0, 1, 0]])


def test_plain_trajectory_unchanged():
    traj = Trajectory.from_table(("t", "x", "y"), np.array([[0, 1, 2], [1, 3, 4.0]]))
    assert traj.orientation is None and traj.orientation_columns is None
    np.testing.assert_array_equal(traj.table(), [[0, 1, 2], [1, 3, 4]])
