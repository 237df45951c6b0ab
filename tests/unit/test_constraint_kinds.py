"""Reading, validating and resolving the constraint kinds beyond equality rows."""

from __future__ import annotations

import io

import numpy as np
import pytest

from laptraj import ConstraintError, InputError, Trajectory, read_constraints, resolve
from laptraj.constraints.kinds import KINDS
from laptraj.pipeline import build_pipeline, run_pipeline


def traj(n=10, d=2):
    points = np.zeros((n, d))
    points[:, 0] = np.arange(n, dtype=float)
    return Trajectory(tuple("xyz"[:d]), points, None)


def load(text):
    return read_constraints(io.StringIO(text), "moves.yaml")


FULL = """\
constraints:
  - index: -1
    position: [9.0, 5.0]
    tolerance: 0.05
  - index: 4
    region: {min: [3, -2], max: [5, 0]}
  - index: 0
    direction: [2.0, 0.0]
    position: [0, 0]
obstacles:
  - sphere: {center: [6.0, 0.0], radius: 0.5}
  - box: {min: [1.5, -0.2], max: [2.5, 0.2]}
clearance: 0.1
bounds: {min: [-50, -50], max: [50, 50]}
closed: false
"""


def test_every_kind_compiles_to_the_canonical_form():
    s = resolve(load(FULL), traj())
    assert s.kinds == {"position", "ball", "region", "direction", "obstacle", "bounds"}
    np.testing.assert_array_equal(s.indices, [0])
    (ball,) = s.balls
    assert (ball.index, ball.radius) == (9, 0.05)
    np.testing.assert_array_equal(ball.center, [9, 5])
    (region,) = s.regions
    np.testing.assert_array_equal([region.lo, region.hi], [[3, -2], [5, 0]])
    (direction,) = s.directions
    np.testing.assert_array_equal(direction.unit, [1, 0])
    assert [o.shape for o in s.obstacles] == ["sphere", "box"]
    assert s.clearance == 0.1 and not s.closed
    assert s.bounds.where == "moves.yaml:14: bounds"
    assert region.where == "moves.yaml:5: constraints[1]"
    # align fits the equality targets and the ball centres
    idx, tg, _ = s.align_targets()
    np.testing.assert_array_equal(idx, [0, 9])
    np.testing.assert_array_equal(tg, [[0, 0], [9, 5]])


def test_equality_only_files_stay_equality_only():
    s = resolve(load("constraints:\n- {index: 1, position: [1, 1], tolerance: 0}\n"), traj())
    assert s.equality_only and s.kinds == {"position"}
    assert s.balls == () and s.obstacles == ()


def test_obstacle_distance_and_support():
    s = resolve(load(FULL), traj())
    sphere, box = s.obstacles
    np.testing.assert_allclose(sphere.distance(np.array([[6, 2.0], [6, 0]])), [1.5, -0.5])
    np.testing.assert_allclose(box.distance(np.array([[2, 1.2], [2, 0.0], [3.5, 0]])),
                               [1.0, -0.2, 1.0])
    np.testing.assert_allclose(box.support(np.array([[0, 1.0], [-1, 0.0]])), [0.2, -1.5])
    np.testing.assert_allclose(sphere.support(np.array([[0.6, 0.8]])), [3.6 + 0.5])


