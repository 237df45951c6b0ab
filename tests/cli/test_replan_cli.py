"""``laptraj replan`` sessions and ``hold`` / ``--hold-until`` in ``laptraj edit``."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from click.testing import CliRunner
from laptraj_cli.main import cli

import laptraj
from laptraj.editor import Editor


def _write_inputs(tmp_path, n=40, hold=None):
    s = np.linspace(0, 1, n)
    p = np.column_stack([10 * s, 3 * np.sin(3 * s)])
    t = np.linspace(0, 0.1 * (n - 1), n)
    rows = zip(t.tolist(), p.tolist(), strict=True)
    lines = ["t,x,y"] + [f"{a!r},{b!r},{c!r}" for a, (b, c) in rows]
    (tmp_path / "ref.csv").write_text("\n".join(lines) + "\n")
    spec = "constraints:\n  - index: 0\n    position: [0.0, 0.0]\n" \
           "  - index: -1\n    position: [11.0, 1.0]\n"
    if hold is not None:
        spec += f"hold: {hold}\n"
    (tmp_path / "spec.yaml").write_text(spec)
    return p, t


def _run(tmp_path, stdin, *args):
    result = CliRunner().invoke(cli, ["replan", str(tmp_path / "ref.csv"), "-c",
                                      str(tmp_path / "spec.yaml"), *args], input=stdin)
    return result


def test_session_with_good_and_malformed_updates(tmp_path):
    p, t = _write_inputs(tmp_path)
    stdin = "\n".join([
        '{"targets": {"-1": [11.5, 1.0]}}',
        'not json',
        '{"targets": {"7": [1, 2]}}',
        '{"targets": {"-1": [1, NaN]}}',
        '',
        '{"targets": {"end": [12.0, 0.5]}, "hold_until": 15}',
        '{"targets": {"-1": [12.5, 0.5]}}',
        '{"hold_until": null}',
        '{"colour": 1}',
    ]) + "\n"
    result = _run(tmp_path, stdin, "--stages", "align,laplace")
    assert result.exit_code == 0
    records = [json.loads(line) for line in result.stdout.splitlines()]
    assert [r["line"] for r in records] == [1, 6, 7, 8]
    assert [r["hold_until"] for r in records] == [None, 15, 15, None]
    errors = result.stderr.splitlines()
    assert errors == [
        "Error: <stdin>:2: not JSON: Expecting value at column 1",
        "Error: <stdin>:3: targets: sample '7' has no constraint to move "
        "(constrained samples: 0, 39)",
        "Error: <stdin>:4: NaN is not a JSON number",
        "Error: <stdin>:9: unknown key 'colour' (expected targets, hold_until, "
        "hold_until_time)",
    ]
    plans = [np.array(r["points"]) for r in records]
    assert records[0]["columns"] == ["x", "y"] and records[0]["t"] == t.tolist()
    # Plan 1 equals a fresh edit; later plans keep the executed prefix of plan 1 bit for bit.
    expected = laptraj.edit(p, [0, -1], [[0, 0], [11.5, 1.0]], stages=("align", "laplace"))
    np.testing.assert_allclose(plans[0], expected.points, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(plans[1][:18], plans[0][:18])
    np.testing.assert_array_equal(plans[2][:18], plans[0][:18])
    np.testing.assert_array_equal(plans[2][-1], [12.5, 0.5])
    # The hold lifted: a fresh edit for the latest targets again.
    lifted = laptraj.edit(p, [0, -1], [[0, 0], [12.5, 0.5]], stages=("align", "laplace"))
    np.testing.assert_allclose(plans[3], lifted.points, rtol=0, atol=1e-12)


def test_plans_to_files(tmp_path):
    _write_inputs(tmp_path)
    out = tmp_path / "plans"
    out.mkdir()
    result = _run(tmp_path, '{"targets": {"-1": [11.5, 1.0]}}\n', "-o", str(out),
                  "--stages", "align,laplace")
    assert result.exit_code == 0, result.stderr
    record = json.loads(result.stdout)
    assert record == {"line": 1, "file": str(out / "plan-000001.csv")}
    text = (out / "plan-000001.csv").read_text().splitlines()
    assert text[0] == "t,x,y" and len(text) == 41


def test_replan_refuses_what_it_cannot_take(tmp_path):
    _write_inputs(tmp_path)
    (tmp_path / "spec.yaml").write_text(
        "constraints:\n  - index: -1\n    position: [11, 1]\n    tolerance: 0.1\n")
    result = _run(tmp_path, "")
    assert result.exit_code == 1
    assert "replan takes position constraints and a hold, not ball constraints" in result.stderr
    _write_inputs(tmp_path)
    result = _run(tmp_path, "", "--stages", "align,shear")
    assert result.exit_code == 2  # a bad --stages value: a usage error naming the option
    assert result.stderr.splitlines()[-1] == (
        "Error: Invalid value for '--stages': replan runs the stages align, laplace, arap; "
        "got 'shear'")


@pytest.mark.parametrize(("args", "code", "message"), [
    # the constraints file was named, with a hint about retime for any stage
    (["--stages", "align,smooth"], 2, "Error: Invalid value for '--stages': replan runs the "
                                      "stages align, laplace, arap; got 'smooth'"),
    (["--stages", "align"], 2, "Error: Invalid value for '--stages': replan needs the laplace "
                               "stage"),
    (["--config", "p.yaml"], 1, "Error: p.yaml: replan runs the stages align, laplace, arap; "
                                "got 'retime' (retime a plan with laptraj retime)"),
])
def test_replan_names_where_a_stage_it_cannot_run_comes_from(tmp_path, args, code, message):
    _write_inputs(tmp_path)
    (tmp_path / "p.yaml").write_text("stages: [align, laplace, retime]\n")
    here = os.getcwd()
    os.chdir(tmp_path)
    try:
        result = _run(tmp_path, "", *args)
    finally:
        os.chdir(here)
    assert (result.exit_code, result.stdout) == (code, "")
    assert result.stderr.splitlines()[-1] == message


def test_replan_refuses_stdin_as_the_trajectory(tmp_path):
    """stdin carries the updates: the first update was read as the CSV's header."""
    _write_inputs(tmp_path)
    result = CliRunner().invoke(cli, ["replan", "-", "-c", str(tmp_path / "spec.yaml")],
                                input='{"targets": {"0": [0, 0]}}\n')
    assert result.exit_code == 2
    assert result.stderr.splitlines()[-1] == ("Error: Invalid value for TRAJECTORY: stdin "
                                              "carries the updates; give the trajectory as a file")


