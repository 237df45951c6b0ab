"""Parquet trajectories: scalar and fixed-size list columns, carried-through columns."""

from __future__ import annotations

import io

import numpy as np
import pytest

from laptraj import InputError
from laptraj.io import load_trajectory, read_trajectory, registry
from laptraj.io.registry import Output, ReadOptions

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")


def parquet_bytes(table):
    buffer = io.BytesIO()
    pq.write_table(table, buffer)
    return buffer.getvalue()


def episode(n=20, seed=0):
    """A LeRobot-shaped episode: float32 state and action lists, integer indices, a task."""
    rng = np.random.default_rng(seed)
    state = np.cumsum(rng.normal(size=(n, 3)), axis=0).astype(np.float32)
    action = (state + 0.01).astype(np.float32)
    return pa.table({
        "observation.state": pa.FixedSizeListArray.from_arrays(pa.array(state.ravel()), 3),
        "action": pa.array(action.tolist(), type=pa.list_(pa.float32())),
        "timestamp": pa.array(np.arange(n, dtype=np.float32) / 10),
        "frame_index": pa.array(np.arange(n, dtype=np.int64)),
        "episode_index": pa.array(np.zeros(n, dtype=np.int64)),
        "task": pa.array(["pick"] * n),
    })


def test_lists_expand_and_the_others_are_carried_through():
    table = episode()
    data = parquet_bytes(table)
    loaded = load_trajectory(io.BytesIO(data), "ep.parquet",
                             options=ReadOptions(columns=("observation.state",)))
    assert loaded.format == "parquet"
    traj = loaded.trajectory
    assert traj.columns == ("t", "observation.state.0", "observation.state.1",
                            "observation.state.2")
    state = np.array(table.column("observation.state").to_pylist(), dtype=float)
    np.testing.assert_array_equal(traj.points, state)
    np.testing.assert_array_equal(traj.times, table.column("timestamp").to_numpy())
    moved = traj.with_points(traj.points + np.array([1.0, 2.0, 0.5]))
    out = io.BytesIO()
    registry.write(out, Output.of_trajectory(moved, loaded.context), "parquet")
    again = pq.read_table(io.BytesIO(out.getvalue()))
    assert again.schema == table.schema
    for name in ("action", "timestamp", "frame_index", "episode_index", "task"):
        assert again.column(name).equals(table.column(name)), name
    np.testing.assert_array_equal(np.array(again.column("observation.state").to_pylist()),
                                  (state + [1.0, 2.0, 0.5]).astype(np.float32))


def test_default_edits_every_float_column_and_float64_round_trips_exactly():
    rng = np.random.default_rng(1)
    xy = rng.normal(size=(30, 2))
    table = pa.table({"t": np.arange(30) * 0.1, "x": xy[:, 0], "y": xy[:, 1],
                      "id": np.arange(30)})
    loaded = load_trajectory(io.BytesIO(parquet_bytes(table)), "a.parquet")
    assert loaded.trajectory.columns == ("t", "x", "y")
    out = io.BytesIO()
    registry.write(out, Output.of_trajectory(loaded.trajectory, loaded.context), "parquet")
    assert pq.read_table(io.BytesIO(out.getvalue())).equals(table)


def test_one_element_of_a_list_column():
    table = episode()
    traj = load_trajectory(io.BytesIO(parquet_bytes(table)), "ep.parquet",
                           options=ReadOptions(columns=("action.1",))).trajectory
    assert traj.columns == ("t", "action.1")


@pytest.mark.parametrize(("columns", "message"), [
    (("task",), r"ep.parquet: column 'task' is not numeric \(string\)"),
    (("nope",), r"--columns: no column 'nope'"),
    (("action.7",), r"action.7: the lists of 'action' have 3 elements"),
    (("timestamp",), r"'timestamp' is the time column"),
])
def test_bad_columns_are_one_clear_error(columns, message):
    with pytest.raises(InputError, match=message):
        load_trajectory(io.BytesIO(parquet_bytes(episode())), "ep.parquet",
                        options=ReadOptions(columns=columns))


def test_bad_parquet_files():
    data = parquet_bytes(episode())
    with pytest.raises(InputError, match="ep.parquet: not a readable Parquet file"):
        read_trajectory(io.BytesIO(data[: len(data) // 2]), "ep.parquet", "parquet")
    ragged = pa.table({"t": [0.0, 1.0], "q": pa.array([[1.0, 2.0], [3.0]])})
    with pytest.raises(InputError, match="column 'q': its lists differ in length"):
        read_trajectory(io.BytesIO(parquet_bytes(ragged)), "r.parquet")
    nulls = pa.table({"t": [0.0, 1.0, 2.0], "x": pa.array([1.0, None, 2.0])})
    with pytest.raises(InputError, match=r"column 'x': row 1 is empty \(null\)"):
        read_trajectory(io.BytesIO(parquet_bytes(nulls)), "n.parquet")


def test_a_missing_extra_is_one_line_naming_the_install(monkeypatch):
    from laptraj.errors import MissingDependencyError

    monkeypatch.setitem(__import__("sys").modules, "pyarrow", None)
    with pytest.raises(MissingDependencyError,
                       match=r"the parquet format needs the optional package 'pyarrow': "
                             r"pip install 'laptraj\[arrow\]'"):
        read_trajectory(io.BytesIO(b"PAR1...."), "a.parquet")


def test_a_footer_that_contradicts_its_chunks_is_one_error(tmp_path):
    """Column 'x' marked required in the schema while its chunk is optional: pyarrow aborted
    the process (an uncaught C++ exception) when the values were counted from the chunks'
    metadata; the counted values come from the rows for columns without lists."""
    import subprocess
    import sys

    data = parquet_bytes(pa.table({"x": np.arange(4.0), "y": np.arange(4.0)}))
    at = data.rindex(b"%\x02\x18\x01x") + 1  # x's repetition type: OPTIONAL (1) -> REQUIRED
    (tmp_path / "bad.parquet").write_bytes(data[:at] + b"\x00" + data[at + 1:])
    (tmp_path / "m.yaml").write_text("constraints:\n  - {index: 0, position: [0, 0]}\n")
    proc = subprocess.run([sys.executable, "-m", "laptraj_cli.main", "edit", "bad.parquet", "-c",
                           "m.yaml"], cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert (proc.returncode, proc.stdout) == (1, "")
    assert proc.stderr.startswith("Error: bad.parquet: not a readable Parquet file: ")
    assert len(proc.stderr.splitlines()) == 1


def test_a_column_name_that_is_not_utf8_is_one_error():
    data = parquet_bytes(pa.table({"x": np.arange(4.0), "y": np.arange(4.0)}))
    at = data.index(b"\x18\x01x") + 2  # x's path in its column chunk's metadata
    with pytest.raises(InputError) as info:  # a UnicodeDecodeError traceback
        load_trajectory(io.BytesIO(data[:at] + b"\xff" + data[at + 1:]), "bad.parquet")
    assert str(info.value) == "bad.parquet: not a readable Parquet file: a column name is not UTF-8"
