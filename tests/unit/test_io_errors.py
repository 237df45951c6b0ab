"""Library-level error cases of the readers, the YAML loader and atomic writing.

Complements ``tests/unit/test_io.py``: cases found by the bad-input campaign
of ``tests/cli/test_edit_errors.py``, pinned where they are decided.
"""

from __future__ import annotations

import io
import os

import numpy as np
import pytest

from laptraj import InputError, Trajectory, read_constraints, read_trajectory, resolve
from laptraj.io import write_atomic
from laptraj.io.yamlfile import load_yaml


def read(text, fmt="csv", source="demo.csv"):
    return read_trajectory(io.StringIO(text), source, fmt)


def test_time_order_message_shows_plain_numbers():
    with pytest.raises(InputError, match=r"demo\.csv") as info:
        read("t,x\n0,0\n2,1\n1.5,2\n")
    assert "np." not in str(info.value)
    assert "1.5" in str(info.value) and "2.0" in str(info.value)


def test_time_outside_range_message_shows_plain_numbers():
    trajectory = read("t,x,y\n0,0,0\n1,1,0\n2,2,1\n")
    cset = read_constraints(io.StringIO("constraints:\n  - {time: 9.0, position: [0, 0]}\n"),
                            "moves.yaml")
    with pytest.raises(InputError, match=r"moves\.yaml:2: constraints\[0\]") as info:
        resolve(cset, trajectory)
    assert "np." not in str(info.value)


@pytest.mark.parametrize("text, line", [
    ("a: 1\nb: 2\na: 3\n", 3),
    ("outer:\n  x: 1\n  x: 2\n", 3),
    ("- {index: 0, index: 1}\n", 1),
])
def test_duplicate_yaml_keys_are_refused(text, line):
    with pytest.raises(InputError, match=rf"^f\.yaml:{line}: .*duplicate"):
        load_yaml(text, "f.yaml")


def test_yaml_trajectory_with_both_t_and_time_is_refused():
    with pytest.raises(InputError, match=r"demo\.yaml.*\btime\b"):
        read("columns: [x]\nt: [0, 1]\ntime: [5, 6]\npoints: [[0], [1]]\n", "yaml", "demo.yaml")


@pytest.mark.parametrize("text", ["1.0e+3", "1.0E+3", "1.5e-3", "1000", "-.5", "7."])
def test_yaml_numbers_that_are_numbers(text):
    data = read(f"columns: [x]\npoints: [[0], [{text}]]\n", "yaml")
    assert np.isfinite(data.points).all()


def test_csv_constraint_columns_follow_the_trajectory_names():
    trajectory = Trajectory(("x", "y"), np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 1.0]]))
    cset = read_constraints(io.StringIO("index,y,x\n0,5.0,7.0\n"), "moves.csv", "csv")
    resolved = resolve(cset, trajectory)
    assert resolved.targets.tolist() == [[7.0, 5.0]]


def test_csv_constraint_columns_must_be_coordinates():
    trajectory = Trajectory(("x", "y"), np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 1.0]]))
    cset = read_constraints(io.StringIO("index,a,b\n0,5.0,7.0\n"), "moves.csv", "csv")
    with pytest.raises(InputError, match=r"moves\.csv.*'a'"):
        resolve(cset, trajectory)


def test_atomic_write_onto_a_folder_leaves_no_temporary_file(tmp_path):
    (tmp_path / "target").mkdir()
    with pytest.raises(OSError):
        write_atomic(tmp_path / "target", lambda s: s.write("data\n"))
    assert sorted(os.listdir(tmp_path)) == ["target"]
    assert os.listdir(tmp_path / "target") == []