def test_replan_through_a_pipe(tmp_path):
    """A controller process drives the session through a real pipe."""
    _write_inputs(tmp_path)
    proc = subprocess.Popen(
        [sys.executable, "-m", "laptraj_cli.main", "replan", str(tmp_path / "ref.csv"),
         "-c", str(tmp_path / "spec.yaml"), "--stages", "align,laplace"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "MPLBACKEND": "Agg"})
    goals = []
    for step in range(3):
        goal = [11.0 + 0.1 * step, 1.0]
        proc.stdin.write(json.dumps({"targets": {"-1": goal}}) + "\n")
        proc.stdin.flush()
        reply = json.loads(proc.stdout.readline())  # answered before the next update
        goals.append(reply["points"][-1])
    proc.stdin.close()
    assert proc.wait(timeout=60) == 0
    assert goals == [[11.0, 1.0], [11.1, 1.0], [11.2, 1.0]]


# ------------------------------------------------------------- edit --hold-until


def _edit(tmp_path, *args):
    return CliRunner().invoke(cli, ["edit", str(tmp_path / "ref.csv"), *args])


def _only_goal(tmp_path, extra=""):
    (tmp_path / "goal.yaml").write_text(
        "constraints:\n  - index: -1\n    position: [11.0, 1.5]\n" + extra)
    return str(tmp_path / "goal.yaml")


