"""Coordinates and distances beyond +-1e100 in a constraints file are refused on reading.

The solvers accept coordinates within :data:`laptraj._validate.MAX_COORDINATE`
(squared distances overflow beyond); a constraints file naming a point, box,
radius, tolerance or clearance beyond that is one error naming the file, the
line and the entry, before any stage runs. Directions and rotation axes are
directions, not coordinates: any finite magnitude stays accepted.
"""

from __future__ import annotations

import io

import pytest

from laptraj._validate import MAX_COORDINATE
from laptraj.constraints.read import read_constraints
from laptraj.errors import InputError

TAIL = ("is out of range: coordinates and distances within +-1e+100 are accepted "
        "(squared distances overflow beyond): rescale the units")
HEAD = "constraints:\n  - {index: 0, position: [0, 0]}\n"

CASES = [
    ("  - {index: -1, position: [1, -2e100]}\n", "m.yaml:3: constraints[1]: position[1]: -2e+100"),
    ("  - {index: -1, offset: [1e101, 0]}\n", "m.yaml:3: constraints[1]: offset[0]: 1e+101"),
    ("  - {index: 1, position: [1, 1], tolerance: 1e200}\n",
     "m.yaml:3: constraints[1]: tolerance: 1e+200"),
    ("  - {index: 1, region: {min: [0, 0], max: [1e300, 1]}}\n",
     "m.yaml:3: constraints[1]: region: max[0]: 1e+300"),
    ("bounds: {min: [-1e300, 0], max: [1, 1]}\n", "m.yaml:3: bounds: min[0]: -1e+300"),
    ("obstacles:\n  - sphere: {center: [1e308, 0], radius: 1}\n",
     "m.yaml:4: obstacles[0]: sphere: center[0]: 1e+308"),
    ("obstacles:\n  - sphere: {center: [0, 5], radius: 1e150}\n",
     "m.yaml:4: obstacles[0]: sphere: radius: 1e+150"),
    ("obstacles:\n  - box: {min: [0, 0], max: [1, 1e101]}\n",
     "m.yaml:4: obstacles[0]: box: max[1]: 1e+101"),
    ("clearance: 1e300\n", "m.yaml:1: clearance: 1e+300"),
]


@pytest.mark.parametrize(("extra", "where"), CASES)
def test_a_yaml_value_beyond_the_range_names_its_line_and_entry(extra, where):
    with pytest.raises(InputError) as info:
        read_constraints(io.StringIO(HEAD + extra), "m.yaml")
    assert str(info.value) == f"{where} {TAIL}"


def test_a_csv_coordinate_beyond_the_range_names_its_line_and_column():
    text = "index,x,y\n0,0,0\n-1,3,-1e200\n"
    with pytest.raises(InputError) as info:
        read_constraints(io.StringIO(text), "m.csv", fmt="csv")
    assert str(info.value) == f"m.csv:3: column 'y': -1e+200 {TAIL}"


def test_values_at_the_bound_are_read():
    far = MAX_COORDINATE
    text = (f"constraints:\n  - {{index: 0, position: [{far!r}, -{far!r}], tolerance: {far!r}}}\n"
            f"  - {{index: 1, region: {{min: [-{far!r}, 0], max: [{far!r}, 1]}}}}\n"
            "  - {index: 2, direction: [1e308, 1e-300]}\n"
            f"obstacles:\n  - sphere: {{center: [{far!r}, 0], radius: {far!r}}}\n"
            f"clearance: {far!r}\nbounds: {{min: [-{far!r}, -{far!r}], max: [{far!r}, {far!r}]}}\n")
    read = read_constraints(io.StringIO(text), "m.yaml")
    assert read.constraints[0].position == (far, -far)
    assert read.parts["obstacle"]["clearance"] == far
    csv = read_constraints(io.StringIO(f"index,x\n0,{far!r}\n"), "m.csv", fmt="csv")
    assert csv.constraints[0].position == (far,)
