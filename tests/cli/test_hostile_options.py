"""Bad option values are usage errors (exit 2) for every command, before any work.

One mechanism: each numeric option is checked by the stage parameter it sets
(:class:`laptraj.stages.Param`: finite, within its minimum and maximum), so
an option and the same key of a pipeline file accept exactly the same values.
Iteration counts have an upper bound so that bounded input takes bounded time.
"""

from __future__ import annotations

import pytest
from click.testing import CliRunner
from laptraj_cli.main import cli

from tests.cli.test_edit_errors import check_failure, populate, snapshot

EDIT = ["edit", "traj.csv", "-c", "moves.yaml"]
METRICS = ["metrics", "traj.csv", "traj.csv", "-c", "moves.yaml"]
PLOT = ["plot", "timed.csv", "timed.csv", "--profile", "-o", "fig.png"]
COMPARE = ["compare", "traj.csv", "-c", "moves.yaml", "-o", "report"]
RETIME = ["retime", "traj.csv", "-o", "timed-out.csv"]

BAD = [
    # an empty name (-o "$OUT" unset): stdout for edit, retime and metrics; compare failed
    # with "cannot access", a report named a folder
    (EDIT, "-o", "", "an empty name"), (RETIME, "-o", "", "an empty name"),
    (METRICS, "-o", "", "an empty name"), (COMPARE, "-o", "", "an empty name"),
    (PLOT, "-o", "", "an empty name"), (EDIT, "--report", "", "an empty name"),
    (EDIT, "-c", "", "an empty name"),
    (METRICS, "--mu", "nan", "finite"), (METRICS, "--mu", "inf", "finite"),
    (METRICS, "--mu", "-1", "at least 0"), (METRICS, "--mu", "1e300", "at most"),
    (COMPARE, "--mu", "nan", "finite"), (COMPARE, "--mu", "-inf", "finite"),
    (EDIT, "--omega", "1e300", "at most"), (EDIT, "--omega", "0", "greater than 0"),
    (EDIT, "--omega", "nan", "finite"), (EDIT, "--mu", "inf", "finite"),
    (EDIT, "--smooth-iterations", "1000000000", "at most 100000"),
    (EDIT, "--smooth-iterations", "-1", "at least 0"),
    (EDIT, "--arap-iterations", "1000000000", "at most 100000"),
    (EDIT, "--arap-iterations", "0", "at least 1"),
    (PLOT, "--vmax", "-1", "greater than 0"), (PLOT, "--vmax", "0", "greater than 0"),
    (PLOT, "--vmax", "nan", "finite"), (PLOT, "--vmax", "inf", "finite"),
    (PLOT, "--amax", "1,-2", "greater than 0"),
    (RETIME, "--dt", "nan", "finite"), (RETIME, "--duration", "-inf", "finite"),
    (RETIME, "--vmax", "0", "greater than 0"), (RETIME, "--duration", "1e300", "at most 1e+100"),
    (EDIT, "--duration", "1e300", "at most 1e+100"),
]


@pytest.mark.parametrize("args, option, value, needle", BAD,
                         ids=[f"{a[0]}{o}={v}" for a, o, v, _ in BAD])
def test_a_bad_option_value_is_a_usage_error_and_writes_nothing(args, option, value, needle,
                                                                 tmp_path, monkeypatch):
    populate(tmp_path, {})
    before = snapshot(tmp_path)
    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(cli, [*args, option, value], catch_exceptions=False)

    class Outcome:
        code, stdout, stderr = result.exit_code, result.stdout, result.stderr

    check_failure(Outcome, 2, [option, needle])
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize("text, needle", [
    ("smooth: {iterations: 1000000000}", "at most 100000"),
    ("arap: {max_iterations: 1000000000}", "at most 100000"),
    ("laplace: {omega: 1.0e+300}", "at most 1e+100"),
    ("arap: {mu: .inf}", "finite"),
])
def test_the_same_bounds_hold_in_a_pipeline_file(text, needle, tmp_path, monkeypatch):
    populate(tmp_path, {"p.yaml": f"stages: [align, laplace, smooth]\n{text}\n"})
    before = snapshot(tmp_path)
    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(cli, [*EDIT, "--config", "p.yaml", "-o", "out.csv"],
                                catch_exceptions=False)

    class Outcome:
        code, stdout, stderr = result.exit_code, result.stdout, result.stderr

    check_failure(Outcome, 1, ["p.yaml:2", needle])
    assert snapshot(tmp_path) == before


def test_the_largest_iteration_count_is_accepted(tmp_path, monkeypatch):
    populate(tmp_path, {})
    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(cli, [*EDIT, "--stages", "align,laplace,smooth",
                                      "--smooth-iterations", "100000", "-o", "new.csv"])
    assert result.exit_code == 0, result.stderr
