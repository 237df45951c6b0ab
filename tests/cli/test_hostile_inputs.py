"""Hostile inputs found by a campaign over every command: each is one ``Error:`` line.

- ``replan``: an update line longer than the line cap is refused and skipped in
  bounded memory (it used to be read whole: an endless line ended in MemoryError);
- ``edit``: a region or obstacle near 1e300 is refused when the constraints are read,
  naming the line and entry (it used to end in an OverflowError traceback);
- ``metrics``: an obstacle near 1e308 is refused when the constraints are read (its
  clearance was printed as ``inf``, or a ValueError traceback in JSON), and so is a
  target near 1e200 (the alignment overflowed);
- ``batch``: ``--workers`` never starts more processes than there are files, and a
  LeRobot dataset with more episodes than frames is refused at once (a
  ``total_episodes`` of 10**18 listed every episode: MemoryError).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner
from laptraj_cli.main import cli

from laptraj.io import bounded
from tests.cli.test_edit_errors import check_failure, snapshot


def _line(folder, n=30):
    s = np.linspace(0.0, 1.0, n)
    rows = [f"{a!r},{b!r}" for a, b in zip((10 * s).tolist(), np.sin(3 * s).tolist(),
                                            strict=True)]
    (folder / "line.csv").write_text("x,y\n" + "\n".join(rows) + "\n")


def _invoke(folder, monkeypatch, args, stdin=None):
    monkeypatch.chdir(folder)
    result = CliRunner().invoke(cli, args, input=stdin, catch_exceptions=False)

    class Outcome:
        code, stdout, stderr = result.exit_code, result.stdout, result.stderr

    return Outcome


MOVES = "constraints:\n  - {index: 0, position: [0, 0]}\n  - {index: -1, position: [10, 0.2]}\n"


def test_a_replan_line_over_the_cap_is_skipped_and_the_session_goes_on(tmp_path,
                                                                        monkeypatch):
    _line(tmp_path)
    (tmp_path / "moves.yaml").write_text(MOVES)
    monkeypatch.setattr(bounded.limits, "max_line", 64)
    good = '{"targets": {"-1": [10.5, 0.5]}}\n'
    long = '{"targets": {"-1": [10.5, 0.5' + "0" * 200 + "]}}\n"
    out = _invoke(tmp_path, monkeypatch,
                  ["replan", "line.csv", "-c", "moves.yaml", "--stages", "align,laplace"],
                  stdin=long + good + "x" * 500)  # the last line never ends
    assert out.code == 0
    assert [json.loads(line)["line"] for line in out.stdout.splitlines()] == [2]
    message = ("a line longer than 64 bytes, the limit for text inputs (raise it with "
               "laptraj --max-input-size SIZE); the update is skipped")
    assert out.stderr.splitlines() == [f"Error: <stdin>:1: {message}",
                                       f"Error: <stdin>:3: {message}"]


def test_a_replan_line_at_the_cap_is_read(tmp_path, monkeypatch):
    _line(tmp_path)
    (tmp_path / "moves.yaml").write_text(MOVES)
    good = '{"targets": {"-1": [10.5, 0.5]}}\n'
    monkeypatch.setattr(bounded.limits, "max_line", len(good))
    out = _invoke(tmp_path, monkeypatch,
                  ["replan", "line.csv", "-c", "moves.yaml", "--stages", "align,laplace"],
                  stdin=good + good)
    assert (out.code, out.stderr) == (0, "")
    assert [json.loads(line)["line"] for line in out.stdout.splitlines()] == [1, 2]


#: A coordinate beyond the solvers' range, refused when the constraints are read.
FAR = ("1e+200 is out of range: coordinates and distances within +-1e+100 are accepted "
       "(squared distances overflow beyond): rescale the units")

@pytest.mark.parametrize("stages", ["laplace", "align,laplace,arap"])
@pytest.mark.parametrize("extra", ["", "closed: true\n"])
def test_a_region_too_far_out_is_one_error_naming_the_constraints(tmp_path, monkeypatch,
                                                                   stages, extra):
    _line(tmp_path)
    (tmp_path / "far.yaml").write_text(
        "constraints:\n  - {index: 0, position: [0, 0]}\n"
        "  - {index: 10, region: {min: [1e200, 0], max: [1e200, 1]}}\n" + extra)
    before = snapshot(tmp_path)
    out = _invoke(tmp_path, monkeypatch,
                  ["edit", "line.csv", "-c", "far.yaml", "--stages", stages, "-o", "out.csv"])
    assert check_failure(out, 1) == f"Error: far.yaml:3: constraints[1]: region: min[0]: {FAR}"
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize("fmt", ["table", "json"])
def test_metrics_refuse_an_obstacle_too_far_out_when_reading(tmp_path, monkeypatch, fmt):
    _line(tmp_path)
    (tmp_path / "far.yaml").write_text(
        MOVES + "obstacles:\n  - sphere: {center: [1e308, 0], radius: 1}\n")
    out = _invoke(tmp_path, monkeypatch,
                  ["metrics", "line.csv", "line.csv", "-c", "far.yaml", "--format", fmt])
    assert check_failure(out, 1) == (
        "Error: far.yaml:5: obstacles[0]: sphere: center[0]: "
        + FAR.replace("1e+200", "1e+308"))


@pytest.mark.parametrize("extra", ["", ", tolerance: 1"])
def test_metrics_refuse_a_target_too_far_out_when_reading(tmp_path, monkeypatch, extra):
    _line(tmp_path)
    (tmp_path / "far.yaml").write_text(
        "constraints:\n  - {index: 0, direction: [1, 1]}\n"
        f"  - {{index: -1, position: [1e200, 0]{extra}}}\n")
    out = _invoke(tmp_path, monkeypatch, ["metrics", "line.csv", "line.csv", "-c", "far.yaml"])
    assert check_failure(out, 1) == f"Error: far.yaml:3: constraints[1]: position[0]: {FAR}"


def test_batch_starts_no_more_workers_than_files(tmp_path, monkeypatch):
    demos = tmp_path / "demos"
    demos.mkdir()
    _line(demos)
    (tmp_path / "moves.yaml").write_text(MOVES)
    (tmp_path / "pipe.yaml").write_text("stages: [align, laplace]\n")
    out = _invoke(tmp_path, monkeypatch,
                  ["batch", "demos", "-o", "edited", "-c", "moves.yaml", "--config",
                   "pipe.yaml", "--workers", "1024", "--summary", "summary.json"])
    assert out.code == 0, out.stderr
    assert json.loads((tmp_path / "summary.json").read_text())["workers"] == 1


def test_batch_workers_have_a_bound(tmp_path, monkeypatch):
    out = _invoke(tmp_path, monkeypatch, ["batch", ".", "-o", "edited", "--workers", "1025"])
    assert check_failure(out, 2) == (
        "Error: Invalid value for '--workers': 1025 is not in the range 1<=x<=1024.")


@pytest.mark.parametrize("total", [96, 10**18])
def test_a_dataset_with_more_episodes_than_frames_is_one_error(tmp_path, monkeypatch, total):
    pytest.importorskip("pyarrow")
    from tests.cli.test_lerobot_dataset import SHARED, make_dataset

    make_dataset(tmp_path / "ds")  # 95 frames
    info = json.loads((tmp_path / "ds/meta/info.json").read_text())
    (tmp_path / "ds/meta/info.json").write_text(json.dumps({**info, "total_episodes": total}))
    (tmp_path / "moves.yaml").write_text(SHARED)
    out = _invoke(tmp_path, monkeypatch,
                  ["batch", "ds", "-o", "out", "-c", "moves.yaml", "--stages", "align,laplace",
                   "--columns", "observation.state", "--workers", "1"])
    assert check_failure(out, 1) == (
        f"Error: ds/meta/info.json: total_episodes {total} is more than the 95 frames of the "
        "data files (an episode has at least one)")
    assert not (tmp_path / "out").exists()
