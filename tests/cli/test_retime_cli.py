"""``--boundary`` of ``laptraj retime`` and ``laptraj edit --retime``, and in a pipeline file."""

from __future__ import annotations

import io

import numpy as np
import pytest

from laptraj.retime import retime
from tests.cli.test_edit_errors import MOVES, TIMED
from tests.cli.test_report_cli import run


def table(text: str) -> tuple[list[str], np.ndarray]:
    header, *_ = text.splitlines()
    return header.split(","), np.loadtxt(io.StringIO(text), delimiter=",", skiprows=1, ndmin=2)


@pytest.fixture
def inputs(tmp_path):
    (tmp_path / "timed.csv").write_text(TIMED)
    (tmp_path / "m.yaml").write_text(MOVES)
    return tmp_path


@pytest.mark.parametrize("boundary", ["rest", "recorded"])
def test_retime_boundary_matches_the_library(inputs, boundary):
    result = run(["retime", "timed.csv", "--boundary", boundary, "--vmax", "5", "--amax", "20",
                  "--precision", "17"], inputs)
    assert result.exit_code == 0, result.output
    header, values = table(result.stdout)
    _, source = table(TIMED)
    expected = retime(source[:, 1:], source[:, 0], vmax=5, amax=20, boundary=boundary)
    assert header == ["t", "x", "y", "v_x", "v_y", "a_x", "a_y"]
    np.testing.assert_allclose(values[:, 0], expected.t, rtol=1e-15)
    np.testing.assert_allclose(values[:, 3:5], expected.velocities, rtol=1e-14, atol=1e-14)
    moving = np.abs(values[[0, -1], 3:5]).max()
    assert (moving == 0.0) == (boundary == "rest")


def test_edit_boundary_flag_and_pipeline_file_agree(inputs):
    (inputs / "p.yaml").write_text("stages: [align, laplace, retime]\n"
                                   "retime: {boundary: recorded, duration: 3.0}\n")
    by_file = run(["edit", "timed.csv", "-c", "m.yaml", "--config", "p.yaml"], inputs)
    by_flag = run(["edit", "timed.csv", "-c", "m.yaml", "--stages", "align,laplace,retime",
                   "--boundary", "recorded", "--duration", "3"], inputs)
    at_rest = run(["edit", "timed.csv", "-c", "m.yaml", "--stages", "align,laplace,retime",
                   "--duration", "3"], inputs)
    for result in (by_file, by_flag, at_rest):
        assert result.exit_code == 0, result.output
    assert by_file.stdout == by_flag.stdout
    _, values = table(by_flag.stdout)
    _, rest = table(at_rest.stdout)
    assert np.abs(values[-1, 3:5]).max() > 0 and np.abs(rest[-1, 3:5]).max() == 0


def test_bad_boundary_in_pipeline_file_is_one_error_line(inputs):
    (inputs / "p.yaml").write_text("stages: [retime]\nretime: {boundary: moving, duration: 3}\n")
    result = run(["edit", "timed.csv", "--config", "p.yaml"], inputs)
    assert result.exit_code == 1
    assert result.stderr.startswith("Error: ") and len(result.stderr.splitlines()) == 1
    assert "p.yaml" in result.stderr and "boundary" in result.stderr
    assert result.stdout == ""


def test_retime_help_explains_boundary(inputs):
    result = run(["retime", "--help"], inputs)
    assert "--boundary [rest|recorded]" in result.output
    assert "recording's velocities" in result.output


# --- errors name the limits as the user set them ------------------------------------------

HELD_MOVE = "constraints:\n  - index: -1\n    offset: [0.1, 0.1]\n"


@pytest.fixture
def held_inputs(tmp_path):
    t = np.linspace(0.0, 2.0, 50)
    pairs = zip(t.tolist(), np.sin(t).tolist(), strict=True)
    rows = "\n".join(f"{a!r},{a!r},{b!r}" for a, b in pairs)
    (tmp_path / "timed.csv").write_text("t,x,y\n" + rows + "\n")
    (tmp_path / "m.yaml").write_text(HELD_MOVE)
    return tmp_path


@pytest.mark.parametrize("args, expected", [
    # The robot moves at 1 unit/s at sample 20: above the limit typed.
    (["edit", "timed.csv", "-c", "m.yaml", "--stages", "laplace,retime", "--hold-until", "20",
      "--retime", "toppra", "--vmax", "0.1", "--amax", "5"], ["above `--vmax` (0.1)"]),
    (["edit", "timed.csv", "-c", "m.yaml", "--stages", "laplace,retime", "--hold-until", "20",
      "--retime", "quintic", "--duration", "3"], ["leave out `--duration`"]),
    (["edit", "timed.csv", "-c", "m.yaml", "--stages", "laplace,retime", "--retime", "toppra",
      "--vmax", "2"], ["needs both `--vmax` and `--amax`"]),
    (["retime", "timed.csv", "--method", "toppra", "--boundary", "recorded", "--vmax", "0.1",
      "--amax", "1"], ["above `--vmax` (0.1)", "use `--boundary rest`"]),
    (["retime", "timed.csv", "--method", "toppra", "--vmax", "1,2,3", "--amax", "1"],
     ["`--vmax` needs 1 value or 2"]),
])
def test_retime_errors_name_the_option_typed(held_inputs, args, expected):
    result = run([*args, "-o", "out.csv"], held_inputs)
    assert result.exit_code == 1, result.output
    line = result.stderr.strip()
    assert line.startswith("Error: timed.csv: ") and "\n" not in line
    for text in expected:
        assert text in line
    for name in ("vmax", "amax", "duration", "boundary"):
        assert f"`{name}" not in line  # no library parameter name where an option was typed
    assert not (held_inputs / "out.csv").exists()


def test_retime_errors_keep_the_pipeline_file_key(held_inputs):
    (held_inputs / "p.yaml").write_text("stages: [laplace, retime]\n"
                                        "retime: {method: toppra, vmax: 0.1, amax: 5}\n")
    args = ["edit", "timed.csv", "-c", "m.yaml", "--config", "p.yaml", "--hold-until", "20",
            "-o", "out.csv"]
    from_file = run(args, held_inputs)
    assert from_file.exit_code == 1
    assert "above `vmax` (0.1)" in from_file.stderr  # the file's key, as written there
    overridden = run([*args, "--vmax", "0.2"], held_inputs)
    assert overridden.exit_code == 1
    assert "above `--vmax` (0.2)" in overridden.stderr  # the option overrides the file


def test_batch_failures_name_the_option_typed(held_inputs):
    (held_inputs / "in").mkdir()
    (held_inputs / "in" / "timed.csv").write_text((held_inputs / "timed.csv").read_text())
    result = run(["batch", "in", "-o", "out", "-c", "m.yaml", "--stages", "laplace,retime",
                  "--retime", "toppra", "--boundary", "recorded", "--vmax", "0.1", "--amax", "1"],
                 held_inputs)
    assert result.exit_code == 1
    failed = [x for x in result.stderr.splitlines() if x.startswith("failed: ")]
    assert len(failed) == 1
    assert "above `--vmax` (0.1)" in failed[0] and "use `--boundary rest`" in failed[0]
