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


def test_retime_pose_then_metrics(tmp_path):
    import json

    s = np.linspace(0, 2, 20)
    q = ori.exp(np.column_stack((0 * s, 0.2 * np.sin(s), s)))
    rows = [",".join(repr(float(v)) for v in (np.cos(a), np.sin(a), 0.1 * a, *qi))
            for a, qi in zip(s, q, strict=True)]
    (tmp_path / "pose.csv").write_text("\n".join([HEADER, *rows]) + "\n")
    runner = CliRunner()
    timed = tmp_path / "timed.csv"
    report = tmp_path / "report.json"
    result = runner.invoke(cli, ["retime", str(tmp_path / "pose.csv"), "--method", "toppra",
                                 "--vmax", "1", "--amax", "2", "--wmax", "0.5", "--at-knots",
                                 "-o", str(timed), "--report", str(report)])
    assert result.exit_code == 0, result.stderr
    header = timed.read_text().splitlines()[0].split(",")
    assert header[:8] == ["t", "x", "y", "z", "qx", "qy", "qz", "qw"]
    assert header[-6:] == ["wx", "wy", "wz", "alphax", "alphay", "alphaz"]
    figures = json.loads(report.read_text())["stages"][-1]["figures"]
    assert figures["peak_angular_velocity"] <= 0.5 * 1.01
    result = runner.invoke(cli, ["metrics", str(tmp_path / "pose.csv"), str(timed),
                                 "--format", "json"])
    assert result.exit_code == 0, result.stderr
    metrics = json.loads(result.stdout)
    assert metrics["derivatives_angular"] == "columns"
    assert metrics["peak_angular_velocity"] == pytest.approx(figures["peak_angular_velocity"],
                                                             rel=1e-12)
    assert metrics["orientation_shape_deviation_max"] < 1e-12


def test_angular_limits_need_orientation(tmp_path):
    (tmp_path / "p.csv").write_text("x,y\n0,0\n1,1\n2,0\n")
    result = CliRunner().invoke(cli, ["retime", str(tmp_path / "p.csv"), "--duration", "1",
                                      "--wmax", "1"])
    assert result.exit_code == 1
    assert result.stderr == f"Error: {tmp_path / 'p.csv'}: --wmax/--alphamax limit the " \
        "orientation, but the trajectory has no orientation columns\n"