@pytest.mark.parametrize("flag, file_hold, k", [
    (["--hold-until", "12"], "", 12),
    (["--hold-until", "1.25"], "", 12),
    ([], "hold: {until: 12}\n", 12),
    ([], "hold: {until_time: 1.25}\n", 12),
    ([], "hold: {until: -28}\n", 12),
])
def test_edit_hold_keeps_prefix(tmp_path, flag, file_hold, k):
    p, t = _write_inputs(tmp_path)
    goal = _only_goal(tmp_path, file_hold)
    result = _edit(tmp_path, "-c", goal, *flag)
    assert result.exit_code == 0, result.stderr
    rows = np.array([[float(v) for v in line.split(",")]
                     for line in result.stdout.splitlines()[1:]])
    original = np.column_stack([t, p])
    np.testing.assert_array_equal(rows[: k + 3], original[: k + 3])
    assert np.abs(rows[k + 3:] - original[k + 3:]).max() > 0.01
    editor = Editor(p, [-1], hold_until=k)
    np.testing.assert_allclose(rows[:, 1:], editor.solve([[11.0, 1.5]]), rtol=0, atol=1e-9)


@pytest.mark.parametrize("args, extra, code, message", [
    (["--hold-until", "x"], "", 2, "expected a sample index (420) or a time (4.2)"),
    (["--hold-until", "40"], "", 1, "until 40 is out of range for 40 samples"),
    (["--hold-until", "-0.5"], "", 1, "until_time -0.5 is before the first sample"),
    (["--hold-until", "37"], "", 1, "moves sample 39, which the hold keeps as recorded"),
    (["--hold-until", "5", "--soft"], "", 1, "needs hard constraints"),
    (["--hold-until", "5"], "hold: {until: 3}\n", 1, "not both"),
    ([], "hold: {until: 1, until_time: 2}\n", 1, "expected {until: INDEX} or {until_time: T}"),
    ([], "hold: 5\n", 1, "expected {until: INDEX} or {until_time: T}"),
    ([], "hold: {until: 2.5}\n", 1, "expected a whole sample number"),
    (["--hold-until", "5", "--retime", "quintic", "--vmax", "1"], "", 1,
     "limits need the toppra method"),
    (["--hold-until", "5", "--retime", "toppra", "--vmax", "1e-9", "--amax", "1"], "", 1,
     "velocity at the last executed sample"),
    (["--hold-until", "9" * 5000], "", 2, "expected a sample index (420) or a time"),
    ([], "hold: {until_time: 1e9}\n", 1, "is after the last sample's time"),
])
def test_edit_hold_errors(tmp_path, args, extra, code, message):
    _write_inputs(tmp_path)
    goal = _only_goal(tmp_path, extra)
    out = tmp_path / "out.csv"
    result = _edit(tmp_path, "-c", goal, "-o", str(out), *args)
    assert result.exit_code == code
    assert message in result.stderr
    assert len(result.stderr.strip().splitlines()[-1:]) == 1
    assert not out.exists()


def test_edit_hold_with_retime_keeps_the_executed_times(tmp_path):
    p, t = _write_inputs(tmp_path)
    goal = _only_goal(tmp_path)
    result = _edit(tmp_path, "-c", goal, "--hold-until", "12", "--retime", "quintic",
                   "--at-knots")
    assert result.exit_code == 0, result.stderr
    lines = result.stdout.splitlines()
    assert lines[0] == "t,x,y,v_x,v_y,a_x,a_y"
    rows = np.array([[float(v) for v in line.split(",")] for line in lines[1:]])
    np.testing.assert_array_equal(rows[:13, 0], t[:13])
    np.testing.assert_array_equal(rows[:13, 1:3], p[:13])


def test_plot_draws_the_executed_part(tmp_path):
    _write_inputs(tmp_path)
    goal = _only_goal(tmp_path, "hold: {until: 12}\n")
    edited = tmp_path / "edited.csv"
    assert _edit(tmp_path, "-c", goal, "-o", str(edited)).exit_code == 0
    for extra in ([], ["--hold-until", "20"]):
        png = tmp_path / f"plot{len(extra)}.png"
        result = CliRunner().invoke(cli, ["plot", str(tmp_path / "ref.csv"), str(edited),
                                          "-c", goal, "-o", str(png), *extra])
        assert result.exit_code == 0, result.stderr
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    result = CliRunner().invoke(cli, ["plot", str(tmp_path / "ref.csv"), str(edited), "-c",
                                      goal, "-o", str(tmp_path / "x.png"), "--hold-until", "99"])
    assert result.exit_code == 1 and "until 99 is out of range for 40 samples" in result.stderr


