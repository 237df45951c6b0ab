"""The format registry, binary streams, the CSV fast paths, NumPy files."""

from __future__ import annotations

import io

import numpy as np
import pytest

from laptraj import InputError, Trajectory
from laptraj.io import FORMATS, load_trajectory, read_trajectory, registry, write_trajectory
from laptraj.io.csvfile import parse
from laptraj.io.csvfile import write as write_csv
from laptraj.io.registry import Output
from laptraj.io.text import write_rows


def to_bytes(trajectory, fmt):
    out = io.BytesIO()
    write_trajectory(out, trajectory, fmt)
    return out.getvalue()


def test_every_format_has_a_module_with_a_reader_and_a_writer():
    assert {"csv", "yaml", "npy", "npz"} <= set(FORMATS)
    for fmt in registry.FORMATS.values():
        module = fmt.load_module()
        assert callable(getattr(module, fmt.functions[0]))
        assert callable(getattr(module, fmt.functions[1]))
        assert all(s.startswith(".") and s == s.lower() for s in fmt.suffixes)


def test_unknown_format_lists_the_registered_ones():
    with pytest.raises(InputError, match="unknown format 'xls'; expected one of csv, yaml"):
        registry.get("xls")


@pytest.mark.parametrize(("head", "path", "expected"), [
    (b"x,y\n0,1\n", None, "csv"),
    (b"columns: [x]\npoints: [[1], [2]]\n", None, "yaml"),
    (b"# a comment\ncolumns: [x]\n", "a.yml", "yaml"),
    (b"\x93NUMPY\x01\x00", None, "npy"),
    (b"PK\x03\x04", None, "npz"),
    (b"x,y\n", "data.CSV", "csv"),
    (b"anything", "a.npz", "npz"),
])
def test_detection_by_content_then_suffix(head, path, expected):
    assert registry.detect(path, head).name == expected


def test_reader_reports_the_format_it_detected():
    traj = Trajectory(("x", "y"), np.array([[0.0, 1.0], [2.0, 3.0]]))
    for fmt in ("csv", "yaml", "npy", "npz"):
        loaded = load_trajectory(io.BytesIO(to_bytes(traj, fmt)), "<stdin>")
        assert loaded.format == fmt
        np.testing.assert_array_equal(loaded.trajectory.points, traj.points)


# ------------------------------------------------------------------- CSV


@pytest.mark.parametrize("name", ["1e3", "inf", "nan", "a\nb", 'say "hi"', "x,y", " pad ",
                                  "#tag", "1_000", "-2"])
def test_what_laptraj_writes_it_reads(name):
    traj = Trajectory((name, "y"), np.array([[0.5, 1.0], [2.0, 3.0]]))
    text = to_bytes(traj, "csv")
    again = read_trajectory(io.BytesIO(text), "a.csv", "csv")
    assert again.columns == (name, "y")
    np.testing.assert_array_equal(again.points, traj.points)
    one = Trajectory((name,), np.array([[0.5], [2.0]]))
    assert read_trajectory(io.BytesIO(to_bytes(one, "csv")), "a.csv").columns == (name,)


def test_a_column_named_inf_is_a_name_beside_other_names():
    traj = read_trajectory(io.BytesIO(b"x,inf\n0,1\n2,3\n"), "a.csv")
    assert traj.columns == ("x", "inf")


def test_a_header_of_numbers_is_refused():
    with pytest.raises(InputError, match=r"a.csv:1: the first row must name the columns"):
        read_trajectory(io.BytesIO(b"1,inf\n0,1\n2,3\n"), "a.csv")


@pytest.mark.parametrize("cell", ["1_000", "\u0661", "0x10", "1e", "--1", '"1"'])
def test_cells_python_float_would_accept_or_misread_are_errors(cell):
    data = f"x,y\n0,1\n{cell},2\n".encode()
    for use_arrow in (False, True):
        with pytest.raises(InputError, match=r"a.csv:3: column 'x': not a number"):
            parse(data, "a.csv", use_arrow=use_arrow)


def test_unclosed_quote_in_header():
    with pytest.raises(InputError, match=r"a.csv:2: the header has a quote that is not closed"):
        read_trajectory(io.BytesIO(b'# c\n"x,y\n0,1\n'), "a.csv")


