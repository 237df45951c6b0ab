"""Orientation constraint kinds: reading, compiling, errors."""

import io

import numpy as np
import pytest

from laptraj import orientation as ori
from laptraj.constraints import read_constraints, resolve
from laptraj.errors import ConstraintError, InputError
from laptraj.io import read_trajectory
from laptraj.orientation import orientation_constraints

S = 0.5 ** 0.5
POSE = "x,y,z,qx,qy,qz,qw\n0,0,0,0,0,0,1\n1,0,0,0,0,0,1\n2,0,0,0,0,1,0\n"


def compile_(yaml_text, csv_text=POSE, **layout):
    traj = read_trajectory(io.StringIO(csv_text), "pose.csv", "csv", **layout)
    cset = read_constraints(io.StringIO(yaml_text), "moves.yaml")
    return traj, resolve(cset, traj)


def test_absolute_keep_and_rotate():
    traj, system = compile_(
        "constraints:\n"
        "  - index: -1\n    position: [3, 0, 0]\n    orientation: [0, 0.7071068, 0, 0.7071068]\n"
        "  - index: 0\n    orientation: keep\n"
        "  - index: 1\n    rotate: {axis: [0, 0, 2], angle: 0.5}\n")
    indices, targets = orientation_constraints(system)
    np.testing.assert_array_equal(indices, [0, 1, 2])
    np.testing.assert_array_equal(targets[0], [0, 0, 0, 1])
    assert ori.angle_between(targets[1], ori.exp([0, 0, 0.5])) < 1e-15
    np.testing.assert_allclose(targets[2], [0, S, 0, S], atol=1e-7)
    assert np.linalg.norm(targets[2]) == pytest.approx(1, abs=1e-15)
    np.testing.assert_array_equal(system.indices, [2])  # the only positional constraint
    assert "orientation" in system.kinds


def test_absolute_orientation_in_the_files_convention():
    csv_text = "x,w,i,j,k\n0,1,0,0,0\n1,1,0,0,0\n"
    _, system = compile_("constraints:\n  - index: 1\n    orientation: [0, 1, 0, 0]\n",
                         csv_text, orientation="w,i,j,k")
    np.testing.assert_array_equal(orientation_constraints(system)[1], [[1, 0, 0, 0]])


@pytest.mark.parametrize("yaml_text, message", [
    ("constraints:\n  - index: 0\n    orientation: [0, 0, 0, 2]\n",
     r"moves.yaml:2: constraints\[0\]: orientation has norm 2, expected a unit quaternion"),
    ("constraints:\n  - index: 0\n    orientation: [0, 0, 1]\n",
     r"orientation must have 4 quaternion components, got 3"),
    ("constraints:\n  - index: 0\n    orientation: hold\n",
     r"orientation must be a list of 4 quaternion components or 'keep', got 'hold'"),
    ("constraints:\n  - index: 0\n    orientation: keep\n    rotate: {axis: [0, 0, 1], angle: 1}\n",
     r"give 'orientation' or 'rotate', not both"),
    ("constraints:\n  - index: 0\n    rotate: {axis: [0, 0, 0], angle: 1}\n",
     r"rotate: axis must not be the zero vector"),
    ("constraints:\n  - index: 0\n    rotate: {axis: [0, 0, 1]}\n",
     r"rotate: missing 'angle'"),
])
def test_bad_orientation_constraints(yaml_text, message):
    with pytest.raises(InputError, match=message):
        compile_(yaml_text)


def test_orientation_constraint_needs_orientation_columns():
    with pytest.raises(ConstraintError, match=r"constraints\[0\]: an orientation constraint "
                                              r"needs orientation columns"):
        compile_("constraints:\n  - index: 0\n    orientation: keep\n", "x,y\n0,0\n1,1\n")


def test_conflicting_orientations():
    with pytest.raises(ConstraintError, match=r"both constrain the orientation of sample 0"):
        compile_("constraints:\n  - index: 0\n    orientation: keep\n"
                 "  - index: start\n    rotate: {axis: [1, 0, 0], angle: 0.1}\n")


@pytest.mark.parametrize("axis, angle, same_as", [
    ("[0, 0, 1e-300]", "0.5", [0, 0, 0.5]),  # the axis' squares underflow
    ("[0, 1e308, 1e308]", "0.5", [0, 0.5 * 0.5 ** 0.5, 0.5 * 0.5 ** 0.5]),  # they overflow
    ("[0, 0, 1]", "6.783185307179586", [0, 0, 0.5]),  # 2 pi + 0.5: the same rotation
])
def test_rotations_of_extreme_axes_and_angles(axis, angle, same_as):
    _, system = compile_(f"constraints:\n  - index: 1\n    rotate: {{axis: {axis}, "
                         f"angle: {angle}}}\n")
    _, targets = orientation_constraints(system)
    assert ori.angle_between(targets[0], ori.exp(same_as)) < 1e-14


def test_a_huge_angle_is_a_unit_rotation():
    _, system = compile_("constraints:\n  - index: 1\n    rotate: {axis: [0, 0, 1], "
                         "angle: 1e300}\n")
    _, targets = orientation_constraints(system)
    assert np.all(np.isfinite(targets)) and np.linalg.norm(targets[0]) == pytest.approx(1.0)
    assert targets[0][:2].tolist() == [0.0, 0.0]  # about z
