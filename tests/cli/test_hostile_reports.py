"""compare and plot: all or nothing, and labels drawn as plain text.

A report folder is replaced whole or not at all (a full disk while writing
the fifth file leaves the old report); a column or label with ``$`` is data,
drawn as it is written, never parsed as matplotlib mathtext.
"""

from __future__ import annotations

import dataclasses
import errno
import os

import numpy as np
import pytest
from click.testing import CliRunner
from laptraj_cli.main import cli

from tests.cli.test_edit_errors import MOVES, TRAJ, check_failure, populate, snapshot


class Outcome:
    def __init__(self, result):
        self.code, self.stdout, self.stderr = result.exit_code, result.stdout, result.stderr


def invoke(args, folder, monkeypatch):
    monkeypatch.chdir(folder)
    return Outcome(CliRunner().invoke(cli, args, catch_exceptions=False))


COMPARE = ["compare", "traj.csv", "-c", "moves.yaml", "-o", "report", "--methods",
           "laplace,smooth"]


def test_a_failure_while_writing_the_report_leaves_the_old_report(tmp_path, monkeypatch):
    populate(tmp_path, {})
    assert invoke(COMPARE, tmp_path, monkeypatch).code == 0
    before = snapshot(tmp_path)
    assert len([k for k in before if k.startswith("report/")]) == 5

    def full_disk(stream, *args, **kwargs):
        stream.write("# half a report")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr("laptraj_cli.compare.write_report", full_disk)
    monkeypatch.setattr("laptraj_cli.compare.run_methods", _shifted_run_methods())
    outcome = invoke(COMPARE, tmp_path, monkeypatch)
    check_failure(outcome, 1, ["report.md", "No space left on device"])
    assert snapshot(tmp_path) == before  # the method CSVs written first were not replaced


def _shifted_run_methods():
    """run_methods with results moved a little, so a replaced file would differ."""
    from laptraj_cli import compare

    real = compare.run_methods

    def shifted(*args, **kwargs):
        aligned, runs, mu = real(*args, **kwargs)
        moved = []
        for run in runs:
            points = np.array(run.points)
            points[1:-1] += 0.25
            moved.append(dataclasses.replace(run, points=points))
        return aligned, moved, mu

    return shifted


def test_a_failed_report_into_a_new_folder_leaves_no_folder(tmp_path, monkeypatch):
    populate(tmp_path, {})
    before = snapshot(tmp_path)

    def fail(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr("laptraj_cli.compare.write_metrics_csv", fail)
    check_failure(invoke(COMPARE, tmp_path, monkeypatch), 1, ["metrics.csv"])
    assert snapshot(tmp_path) == before


DOLLAR_TRAJ = TRAJ.replace("x,y\n", "$\\foo$,$y$\n", 1)
DOLLAR_MOVES = MOVES


@pytest.mark.parametrize("args", [
    ["plot", "d.csv", "d.csv", "-o", "fig.png"],
    ["plot", "traj.csv", "traj.csv", "--label", "$\\undefined$", "-o", "fig.png"],
    ["plot", "traj.csv", "traj.csv", "--title", "$\\frac{1}{$", "-o", "fig.svg"],
    ["compare", "d.csv", "-c", "moves.yaml", "-o", "report", "--methods", "laplace"],
], ids=["column", "label", "title", "compare-column"])
def test_dollar_signs_are_drawn_as_plain_text(args, tmp_path, monkeypatch):
    populate(tmp_path, {"d.csv": DOLLAR_TRAJ})
    outcome = invoke(args, tmp_path, monkeypatch)
    assert outcome.code == 0, outcome.stderr
    out = tmp_path / args[args.index("-o") + 1]
    image = out / "overlay.png" if out.is_dir() else out
    assert image.stat().st_size > 1000
    if image.suffix == ".svg":
        assert "$\\frac{1}{$" in image.read_text()  # the title text itself, not glyphs
    assert not [n for n in os.listdir(tmp_path) if n.endswith(".tmp")]
