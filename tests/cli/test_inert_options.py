"""A stage option that has no effect in the chosen mode is a usage error naming what it needs."""

from __future__ import annotations

import os

import pytest

from laptraj.pipeline import build_pipeline, inert_overrides
from tests.cli.helpers import invoke_in
from tests.cli.test_edit_errors import MOVES, TRAJ


@pytest.fixture
def folder(tmp_path):
    (tmp_path / "demos").mkdir()
    (tmp_path / "demos" / "t.csv").write_text(TRAJ)
    (tmp_path / "m.yaml").write_text(MOVES)
    return tmp_path


def invoke(folder, *args):
    return invoke_in(folder, args)


@pytest.mark.parametrize(("flags", "message"), [
    (["--omega", "5"], "--omega has no effect without --soft"),
    (["--hard", "--omega", "5"], "--omega has no effect without --soft"),
    (["--arap", "svd", "--mu", "0.3"],
     "--mu has no effect without --arap relaxed or --arap relaxed-fast"),
    (["--retime", "toppra", "--vmax", "1", "--amax", "2", "--duration", "3"],
     "--duration has no effect without --retime quintic"),
    # the output is sampled at the samples' times: --dt was silently ignored
    (["--retime", "quintic", "--at-knots", "--dt", "0.5"], "--dt has no effect with --at-knots"),
])
@pytest.mark.parametrize("command", ["edit", "batch"])
def test_an_option_without_effect_is_a_usage_error(folder, flags, message, command):
    args = (["edit", "demos/t.csv", "-c", "m.yaml", "-o", "out.csv"] if command == "edit"
            else ["batch", "demos", "-c", "m.yaml", "-o", "out"])
    result = invoke(folder, *args, *flags)
    assert result.exit_code == 2, result.output
    assert result.stderr.splitlines()[-1] == f"Error: {message}"
    assert result.stdout == ""
    assert sorted(os.listdir(folder)) == ["demos", "m.yaml"]


@pytest.mark.parametrize("flags", [
    ["--soft", "--omega", "5"],
    ["--arap", "relaxed-fast", "--mu", "0.3"],
    ["--retime", "quintic", "--duration", "3"],
    ["--retime", "quintic", "--duration", "3", "--dt", "0.5"],
    ["--retime", "quintic", "--duration", "3", "--at-knots"],
])
def test_the_same_options_in_the_mode_they_belong_to_work(folder, flags):
    result = invoke(folder, "edit", "demos/t.csv", "-c", "m.yaml", "-o", "out.csv", *flags)
    assert result.exit_code == 0, result.output


def test_the_mode_may_come_from_the_pipeline_file(folder):
    (folder / "soft.yaml").write_text("stages: [align, laplace]\nlaplace: {hard: false}\n")
    result = invoke(folder, "edit", "demos/t.csv", "-c", "m.yaml", "--config", "soft.yaml",
                    "--omega", "5", "-o", "out.csv")
    assert result.exit_code == 0, result.output
    # A pipeline file's own omega with hard constraints is allowed: one file may serve
    # several pipelines, and only flags given on this command line are checked.
    (folder / "hard.yaml").write_text("stages: [align, laplace]\nlaplace: {omega: 5.0}\n")
    result = invoke(folder, "edit", "demos/t.csv", "-c", "m.yaml", "--config", "hard.yaml",
                    "-o", "out2.csv")
    assert result.exit_code == 0, result.output


def test_inert_overrides_names_the_parameter_and_what_it_needs():
    overrides = {"laplace": {"omega": 5.0}, "arap": {"mu": 0.2}}
    pipeline = build_pipeline(stages=["laplace", "arap"], overrides=overrides)
    found = [(s.name, p.name, n.name, v) for s, p, n, v in inert_overrides(pipeline, overrides)]
    assert found == [("laplace", "omega", "hard", (False,))]
    soft = {"laplace": {"hard": False, "omega": 5.0}}
    assert inert_overrides(build_pipeline(stages=["laplace"], overrides=soft), soft) == []


def test_retime_duration_with_toppra_is_a_usage_error_naming_method(folder):
    result = invoke(folder, "retime", "demos/t.csv", "--method", "toppra", "--vmax", "1",
                    "--amax", "2", "--duration", "3", "-o", "out.csv")
    assert result.exit_code == 2, result.output
    assert result.stderr.splitlines()[-1] == (
        "Error: --duration has no effect without --method quintic")
    assert result.stdout == ""
    assert sorted(os.listdir(folder)) == ["demos", "m.yaml"]
    result = invoke(folder, "retime", "demos/t.csv", "--method", "quintic", "--duration", "3",
                    "-o", "out.csv")
    assert result.exit_code == 0, result.output


def test_retime_dt_with_at_knots_is_a_usage_error(folder):
    result = invoke(folder, "retime", "demos/t.csv", "--at-knots", "--dt", "0.5", "-o", "out.csv")
    assert (result.exit_code, result.stdout) == (2, "")
    assert result.stderr.splitlines()[-1] == "Error: --dt has no effect with --at-knots"
    for flags in (["--at-knots"], ["--dt", "0.5"]):
        result = invoke(folder, "retime", "demos/t.csv", "--duration", "3", *flags, "-o", "out.csv")
        assert result.exit_code == 0, result.output