@pytest.mark.parametrize("line, message", [
    ('{"hold_until": %s}' % ("1" * 5000), "a number has too many digits"),
    ('{"targets": {"-1": [%s, 1]}}' % ("1" * 400), "expected a list of 2 finite numbers"),
    ('{"targets": {"-1": [1e200, -1e200]}}', "targets['-1'][0]: 1e+200 is out of range"),
    ('{"targets": {" 5": [1, 1]}}', "is not a sample index"),
    ('{"targets": {"0_0": [1, 1]}}', "is not a sample index"),
    ('{"hold_until": "%s"}' % ("a" * 100000), "expected a sample index or null"),
    ('{"hold_until": true}', "expected a sample index or null, got true"),
    ('{"hold_until_time": null}', "expected a finite number, got null"),
    ('{"targets": {"0": [5, 5]}, "hold_until": 20}', "sample 0 is held"),
    ('{"hold_until_time": 1e9}', "after the last sample's time"),
    ('{"targets": {"-1": [11, 1], "-1": [12, 1]}}', "key '-1' is given twice"),
    ('{"targets": {"-1": [11, 1], "39": [12, 1]}}', "'-1' and '39' both name sample 39"),
    ('{"targets": {"end": [11, 1], "-1": [12, 1]}}', "'end' and '-1' both name sample 39"),
])
def test_session_survives_hostile_updates(tmp_path, line, message):
    _write_inputs(tmp_path)
    result = _run(tmp_path, line + "\n" + '{"targets": {"-1": [11.5, 1.0]}}\n')
    assert result.exit_code == 0
    errors = result.stderr.splitlines()
    assert len(errors) == 1 and errors[0].startswith("Error: <stdin>:1: ")
    assert message in errors[0] and len(errors[0]) <= 700
    assert [json.loads(x)["line"] for x in result.stdout.splitlines()] == [2]


@pytest.mark.parametrize("key", ["hold_until", "hold_until_time"])
def test_a_huge_hold_value_is_quoted_short(tmp_path, key):
    _write_inputs(tmp_path)
    result = _run(tmp_path, json.dumps({key: [1] * 100000}) + "\n")
    assert result.exit_code == 0
    (error,) = result.stderr.splitlines()
    assert error.startswith(f"Error: <stdin>:1: {key}: expected") and "..." in error
    assert len(error) < 160


@pytest.mark.parametrize("entry, what", [
    ("  - index: 5\n    region: {min: [0, 0], max: [1, 1]}\n", "a region on sample 5"),
    ("  - index: 13\n    position: [1, 1]\n    tolerance: 0.1\n", "a tolerance on sample 13"),
    ("  - index: 3\n    direction: [1, 0]\n", "a direction on sample 3"),
])
def test_convex_constraints_on_held_samples_name_the_hold(tmp_path, entry, what):
    _write_inputs(tmp_path)
    goal = tmp_path / "goal.yaml"
    goal.write_text("constraints:\n  - index: -1\n    position: [11.0, 1.5]\n" + entry
                    + "hold: {until: 11}\n")
    result = _edit(tmp_path, "-c", str(goal), "--stages", "align,laplace")
    assert result.exit_code == 1
    assert what in result.stderr and "which the hold keeps as recorded" in result.stderr


def test_an_undelivered_plan_does_not_become_current():
    from laptraj.replan import Session

    s = np.linspace(0, 1, 40)
    p = np.column_stack([10 * s, 3 * np.sin(3 * s)])
    session = Session(p, [0, -1], [[0, 0], [11, 1]], stages=("laplace",))
    first = session.update({"targets": {"-1": [11.5, 1.0]}})
    session.update({"targets": {"-1": [20.0, 5.0]}}, commit=False)  # never delivered
    held = session.update({"hold_until": 20})
    np.testing.assert_array_equal(held[:23], first[:23])  # the delivered plan's prefix
    np.testing.assert_array_equal(held[-1], [11.5, 1.0])  # and its targets


