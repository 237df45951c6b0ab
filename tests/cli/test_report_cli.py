"""``--report`` and ``-v`` of ``laptraj edit`` and ``laptraj retime``."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from click.testing import CliRunner
from laptraj_cli.main import cli

from tests.cli.test_edit_errors import MOVES, TRAJ


def strict_loads(text):
    def refuse(name):
        raise ValueError(f"not strict JSON: {name}")
    return json.loads(text, parse_constant=refuse)


@pytest.fixture
def inputs(tmp_path):
    (tmp_path / "t.csv").write_text(TRAJ)
    (tmp_path / "m.yaml").write_text(MOVES + "  - index: 29\n    position: [9.0, 2.0]\n")
    return tmp_path


def run(args, folder):
    old = os.getcwd()
    os.chdir(folder)
    try:
        return CliRunner().invoke(cli, args)
    finally:
        os.chdir(old)


def test_report_file_holds_every_stage(inputs):
    result = run(["edit", "t.csv", "-c", "m.yaml", "-o", "out.csv", "--report", "r.json"], inputs)
    assert result.exit_code == 0, result.output
    assert result.stdout == "" and result.stderr == ""
    data = strict_loads((inputs / "r.json").read_text())
    assert data["input"] == "t.csv" and data["constraints"] == "m.yaml"
    assert data["output"] == "out.csv"
    assert [s["stage"] for s in data["stages"]] == ["align", "laplace", "arap"]
    for stage in data["stages"]:
        assert set(stage) == {"stage", "seconds", "figures", "warnings"}
        assert stage["seconds"] >= 0
    assert data["stages"][1]["figures"]["constraint_error"] == 0.0
    assert sorted(os.listdir(inputs)) == ["m.yaml", "out.csv", "r.json", "t.csv"]


def test_report_to_stderr_and_verbose_lines_leave_stdout_to_the_data(inputs):
    result = run(["edit", "t.csv", "-c", "m.yaml", "--report", "-", "-v"], inputs)
    assert result.exit_code == 0, result.output
    rows = result.stdout.splitlines()
    assert rows[0] == "x,y" and len(rows) == 31
    lines = result.stderr.splitlines()
    assert [line.split(":")[0] for line in lines[:3]] == ["align", "laplace", "arap"]
    assert "scale=" in lines[0] and "objective=" in lines[1]
    data = strict_loads("\n".join(lines[3:]))
    assert len(data["stages"]) == 3


def test_a_failed_edit_writes_no_report(inputs):
    (inputs / "bad.yaml").write_text("constraints:\n  - index: 99\n    position: [1.0, 1.0]\n")
    result = run(["edit", "t.csv", "-c", "bad.yaml", "-o", "out.csv", "--report", "r.json"],
                 inputs)
    assert result.exit_code == 1
    assert result.stderr.startswith("Error: ")
    assert sorted(os.listdir(inputs)) == ["bad.yaml", "m.yaml", "t.csv"]


@pytest.mark.parametrize(("report", "message"), [
    ("nowhere/r.json", "does not exist"),
    ("t.csv", "would overwrite the input"),
    (".", "is a folder"),
])
def test_a_bad_report_path_is_refused_before_anything_is_written(inputs, report, message):
    result = run(["edit", "t.csv", "-c", "m.yaml", "-o", "out.csv", "--report", report], inputs)
    assert result.exit_code == 1
    assert result.stderr.startswith("Error: ") and message in result.stderr
    assert sorted(os.listdir(inputs)) == ["m.yaml", "t.csv"]
    assert (inputs / "t.csv").read_text() == TRAJ


def test_a_repaired_retime_warns_with_the_same_text_in_the_report(inputs):
    result = run(["retime", "t.csv", "--duration", "0.5", "--vmax", "2", "-o", "timed.csv",
                  "--report", "r.json"], inputs)
    assert result.exit_code == 0, result.output
    warned = [line.removeprefix("Warning: ") for line in result.stderr.splitlines()]
    assert len(warned) == 1 and "stretched" in warned[0]
    stage = strict_loads((inputs / "r.json").read_text())["stages"][0]
    assert stage["stage"] == "retime"
    assert stage["warnings"] == warned and stage["figures"]["repairs"] == warned
    assert stage["figures"]["velocity_ratio"] <= 1.01
    table = np.loadtxt(inputs / "timed.csv", delimiter=",", skiprows=1)
    assert stage["figures"]["duration"] == pytest.approx(table[-1, 0] - table[0, 0])


def test_the_arap_iteration_limit_warns_with_the_same_text_in_the_report(inputs):
    result = run(["edit", "t.csv", "-c", "m.yaml", "-o", "out.csv", "--arap-iterations", "1",
                  "--report", "r.json", "-v"], inputs)
    assert result.exit_code == 0, result.output
    lines = result.stderr.splitlines()
    warned = [line.removeprefix("Warning: ") for line in lines if line.startswith("Warning: ")]
    assert warned == ["arap (relaxed) did not converge in 1 iterations; returning the best "
                      "iterate"]
    arap_line = next(line for line in lines if line.startswith("arap: "))
    assert "converged=false" in arap_line and "stop=iteration limit" in arap_line
    assert "1 warning(s)" in arap_line
    stage = strict_loads((inputs / "r.json").read_text())["stages"][2]
    assert stage["warnings"] == warned
    assert stage["figures"]["converged"] is False
