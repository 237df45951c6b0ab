"""Hostile inputs to the newer commands and keys: each is read correctly or is one error.

- ``replan``: a target beyond +-1e100 is refused naming the update's line and the
  coordinate, as in a constraints file (it reached the alignment, whose overflow
  error named neither, or was solved into a plan of 1e97 coordinates);
- a file named ``.npy``/``.npz`` that is neither (a CSV, a Parquet file) was said
  to "hold Python objects"; it is "not a NumPy file";
- an obstacle box of no thickness with clearance 0 kept nothing out (the path
  crossed the wall and the edit succeeded); it is refused, naming the entry;
- an ``.npz`` holding a member that is not ``.npy`` (numpy gives its bytes) ended
  in an AttributeError traceback; it is one error naming the member;
- ``batch`` of a LeRobot dataset whose data file is a link to ``/dev/zero`` (or a
  pipe) read it until memory ran out; it is refused before anything is read;
- a damaged ``.npy`` header (numpy's tokenizer error), an archive member of an
  unsupported method, marked encrypted, or holding Python objects ended in a
  traceback; each is one error naming the file (and the member).
"""

from __future__ import annotations

import io
import json

import numpy as np
import pytest

from laptraj.constraints.read import read_constraints
from laptraj.errors import InputError
from laptraj.io.registry import ReadOptions, load
from tests.cli.helpers import invoke_in

N = 30
MOVES = "constraints:\n  - {index: 0, position: [0, 0]}\n  - {index: -1, position: [10, 0.2]}\n"
RANGE = ("is out of range: coordinates and distances within +-1e+100 are accepted (squared "
         "distances overflow beyond): rescale the units")


def _line(folder):
    s = np.linspace(0.0, 1.0, N)
    rows = [f"{a!r},{b!r}" for a, b in zip((10 * s).tolist(), np.sin(3 * s).tolist(),
                                            strict=True)]
    (folder / "line.csv").write_text("x,y\n" + "\n".join(rows) + "\n")
    (folder / "moves.yaml").write_text(MOVES)
    return folder


def test_replan_refuses_a_target_beyond_the_range_and_goes_on(tmp_path):
    folder = _line(tmp_path)
    updates = ('{"targets": {"-1": [1e200, 0.5]}}\n'
               '{"targets": {"-1": [1, -1' + "0" * 104 + ']}}\n'
               '{"targets": {"-1": [1e100, -1e100]}}\n')
    result = invoke_in(folder, ["replan", "line.csv", "-c", "moves.yaml", "--stages",
                                "align,laplace"], input=updates)
    assert result.exit_code == 0
    assert result.stderr.splitlines() == [
        f"Error: <stdin>:1: targets['-1'][0]: 1e+200 {RANGE}",
        f"Error: <stdin>:2: targets['-1'][1]: -1e+104 {RANGE}"]
    (plan,) = [json.loads(line) for line in result.stdout.splitlines()]
    assert plan["line"] == 3
    assert plan["points"][-1] == [1e100, -1e100]


def _parquet_bytes() -> bytes:
    pa = pytest.importorskip("pyarrow")
    pq = pytest.importorskip("pyarrow.parquet")
    buffer = io.BytesIO()
    pq.write_table(pa.table({"x": [0.0, 1.0], "y": [0.0, 1.0]}), buffer)
    return buffer.getvalue()


@pytest.mark.parametrize("name", ["demo.npy", "demo.npz"])
@pytest.mark.parametrize("content", ["csv", "parquet", "pickle"])
def test_a_file_that_is_not_numpy_is_said_to_be_so(name, content):
    import pickle

    data = {"csv": lambda: b"x,y\n0,0\n1,1\n", "parquet": _parquet_bytes,
            "pickle": lambda: pickle.dumps([[0.0, 1.0]])}[content]()
    with pytest.raises(InputError) as info:
        load(io.BytesIO(data), name, None, ReadOptions())
    assert str(info.value) == (f"{name}: not a NumPy file (neither an .npy array nor an .npz "
                               "archive: it starts with neither's signature)")


def test_a_pickled_object_array_is_still_named_as_such():
    buffer = io.BytesIO()
    np.save(buffer, np.array([[1, "a"]], dtype=object), allow_pickle=True)
    with pytest.raises(InputError, match=r"^a\.npy: holds Python objects"):
        load(io.BytesIO(buffer.getvalue()), "a.npy", None, ReadOptions())


FLAT = "obstacles:\n  - box: {min: [3, -1], max: [3, 1]}\n"


def test_an_obstacle_box_of_no_thickness_is_refused_without_a_clearance():
    with pytest.raises(InputError) as info:
        read_constraints(io.StringIO(MOVES + FLAT), "m.yaml")
    assert str(info.value) == (
        "m.yaml:5: obstacles[0]: box: min[0] = max[0] = 3.0: a box of no thickness keeps "
        "nothing out (a path may cross it); give it a thickness, or a clearance")


@pytest.mark.parametrize("extra", ["clearance: 0.1\n", ""])
def test_a_thin_wall_is_kept_out(tmp_path, extra):
    """With a clearance, a wall of no thickness keeps the path away; so does any thickness."""
    folder = _line(tmp_path)
    wall = FLAT if extra else FLAT.replace("max: [3, 1]", "max: [3.01, 1]")
    (folder / "wall.yaml").write_text(MOVES + extra + wall)
    result = invoke_in(folder, ["edit", "line.csv", "-c", "wall.yaml", "--stages",
                                "align,laplace", "-o", "out.csv"])
    assert result.exit_code == 0, result.stderr
    points = np.loadtxt(tmp_path / "out.csv", delimiter=",", skiprows=1)
    crossing = [i for i in range(N - 1) if (points[i, 0] - 3) * (points[i + 1, 0] - 3) < 0]
    (i,) = crossing
    a, b = points[i], points[i + 1]
    y = a[1] + (b[1] - a[1]) * (3 - a[0]) / (b[0] - a[0])
    # the path passes the wall's end (by the clearance, if one is given), not through it
    assert abs(y) >= 1 + (0.1 if extra else 0) - 1e-9