def test_plan_lines_are_json_dumps_bytes():
    # The numpy-formatted plan line is byte for byte what json.dumps writes, for
    # numbers whose layouts differ between formatters (whole numbers, -0.0,
    # exponents at repr's switch points, subnormals, the largest float).
    from laptraj.replan import plan_line

    values = np.array([0.0, -0.0, 1.0, -2.0, 1e-5, 1e-4, 0.0001234, 1e15, 1e16, 1.2345e17,
                       1e-7, 5e-324, 1.7976931348623157e308, 0.1, 1 / 3, -1e22, 1e21, 2.5e-10])
    rng = np.random.default_rng(3)
    for d in (1, 2, 3):
        for n in (1, 2, 40):
            plan = rng.choice(values, size=(n, d)) * rng.choice([1.0, 1.0, 0.7071], size=(n, d))
            times = np.sort(rng.random(n))
            for t, hold in ((None, None), (times, 7)):
                record = {"line": 12, "hold_until": hold, "columns": list("xyz"[:d])}
                if t is not None:
                    record["t"] = t.tolist()
                record["points"] = plan.tolist()
                expected = json.dumps(record, allow_nan=False, separators=(",", ":"))
                line = plan_line(12, plan, "xyz"[:d], hold, t)
                assert line == expected
                assert json.loads(line)["points"] == plan.tolist()  # exact round trip
    with pytest.raises(ValueError, match="not JSON compliant"):
        plan_line(1, np.array([[0.0, np.nan]]), "xy", None)


def test_plain_plan_lines_are_json_dumps_bytes():
    # Plans of ordinary numbers and plans with a number whose layout differs from
    # repr's in a float column (a whole number, an exponent below 1e-4, -0.0) give
    # json.dumps's bytes, rows and the flat time list alike.
    from laptraj.io.text import _differs, json_table
    from laptraj.replan import plan_line

    rng = np.random.default_rng(11)
    for d in (1, 2, 3):
        for n in (1, 2, 3, 57):
            plan = rng.normal(scale=30.0, size=(n, d)) + 0.5
            assert not _differs(plan.ravel()).any()  # no layout differs from repr's
            times = np.cumsum(rng.random(n) + 0.01)
            assert json_table(plan, True) == json.dumps(plan.tolist(),
                                                              separators=(",", ":"))
            record = {"line": 3, "hold_until": None, "columns": list("xyz"[:d]),
                      "t": times.tolist(), "points": plan.tolist()}
            expected = json.dumps(record, allow_nan=False, separators=(",", ":"))
            assert plan_line(3, plan, "xyz"[:d], None, times) == expected
    # 1e16: scientific in both layouts, the others laid out otherwise in a float column
    for odd, cells in ((2.0, True), (1e-5, True), (1e16, False), (-0.0, True)):
        plan = np.array([[1.5, odd], [0.25, -3.75]])
        assert bool(_differs(plan.ravel()).any()) is cells
        assert json_table(plan, True) == json.dumps(plan.tolist(), separators=(",", ":"))
        assert plan_line(1, plan, "xy", None) == json.dumps(
            {"line": 1, "hold_until": None, "columns": ["x", "y"], "points": plan.tolist()},
            separators=(",", ":"))


def test_plan_bytes_go_out_whole_through_a_stream_that_takes_part():
    # An unbuffered stdout (python -u) may take part of a write: the rest follows.
    from laptraj.io.atomic import write_whole

    class Part:
        def __init__(self):
            self.data, self.flushed = b"", False

        def write(self, view):
            taken = bytes(view[:1000])
            self.data += taken
            return len(taken)

        def flush(self):
            self.flushed = True

    stream = Part()
    payload = bytes(range(256)) * 40
    write_whole(stream, payload)
    assert stream.data == payload and stream.flushed

    class Full(Part):
        def write(self, view):
            return None

    with pytest.raises(BlockingIOError):
        write_whole(Full(), payload)
