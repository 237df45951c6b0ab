"""``laptraj batch`` on pose trajectories: the pose options of ``laptraj edit``.

Each file of the batch goes through the same one-file path as ``edit``
(``laptraj.job``), so the outputs are compared byte for byte with ``edit``
run with the same options.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from laptraj import orientation as ori
from tests.cli.helpers import invoke_in

MOVES = """\
constraints:
  - index: 0
    orientation: keep
  - index: -1
    position: [2.5, 1.0, 0.5]
    rotate: {axis: [0, 0, 1], angle: 0.8}
"""


def pose_rows(n: int, seed: int, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """A wobbly 3-D path and its turning tool frame (quaternions scaled by ``scale``)."""
    rng = np.random.default_rng(seed)
    s = np.linspace(0.0, 2.0, n)
    points = np.column_stack((s, np.sin(s), 0.1 * s**2)) + 1e-3 * rng.standard_normal((n, 3))
    q = ori.exp(np.column_stack((0.2 * np.sin(3 * s), 0.1 * s, s)))
    return points, scale * ori.make_continuous(q)


def write_pose(path, points, q, names=("qx", "qy", "qz", "qw"), scalar_first=False) -> None:
    if scalar_first:
        q = np.roll(q, 1, axis=1)
    header = ",".join(("x", "y", "z", *names))
    rows = [",".join(repr(float(v)) for v in row) for row in np.column_stack((points, q))]
    path.write_text("\n".join([header, *rows]) + "\n")


def edit_bytes(folder, name: str, *options: str) -> bytes:
    result = invoke_in(folder, ["edit", f"in/{name}", "-c", "moves.yaml", "--stages",
                                "align,laplace", *options])
    assert result.exit_code == 0, result.stderr
    return result.stdout_bytes


def batch(folder, *options: str):
    return invoke_in(folder, ["batch", "in", "-o", "out", "-c", "moves.yaml", "--stages",
                              "align,laplace", "--workers", "1", "-q", "--summary",
                              "summary.json", *options])


@pytest.fixture
def folder(tmp_path):
    (tmp_path / "in").mkdir()
    (tmp_path / "moves.yaml").write_text(MOVES)
    return tmp_path


def test_scalar_first_columns_and_normalize_as_edit_does(folder):
    options = ("--orientation", "quat_w,quat_x,quat_y,quat_z")
    names = ("quat_w", "quat_x", "quat_y", "quat_z")
    points, q = pose_rows(40, 1)
    write_pose(folder / "in" / "a.csv", points, q, names, scalar_first=True)
    points, q = pose_rows(30, 2, scale=1.01)  # not unit: needs --normalize
    write_pose(folder / "in" / "b.csv", points, q, names, scalar_first=True)

    result = batch(folder, *options)
    assert result.exit_code == 3, result.stderr
    records = {r["path"]: r for r in json.loads((folder / "summary.json").read_text())["files"]}
    assert records["a.csv"]["status"] == "done"
    assert records["b.csv"]["status"] == "failed"
    assert "b.csv:2: quaternion has norm 1.01" in records["b.csv"]["reason"]
    assert "use --normalize" in records["b.csv"]["reason"]
    assert (folder / "out" / "a.csv").read_bytes() == edit_bytes(folder, "a.csv", *options)
    assert not (folder / "out" / "b.csv").exists()

    result = batch(folder, *options, "--normalize")
    assert result.exit_code == 0, result.stderr
    for name in ("a.csv", "b.csv"):
        written = (folder / "out" / name).read_bytes()
        assert written == edit_bytes(folder, name, *options, "--normalize")
        table = np.loadtxt(folder / "out" / name, delimiter=",", skiprows=1)
        wxyz = table[:, 3:]
        assert np.max(np.abs(np.linalg.norm(wxyz, axis=1) - 1)) < 1e-12
        # the goal turned by 0.8 rad about z from its recorded orientation
        points, q = pose_rows(40 if name == "a.csv" else 30, 1 if name == "a.csv" else 2)
        goal = ori.multiply(ori.exp([0, 0, 0.8]), ori.normalize(q[-1], always=True))
        assert ori.angle_between(np.roll(wxyz[-1], -1), goal) < 1e-12


def test_default_columns_and_orientation_none(folder):
    points, q = pose_rows(25, 3)
    write_pose(folder / "in" / "p.csv", points, q)
    assert batch(folder).exit_code == 0
    assert (folder / "out" / "p.csv").read_bytes() == edit_bytes(folder, "p.csv")
    # 'none': the quaternion columns are coordinates, and a rotate constraint has no
    # orientation to act on (the file fails with edit's message, the record naming the file)
    result = batch(folder, "--orientation", "none", "--overwrite")
    assert result.exit_code == 1
    edited = invoke_in(folder, ["edit", "in/p.csv", "-c", "moves.yaml", "--stages",
                                "align,laplace", "--orientation", "none"])
    assert edited.exit_code == 1
    reason = json.loads((folder / "summary.json").read_text())["files"][0]["reason"]
    assert f"Error: in/p.csv: {edited.stderr.strip().removeprefix('Error: ')}" == \
        f"Error: {reason}"
    assert "an orientation constraint needs orientation columns" in reason


@pytest.mark.parametrize("value", ["qx,qy,qz", "qx,qx,qy,qz"])
def test_bad_orientation_option_fails_once_before_any_work(folder, value):
    points, q = pose_rows(10, 4)
    for name in ("a.csv", "b.csv"):
        write_pose(folder / "in" / name, points, q)
    result = batch(folder, "--orientation", value)
    assert result.exit_code == 1
    lines = result.stderr.strip().splitlines()
    assert lines == [f"Error: orientation columns: expected four different column names, "
                     f"got {value!r}"]
    assert not (folder / "out").exists() and not (folder / "summary.json").exists()
