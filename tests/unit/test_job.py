"""Tests of laptraj.job: one file read, resolved, run and rendered."""

from __future__ import annotations

import io
from pathlib import Path

import pytest
from click.testing import CliRunner
from laptraj_cli.main import cli

from laptraj import job
from laptraj.constraints import resolve
from laptraj.errors import ConstraintError

SAMPLES = Path(__file__).resolve().parents[2] / "samples"


def test_constraints_format_is_csv_only_for_csv_names():
    assert job.constraints_format("a.constraints.CSV") == "csv"
    assert job.constraints_format("a.constraints.yaml") == "yaml"
    assert job.constraints_format("moves.yml") == "yaml"


def test_a_retime_method_override_adds_the_retime_stage():
    plain = job.build(stages="align,laplace")
    assert [stage.name for stage, _ in plain.steps] == ["align", "laplace"]
    timed = job.build(stages="align,laplace", overrides={"retime": {"method": "quintic"}})
    assert [stage.name for stage, _ in timed.steps] == ["align", "laplace", "retime"]


def test_one_file_through_the_library_is_what_edit_writes(tmp_path):
    loaded = job.read_trajectory_file(str(SAMPLES / "jshape.csv"), "jshape.csv")
    name = "jshape.constraints.yaml"
    with open(SAMPLES / name, encoding="utf-8") as stream:
        resolved = resolve(job.read_constraints_file(stream, name), loaded.trajectory)
    state = job.run(job.build(), loaded.trajectory, resolved, trajectory_name="jshape.csv",
                    constraints_name=name)
    written = CliRunner().invoke(cli, ["edit", str(SAMPLES / "jshape.csv"), "-c",
                                       str(SAMPLES / name)])
    assert written.exit_code == 0, written.stderr
    assert job.render(state, loaded).decode("utf-8") == written.stdout


def test_missing_constraints_name_the_file_that_should_hold_them():
    loaded = job.read_trajectory_file(str(SAMPLES / "jshape.csv"), "jshape.csv")
    empty = resolve(job.read_constraints_file(io.StringIO("constraints: []\n"), "c.yaml"),
                    loaded.trajectory)
    with pytest.raises(ConstraintError, match=r"^jshape.csv: no constraints given; stage "
                                              r"'align' needs some \(-c FILE\)$"):
        job.run(job.build(), loaded.trajectory, empty, trajectory_name="jshape.csv")
    with pytest.raises(ConstraintError, match=r"^c.yaml: no constraints; stage 'align' needs"):
        job.run(job.build(), loaded.trajectory, empty, trajectory_name="jshape.csv",
                constraints_name="c.yaml")