def edge_values(rng):
    """Values where float layouts differ: zeros, integers, tiny, 1e15..1e16, huge."""
    special = [0.0, -0.0, 1.0, -3.0, 100.0, 1e-4, 9.999999999999999e-05, 1e-5, 2e-5, 1e-7,
               1.5e-7, 5e-324, 2.2250738585072014e-308, 1e15, 1e15 + 0.5, 9007199254740993.0,
               9.999999999999998e15, 1e16, 1.2345e16, 1e21, 1e22, 1.7976931348623157e308,
               0.1, 1 / 3, 12345678.9, 123456789012345.67, 2.0**52, 2.0**53 + 2]
    scales = 10.0 ** rng.integers(-12, 20, size=4000)
    mixed = rng.normal(size=4000) * scales
    ints = rng.integers(-10**6, 10**6, size=1000).astype(float)
    return np.concatenate([special, [-v for v in special], mixed, ints, mixed / 7])


def test_both_number_paths_write_the_same_bytes_and_read_back_exactly():
    pytest.importorskip("pyarrow")
    values = edge_values(np.random.default_rng(4))
    table = values[: len(values) // 3 * 3].reshape(-1, 3)
    outputs = []
    for use_arrow in (False, True):
        buffer = io.BytesIO()
        write_rows(buffer, table, [False] * 3, None, use_arrow=use_arrow)
        outputs.append(buffer.getvalue())
    assert outputs[0] == outputs[1]
    expected = "".join(",".join(repr(v) for v in row) + "\n" for row in table.tolist())
    assert outputs[0].decode() == expected
    data = b"a,b,c\n" + outputs[0]
    for use_arrow in (False, True):
        np.testing.assert_array_equal(parse(data, "a.csv", use_arrow=use_arrow).points, table)


def test_csv_writer_paths_agree_on_a_whole_file():
    pytest.importorskip("pyarrow")
    rng = np.random.default_rng(5)
    table = np.column_stack([np.arange(300) * 0.01, rng.normal(size=(300, 2))])
    table[::7, 1] = 0.0
    out = Output.of_table(["t", "x", "1e3"], table, "t")
    files = []
    for use_arrow in (False, True):
        buffer = io.BytesIO()
        write_csv(buffer, out, use_arrow=use_arrow)
        files.append(buffer.getvalue())
    assert files[0] == files[1]
    assert files[0].startswith(b't,x,"1e3"\n0.0,')


@pytest.mark.parametrize("use_arrow", [False, True])
def test_fast_paths_fall_back_to_exact_line_errors(use_arrow):
    if use_arrow:
        pytest.importorskip("pyarrow")
    rows = "".join(f"{i},{i * 0.5}\n" for i in range(50))
    cases = {
        rows + "1,\n": r"a.csv:52: column 'y': not a number: ''",
        rows + "1,2,3\n": r"a.csv:52: expected 2 values, got 3",
        rows + "1,nan\n": r"a.csv:52: column 'y': not a finite number",
        rows + " ,1\n": r"a.csv:52: column 'x': not a number",
    }
    for body, message in cases.items():
        with pytest.raises(InputError, match=message):
            parse(("x,y\n" + body).encode(), "a.csv", use_arrow=use_arrow)


def test_blank_lines_comments_and_crlf_read_the_same_on_every_path():
    pytest.importorskip("pyarrow")
    data = b"x,y\r\n0,1\r\n\r\n2,3\r\n4,5\r\n"
    for use_arrow in (False, True):
        np.testing.assert_array_equal(parse(data, "a.csv", use_arrow=use_arrow).points,
                                      [[0, 1], [2, 3], [4, 5]])


def test_non_utf8_anywhere_names_the_line():
    with pytest.raises(InputError, match=r"a.csv:3: not UTF-8 text"):
        parse(b"x,y\n0,0\n1,1 # caf\xe9\n", "a.csv")


# ----------------------------------------------------------------- NumPy


def test_npy_round_trip_and_column_names():
    rng = np.random.default_rng(1)
    traj = Trajectory(("x0", "x1", "x2"), np.cumsum(rng.random(size=(20, 3)), axis=0))
    data = to_bytes(traj, "npy")
    np.testing.assert_array_equal(np.load(io.BytesIO(data)), traj.points)
    again = read_trajectory(io.BytesIO(data), "a.npy")
    assert again.columns == ("x0", "x1", "x2")
    np.testing.assert_array_equal(again.points, traj.points)
    named = load_trajectory(io.BytesIO(data), "a.npy",
                            options=registry.ReadOptions(columns=("t", "x", "y")))
    assert named.trajectory.columns == ("t", "x", "y")
    np.testing.assert_array_equal(named.trajectory.times, traj.points[:, 0])


def test_npy_float32_and_integers_are_read_exactly():
    for array in (np.arange(6, dtype=np.int32).reshape(3, 2),
                  np.array([[0.1, 0.2], [0.3, 0.4]], dtype=np.float32)):
        buffer = io.BytesIO()
        np.save(buffer, array)
        got = read_trajectory(io.BytesIO(buffer.getvalue()), "a.npy").points
        np.testing.assert_array_equal(got, array.astype(float))


@pytest.mark.parametrize("layout", ["columns", "points"])
def test_npz_round_trip_keeps_layout_and_names(layout):
    rng = np.random.default_rng(2)
    t = np.linspace(0, 1, 10)
    xy = rng.normal(size=(10, 2))
    buffer = io.BytesIO()
    if layout == "columns":
        np.savez(buffer, time=t, **{"joint 1": xy[:, 0], "j2": xy[:, 1]})
        names = ("time", "joint 1", "j2")
    else:
        np.savez(buffer, points=xy, columns=np.array(["a", "b"]), t=t)
        names = ("t", "a", "b")
    loaded = load_trajectory(io.BytesIO(buffer.getvalue()), "a.npz")
    assert loaded.trajectory.columns == names
    np.testing.assert_array_equal(loaded.trajectory.points, xy)
    out = io.BytesIO()
    registry.write(out, Output.of_trajectory(loaded.trajectory, loaded.context), "npz")
    archive = np.load(io.BytesIO(out.getvalue()))
    expected = set(names) if layout == "columns" else {"points", "columns", "t"}
    assert set(archive.files) == expected
    again = read_trajectory(io.BytesIO(out.getvalue()), "b.npz")
    assert again.columns == names
    np.testing.assert_array_equal(again.table(), loaded.trajectory.table())


def npy_bytes(array, **kwargs):
    buffer = io.BytesIO()
    np.save(buffer, array, **kwargs)
    return buffer.getvalue()


@pytest.mark.parametrize(("data", "message"), [
    (npy_bytes(np.array([[1, "a"]], dtype=object), allow_pickle=True), "pickled arrays"),
    (npy_bytes(np.zeros(5)), r"expected a 2-D array .* got shape \(5,\)"),
    (npy_bytes(np.zeros((2, 2, 2))), r"got shape \(2, 2, 2\)"),
    (npy_bytes(np.array([["a", "b"], ["c", "d"]])), "expected numbers, got dtype <U1"),
    (npy_bytes(np.ones((2, 2), dtype=complex)), "expected numbers, got dtype complex128"),
    (npy_bytes(np.array([[1.0, np.nan], [2, 3]])), r"non-finite value at index \(0, 1\)"),
    (npy_bytes(np.zeros((4, 2)))[:90], "not a readable NumPy file"),
    (npy_bytes(np.zeros((4, 2)))[:-8], "not a readable NumPy file"),
    (b"", "empty"),
])
def test_bad_npy_is_one_clear_error(data, message):
    with pytest.raises(InputError, match=message):
        read_trajectory(io.BytesIO(data), "a.npy", "npy")


def test_bad_npz_is_one_clear_error():
    buffer = io.BytesIO()
    np.savez(buffer, x=np.zeros(3), y=np.zeros(4))
    with pytest.raises(InputError, match=r"a.npz: 'y': has 4 values, 'x' has 3"):
        read_trajectory(io.BytesIO(buffer.getvalue()), "a.npz")
    with pytest.raises(InputError, match="not a readable NumPy file"):
        read_trajectory(io.BytesIO(buffer.getvalue()[:50]), "a.npz", "npz")


# ----------------------------------------------------------- ROS messages

ECHO = """header:
  stamp:
    sec: 12
    nanosec: 5
  frame_id: base_link
joint_names:
- shoulder
- elbow
points:
- positions:
  - 0.0
  - 0.5
  velocities:
  - 0.0
  - 0.0
  accelerations: []
  effort: []
  time_from_start:
    sec: 0
    nanosec: 0
- positions: [0.1, 0.6]
  velocities: [0.1, 0.1]
  time_from_start: {sec: 0, nanosec: 500000000}
- positions: [0.3, 0.65]
  time_from_start: {sec: 1, nanosec: 0}
- positions: [0.4, 0.7]
  time_from_start: {sec: 1, nanosec: 250000001}
---
"""


def robot_trajectory(text):
    indented = "".join("  " + line + "\n" for line in text.replace("---\n", "").splitlines())
    return ("joint_trajectory:\n" + indented
            + "multi_dof_joint_trajectory:\n  header: {stamp: {sec: 0, nanosec: 0}, frame_id: ''}"
              "\n  joint_names: [base]\n  points: []\n")


@pytest.mark.parametrize("kind", ["JointTrajectory", "RobotTrajectory"])
def test_ros_message_yaml_is_recognised_by_content_and_round_trips(kind):
    from laptraj.io.rosmsg import ROBOT_TRAJECTORY

    text = ECHO if kind == "JointTrajectory" else robot_trajectory(ECHO)
    loaded = load_trajectory(io.BytesIO(text.encode()), "traj.yaml")
    assert loaded.format == "rosmsg"
    traj = loaded.trajectory
    assert traj.columns == ("t", "shoulder", "elbow")
    np.testing.assert_array_equal(traj.times, [0.0, 0.5, 1.0, 1 + 250000001e-9])
    np.testing.assert_array_equal(traj.points, [[0.0, 0.5], [0.1, 0.6], [0.3, 0.65], [0.4, 0.7]])
    out = io.BytesIO()
    with pytest.warns(UserWarning, match="velocities and accelerations are not written"):
        registry.write(out, Output.of_trajectory(traj, loaded.context), "rosmsg")
    again = load_trajectory(io.BytesIO(out.getvalue()), "again.yaml")
    assert again.format == "rosmsg"
    assert (again.context.kind == ROBOT_TRAJECTORY) == (kind == "RobotTrajectory")
    assert again.context.stamp == (12, 5) and again.context.frame_id == "base_link"
    np.testing.assert_array_equal(again.trajectory.table(), traj.table())
    assert "nanosec: 250000001}" in out.getvalue().decode()
    if kind == "RobotTrajectory":
        assert again.context.multi_dof["joint_names"] == ["base"]


def test_ros_message_after_retime_carries_the_timing_derivatives():
    import yaml

    from laptraj import build_pipeline, resolve, run_pipeline
    from laptraj.constraints import empty

    loaded = load_trajectory(io.BytesIO(ECHO.encode()), "traj.yaml")
    pipeline = build_pipeline(stages=["retime"], overrides={"retime": {"method": "quintic",
                                                                      "dt": 0.25}})
    state = run_pipeline(pipeline, loaded.trajectory, resolve(empty(), loaded.trajectory))
    output = Output.of_timed(state.timed, loaded.trajectory.coordinate_columns, loaded.context)
    out = io.BytesIO()
    registry.write(out, output, "rosmsg")
    message = yaml.safe_load(out.getvalue())
    points = message["points"]
    assert len(points) == len(state.timed.t)
    for i in (0, 3, len(points) - 1):
        np.testing.assert_array_equal(points[i]["velocities"], state.timed.velocities[i])
        np.testing.assert_array_equal(points[i]["accelerations"], state.timed.accelerations[i])
        stamp = points[i]["time_from_start"]
        assert stamp["sec"] + stamp["nanosec"] * 1e-9 == pytest.approx(state.timed.t[i],
                                                                         abs=1e-9)


def test_untimed_message_and_a_message_from_csv():
    text = ("joint_names: [a, b]\npoints:\n- positions: [0, 1]\n  time_from_start: {sec: 0, "
            "nanosec: 0}\n- positions: [1, 2]\n  time_from_start: {sec: 0, nanosec: 0}\n")
    traj = read_trajectory(io.BytesIO(text.encode()), "m.yaml")
    assert traj.columns == ("a", "b") and traj.times is None
    out = io.BytesIO()
    registry.write(out, Output.of_trajectory(traj), "rosmsg")
    assert b"joint_names:\n- a\n- b\n" in out.getvalue()
    np.testing.assert_array_equal(read_trajectory(io.BytesIO(out.getvalue()), "m.yaml").points,
                                  traj.points)


@pytest.mark.parametrize(("text", "message"), [
    ("joint_names: [a, b]\npoints:\n- positions: [0, 1]\n- positions: [1]\n",
     r"m.yaml:4: points\[1\]: positions has 1 values, joint_names has 2"),
    ("joint_names: [a]\npoints:\n- positions: [0]\n  velocities: [1, 2]\n- positions: [1]\n",
     r"m.yaml:3: points\[0\]: velocities has 2 values, expected 0 or 1"),
    ("joint_names: [a]\npoints:\n- positions: [x]\n- positions: [1]\n",
     r"m.yaml:3: points\[0\].positions\[0\]: expected a number, got 'x'"),
    ("joint_names: [a]\npoints:\n- positions: [0]\n  time_from_start: {sec: 1.5}\n"
     "- positions: [1]\n", r"time_from_start.sec must be an integer"),
    ("joint_names: [a]\npoints:\n- positions: [0]\n  time_from_start: {sec: 1}\n"
     "- positions: [1]\n  time_from_start: {sec: 1}\n",
     r"m.yaml:5: points\[1\]: time_from_start must increase strictly, got 1.0 s after 1.0 s"),
    ("joint_names: []\npoints: []\n", "'joint_names' must be a non-empty list"),
    ("joint_trajectory: 3\n", "'joint_trajectory' must be a mapping"),
])
def test_bad_ros_messages_are_one_clear_error(text, message):
    with pytest.raises(InputError, match=message):
        read_trajectory(io.BytesIO(text.encode()), "m.yaml", "rosmsg")