def test_registry_names_every_kind():
    assert set(KINDS) == {"position", "region", "direction", "bounds", "obstacle", "closed",
                          "orientation", "hold"}


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("constraints:\n- {index: 1, position: [1, 1], tolerance: -0.1}\n",
         r"moves.yaml:2: constraints\[0\]: tolerance must be at least 0"),
        ("constraints:\n- {index: 1, tolerance: 0.1}\n", "'tolerance' needs a 'position'"),
        ("constraints:\n- {index: 1, position: [1, 1], tolerance: 0.1, weight: 2}\n",
         "not both"),
        ("constraints:\n- {index: 1, region: {min: [0, 2], max: [1, 1]}}\n",
         r"moves.yaml:2: constraints\[0\]: region: min\[1\] = 2.0 is greater than max\[1\]"),
        ("constraints:\n- {index: 1, region: {min: [0], max: [1, 1]}}\n",
         "min has 1 coordinates but max has 2"),
        ("constraints:\n- {index: 1, region: {min: [0, 0]}}\n", "missing 'max'"),
        ("constraints:\n- {index: 1, region: [0, 1]}\n", "expected a mapping with min, max"),
        ("constraints:\n- {index: 1, region: {min: [0, 0], max: [1, 1]}, position: [1, 1]}\n",
         "give one of 'position' or 'region', not both"),
        ("constraints:\n- {index: 1, direction: [0, 0]}\n",
         r"constraints\[0\]: direction must not be the zero vector"),
        ("constraints:\n- {index: 1, direction: 1}\n", "expected a list of coordinates"),
        ("obstacles:\n- sphere: {center: [1, 1], radius: -1}\n",
         r"moves.yaml:2: obstacles\[0\]: sphere: radius must be positive"),
        ("obstacles:\n- sphere: {center: [1, 1], radius: 0}\n", "radius must be positive"),
        ("obstacles:\n- sphere: {center: [1, 1]}\n", "missing 'radius'"),
        ("obstacles:\n- box: {min: [1, 1], max: [0, 2]}\n",
         r"obstacles\[0\]: box: min\[0\] = 1.0 is greater than max\[0\]"),
        ("obstacles:\n- cone: {}\n", r"obstacles\[0\]: expected one of 'sphere"),
        ("obstacles: 3\n", "'obstacles' must be a list"),
        ("obstacles: []\nclearance: -1\n", "moves.yaml:1: clearance: must be at least 0"),
        ("obstacles: []\nclearance: .nan\n", "clearance: expected a finite number"),
        ("bounds: {min: [0, 5], max: [1, 1]}\n",
         r"moves.yaml:1: bounds: min\[1\] = 5.0 is greater than max\[1\]"),
        ("bounds: [0, 1]\n", "bounds: expected a mapping"),
        ("closed: yes please\n", "closed: expected true or false"),
        ("constraints: []\nshape: 1\n", "unknown key 'shape'"),
    ],
)
def test_bad_values_name_file_line_and_entry(text, message):
    with pytest.raises(InputError, match=message):
        load(text)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("constraints:\n- {index: 1, position: [1, 1], tolerance: 0.1}\n"
         "- {index: 2, region: {min: [0, 0, 0], max: [1, 1, 1]}}\n",
         r"moves.yaml:3: constraints\[1\]: region min: has 3 coordinates, the trajectory has 2"),
        ("constraints:\n- {index: 1, direction: [1, 0, 0]}\n", "has 3 coordinates"),
        ("obstacles:\n- sphere: {center: [1, 1, 1], radius: 1}\n",
         r"obstacles\[0\]: center: has 3 coordinates"),
        ("bounds: {min: [0], max: [1]}\n", "bounds: min: has 1 coordinates"),
        ("constraints:\n- {index: 1, position: [5, 0]}\nobstacles:\n"
         "- sphere: {center: [5, 0.5], radius: 1}\n",
         r"moves.yaml:2: constraints\[0\]: the target of sample 1 is inside obstacles\[0\] "
         r"\(moves.yaml:4\)"),
        ("constraints:\n- {index: 1, position: [5, 0]}\nobstacles:\n"
         "- box: {min: [4.5, 0.05], max: [6, 1]}\nclearance: 0.1\n",
         r"constraints\[0\]: the target of sample 1 is inside obstacles\[0\] .* or within the "
         r"clearance 0.1"),
        ("constraints:\n- {index: 1, region: {min: [4, -1], max: [5, 1]}}\nobstacles:\n"
         "- sphere: {center: [4.5, 0], radius: 2}\n",
         r"constraints\[0\]: the region of sample 1 cannot be reached: it lies inside"),
        ("constraints:\n- {index: 1, region: {min: [4, -1], max: [5, 1]}}\nobstacles:\n"
         "- box: {min: [3, -2], max: [6, 2]}\n", "cannot be reached"),
        ("constraints:\n- {index: 1, position: [4, 0], tolerance: 0.5}\nobstacles:\n"
         "- sphere: {center: [4, 0.1], radius: 1}\n",
         r"constraints\[0\]: the tolerance ball of sample 1 lies inside"),
        ("constraints:\n- {index: 1, position: [60, 0]}\n"
         "bounds: {min: [-50, -50], max: [50, 50]}\n",
         r"constraints\[0\]: the target of sample 1 is outside the bounds \(moves.yaml:3\)"),
        ("constraints:\n- {index: 1, region: {min: [60, 0], max: [70, 1]}}\n"
         "bounds: {min: [-50, -50], max: [50, 50]}\n", "the region does not meet the bounds"),
        ("constraints:\n- {index: -1, direction: [1, 0]}\n", "direction at the last sample"),
    ],
)
def test_resolution_errors_name_the_entry(text, message):
    with pytest.raises(ConstraintError, match=message):
        resolve(load(text), traj())


@pytest.mark.parametrize(("align", "samples"), [("[0, -1]", [0, 9]), ("[-1]", [9]), ("[0]", [0]),
                                              (None, [0, 9])])
