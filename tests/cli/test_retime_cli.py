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
