"""Errors raised inside a stage name the file they are about (and the constraint)."""

from __future__ import annotations

import pytest
from click.testing import CliRunner
from laptraj_cli.main import cli

from tests.cli.test_edit_errors import check_failure, csv_text, populate, snapshot

HUGE = csv_text([[i * 1e200, (i % 3) * 1e200] for i in range(20)], ["x", "y"])
# Targets within the range a constraints file may give; the recording beyond it.
HUGE_MOVES = ("constraints:\n  - index: 0\n    position: [1.0e+100, 1.0e+100]\n"
              "  - index: -1\n    position: [9.0e+99, 0.0]\n")
TINY_WEIGHT = ("constraints:\n  - index: 0\n    position: [1.0, 1.0]\n"
               "  - index: 5\n    position: [3.0, 1.0]\n    weight: 1.0e-120\n"
               "  - index: -1\n    position: [9.0, 2.0]\n")


def invoke(args, folder, monkeypatch):
    monkeypatch.chdir(folder)
    result = CliRunner().invoke(cli, args, catch_exceptions=False)

    class Outcome:
        code, stdout, stderr = result.exit_code, result.stdout, result.stderr

    return Outcome


@pytest.mark.parametrize("files, args, needles", [
    ({"huge.csv": HUGE, "m.yaml": HUGE_MOVES}, ["edit", "huge.csv", "-c", "m.yaml"],
     ["huge.csv: ", "overflowed"]),
    ({"w.yaml": TINY_WEIGHT}, ["edit", "traj.csv", "-c", "w.yaml", "--soft",
                               "--stages", "align,laplace"],
     ["w.yaml: ", "sample 5", "1e-120", "omega"]),
    ({}, ["plot", "traj.csv", "traj.csv", "--profile", "-o", "fig.png"],
     ["traj.csv, traj.csv: ", "--profile", "timed"]),
], ids=["alignment-overflow", "soft-weight", "plot-profile"])
def test_errors_from_inside_a_run_name_their_file(files, args, needles, tmp_path, monkeypatch):
    populate(tmp_path, files)
    before = snapshot(tmp_path)
    check_failure(invoke([*args, "-o", "out.csv"] if args[0] == "edit" else args, tmp_path,
                         monkeypatch), 1, needles)
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize("args, needles", [
    (["--method", "quintic", "--duration", "1", "--dt", "10"], ["traj.csv: ", "`--dt`"]),
    (["--method", "toppra", "--vmax", "1,2,3", "--amax", "1"], ["traj.csv: ", "`--vmax`"]),
])
def test_retime_errors_name_the_trajectory(args, needles, tmp_path, monkeypatch):
    populate(tmp_path, {})
    before = snapshot(tmp_path)
    check_failure(invoke(["retime", "traj.csv", *args, "-o", "out.csv"], tmp_path, monkeypatch),
                  1, needles)
    assert snapshot(tmp_path) == before
