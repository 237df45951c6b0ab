"""``laptraj edit`` on pose trajectories: bad input gives one clear error."""

from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner
from laptraj_cli.main import cli

from laptraj import orientation as ori

HEADER = "x,y,z,qx,qy,qz,qw"
ROWS = ["0,0,0,0,0,0,1", "1,0,0,0,0,0.6,0.8", "2,1,0,0,0,0.8,0.6"]
MOVES = "constraints:\n  - index: -1\n    position: [2, 2, 0]\n    orientation: keep\n"


def run(tmp_path, rows, header=HEADER, moves=MOVES, *extra):
    (tmp_path / "pose.csv").write_text("\n".join([header, *rows]) + "\n")
    (tmp_path / "moves.yaml").write_text(moves)
    args = ["edit", str(tmp_path / "pose.csv"), "-c", str(tmp_path / "moves.yaml"),
            "--stages", "align,laplace", *extra]
    return CliRunner().invoke(cli, args, catch_exceptions=False)


@pytest.mark.parametrize("rows, header, message", [
    (["0,0,0,0,0,0,1", "1,0,0,0,0,0.6,0.81", ROWS[2]], HEADER,
     r"pose.csv:3: quaternion has norm 1.00801786, expected 1 within 1e-06"),
    (["0,0,0,0,0,1", "1,0,0,0,0,1", "2,1,0,0,0,1"], "x,y,z,qx,qy,qw",
     r"pose.csv: has orientation column\(s\) qx, qy, qw but not qz"),
    (["0,0,0,0,0,0,1", "1,0,0,0,0,nan,0.8", ROWS[2]], HEADER,
     r"pose.csv:3: column 'qz': not a finite number: 'nan'"),
])
def test_bad_pose_input_one_error(tmp_path, rows, header, message):
    result = run(tmp_path, rows, header)
    assert result.exit_code == 1
    assert result.stdout == ""
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: ")
    assert __import__("re").search(message, lines[0]), lines[0]


def test_normalize_flag_and_output(tmp_path):
    rows = ["0,0,0,0,0,0,2", "1,0,0,0,0,0.6,0.8", "2,1,0,0,0,-0.8,-0.6"]
    result = run(tmp_path, rows, HEADER, MOVES, "--normalize")
    assert result.exit_code == 0, result.stderr
    lines = result.stdout.splitlines()
    assert lines[0] == HEADER
    table = np.array([[float(v) for v in line.split(",")] for line in lines[1:]])
    q = table[:, 3:]
    assert np.max(np.abs(np.linalg.norm(q, axis=1) - 1)) < 1e-12
    assert np.all(np.einsum("ij,ij->i", q[1:], q[:-1]) >= 0)
    # orientation: keep holds the recorded (normalised, sign-fixed) orientation exactly
    np.testing.assert_array_equal(q[-1], [0, 0, 0.8, 0.6])
    assert ori.angle_between(q[0], ori.IDENTITY) == 0