@pytest.mark.parametrize("layout", ["columns", "points"])
def test_an_archive_member_that_is_not_an_array_is_one_error(layout):
    import zipfile

    def npy(array):
        buffer = io.BytesIO()
        np.save(buffer, array)
        return buffer.getvalue()

    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        if layout == "points":
            archive.writestr("points.npy", npy(np.zeros((3, 2))))
            archive.writestr("columns", b"x,y")
        else:
            archive.writestr("notes.txt", b"recorded on Tuesday")
            archive.writestr("y.npy", npy(np.zeros(3)))
    member = "columns" if layout == "points" else "notes.txt"
    with pytest.raises(InputError) as info:
        load(io.BytesIO(buffer.getvalue()), "demo.npz", None, ReadOptions())
    assert str(info.value) == (f"demo.npz: {member!r}: not a NumPy array (the archive's "
                               "member is not an .npy file)")


@pytest.mark.parametrize("kind", ["link", "fifo"])
def test_a_dataset_data_file_that_is_not_a_regular_file_is_refused(tmp_path, kind):
    import os

    pytest.importorskip("pyarrow")
    from tests.cli.test_lerobot_dataset import DATA, SHARED, make_dataset

    make_dataset(tmp_path / "ds")
    data = tmp_path / "ds" / DATA[1]
    data.unlink()
    if kind == "link":
        os.symlink("/dev/zero", data)
        reason = "is a symbolic link to /dev/zero, outside the input folder; refusing to read it"
    else:
        os.mkfifo(data)
        reason = "not a regular file (a device, a pipe or a folder); refusing to read it"
    (tmp_path / "moves.yaml").write_text(SHARED)
    before = sorted(os.listdir(tmp_path))  # (a snapshot would read the pipe)
    result = invoke_in(tmp_path, ["batch", "ds", "-o", "out", "-c", "moves.yaml", "--stages",
                                  "align,laplace", "--columns", "observation.state",
                                  "--workers", "1"])
    assert (result.exit_code, result.stdout) == (1, "")
    assert result.stderr == f"Error: ds/{DATA[1]}: {reason}\n"
    assert sorted(os.listdir(tmp_path)) == before  # no output, no temporary folder


def _npz(**arrays) -> bytes:
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return buffer.getvalue()


def _central(data: bytes, offset: int, value: bytes) -> bytes:
    """``data`` with the field at ``offset`` of its (one) central directory entry set."""
    at = data.index(b"PK\x01\x02") + offset
    return data[:at] + value + data[at + len(value):]


def _damaged(kind: str, values: int = 4) -> tuple[str, bytes]:
    xs = np.linspace(0.0, 1.0, values)
    if kind == "header":  # the header's dictionary cut open (numpy's tokenizer fails)
        buffer = io.BytesIO()
        np.save(buffer, np.c_[xs, xs])
        return "demo.npy", buffer.getvalue().replace(b"'shape': (", b"'shape':  ", 1)
    plain = _npz(x=xs)
    if kind == "crc":  # a stored member's last value changed under its checksum
        return "demo.npz", plain[:plain.index(b"PK\x01\x02") - 1] + b"\x7f" + \
            plain[plain.index(b"PK\x01\x02"):]
    if kind == "method":  # compression method 99
        return "demo.npz", _central(plain, 10, b"\x63\x00")
    assert kind == "encrypted"  # general-purpose flag bit 0
    return "demo.npz", _central(plain, 8, b"\x01\x00")


DAMAGE = {
    "header": "demo.npy: not a readable NumPy file: its header is not a Python dictionary "
              "literal",
    "crc": "demo.npz: 'x': not a readable NumPy array (Bad CRC-32 for file 'x.npy')",
    "method": "demo.npz: 'x': not a readable NumPy array (That compression method is not "
              "supported)",
    "encrypted": "demo.npz: 'x': not a readable NumPy array (it is marked encrypted: laptraj "
                 "reads archives without a password)",
}


@pytest.mark.parametrize("values", [4, 2000], ids=["small", "large"])
@pytest.mark.parametrize("kind", ["header", "crc", "method", "encrypted"])
def test_a_damaged_numpy_file_is_one_error(kind, values):
    """A tokenizer error in the header, BadZipFile, NotImplementedError and RuntimeError of a
    member were tracebacks. A member's damage names it, whether it shows in the header
    (a small member is read whole with it) or only in the data after it (a large one)."""
    name, data = _damaged(kind, values)
    with pytest.raises(InputError) as info:
        load(io.BytesIO(data), name, None, ReadOptions())
    assert str(info.value) == DAMAGE[kind]


def test_an_object_member_of_an_archive_is_named():
    """A ValueError traceback (numpy's allow_pickle) when the member was read."""
    data = _npz(x=np.array([1, "a"], dtype=object), y=np.zeros(2))
    with pytest.raises(InputError) as info:
        load(io.BytesIO(data), "demo.npz", None, ReadOptions())
    assert str(info.value) == ("demo.npz: 'x': holds Python objects (pickled arrays are not "
                               "read); expected numbers")