def test_an_align_list_chooses_among_targets_and_tolerance_balls(align, samples):
    """A tolerance ball's sample in the list was refused ('which has no constraint'), and a
    ball left out of the list was fitted all the same."""
    text = ("constraints:\n- {index: 0, position: [0, 0]}\n"
            "- {index: -1, position: [9, 1], tolerance: 0.5}\n"
            "- {index: 4, region: {min: [3, -2], max: [5, 0]}}\n")
    system = resolve(load(text + (f"align: {align}\n" if align else "")), traj())
    indices, targets, _ = system.align_targets()
    assert sorted(indices.tolist()) == samples
    assert len(system.balls) == 1  # the ball is kept as a constraint either way
    with pytest.raises(ConstraintError, match=r"^moves.yaml:5: align lists sample 4, which has "
                                              r"no target \(align chooses among the samples"):
        resolve(load(text + "align: [0, 4]\n"), traj())


def test_region_next_to_an_obstacle_is_reachable():
    text = ("constraints:\n- {index: 1, region: {min: [4, -1], max: [5, 1]}}\nobstacles:\n"
            "- sphere: {center: [4.5, 0], radius: 1.1}\n")
    assert len(resolve(load(text), traj()).regions) == 1


def test_a_stage_refuses_a_kind_it_does_not_support():
    s = resolve(load("constraints:\n- {index: 1, position: [1, 1]}\nobstacles:\n"
                     "- sphere: {center: [4, 4], radius: 1}\n"), traj())
    with pytest.raises(ConstraintError, match=r"moves.yaml:4: obstacles\[0\]: stage 'shear' does "
                                              r"not support obstacle constraints"):
        run_pipeline(build_pipeline(stages=["shear"]), traj(), s)


@pytest.mark.parametrize(("text", "message"), [
    ("- {index: 0, position: [0, 0], direction: [-1, 0]}\n- {index: 1, position: [1, 0]}\n",
     r"^moves.yaml:2: constraints\[0\]: the exact targets of samples 0 and 1 leave sample 0 at "
     r"3.14 rad from its direction, and both are held"),
    ("- {index: -1, position: [9, 0], direction: [1, 0]}\n- {index: 0, position: [0, 0]}\n"
     "closed: true\n", r"^moves.yaml:2: constraints\[0\]: the exact targets of samples 9 and 0 "
                      r"leave sample 9 at 3.14 rad"),
])
def test_a_direction_between_two_exact_targets_they_miss_names_the_entry(text, message):
    """The solver's 'a row on held samples only is violated' named only the file."""
    s = resolve(load("constraints:\n" + text), traj())
    with pytest.raises(ConstraintError, match=message):
        run_pipeline(build_pipeline(stages=["laplace"]), traj(), s)
    # met by the targets (or soft): solved
    ok = text.replace("[-1, 0]}", "[1, 0]}").replace("direction: [1, 0]}\n- {index: 0",
                                                       "direction: [-1, 0]}\n- {index: 0")
    run_pipeline(build_pipeline(stages=["laplace"]), traj(), resolve(load("constraints:\n" + ok),
                                                                     traj()))


def test_edit_command_refuses_unsupported_kinds_in_one_error_line(tmp_path):
    from click.testing import CliRunner
    from laptraj_cli.main import cli

    (tmp_path / "in.csv").write_text("x,y\n" + "".join(f"{i},0\n" for i in range(10)))
    (tmp_path / "c.yaml").write_text("constraints:\n- {index: -1, position: [9, 1]}\n"
                                     "obstacles:\n- sphere: {center: [4, 4], radius: 1}\n")
    result = CliRunner().invoke(cli, ["edit", str(tmp_path / "in.csv"), "-c",
                                      str(tmp_path / "c.yaml"), "--stages", "align,shear",
                                      "-o", str(tmp_path / "out.csv")])
    assert result.exit_code == 1
    assert result.stdout == ""
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: ")
    assert "c.yaml:4: obstacles[0]: stage 'shear' does not support obstacle" in lines[0]
    assert not (tmp_path / "out.csv").exists()


@pytest.mark.parametrize("given, unit", [
    ("[1e308, 1e308]", [0.5 ** 0.5, 0.5 ** 0.5]),  # the squares overflow
    ("[1e-300, 0]", [1.0, 0.0]),  # the squares underflow
    ("[5e-324, -5e-324]", [0.5 ** 0.5, -(0.5 ** 0.5)]),
])
def test_directions_of_extreme_magnitude_are_directions(given, unit):
    s = resolve(load(f"constraints:\n- {{index: 1, direction: {given}}}\n"), traj())
    (direction,) = s.directions
    np.testing.assert_allclose(direction.unit, unit, rtol=1e-15)
