"""``laptraj compare`` refuses, before any work, methods that would ignore constraints."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from laptraj_cli.main import cli

GOLDEN = Path(__file__).resolve().parent.parent / "golden"


def _compare(case: str, out: Path, *extra: str):
    folder = GOLDEN / case
    return CliRunner().invoke(cli, ["compare", str(folder / "path.csv"), "-c",
                                    str(folder / "moves.yaml"), "-o", str(out), *extra])


def _refused(result, ending: str) -> None:
    """Exit code 1, one ``Error:`` line ending with ``ending``, nothing on stdout."""
    assert result.exit_code == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith("Error: ")
    assert lines[0].endswith(ending)
    assert result.stdout == ""


@pytest.mark.parametrize("case, ending", [
    ("edit_obstacles", "moves.yaml:5: obstacles[0]: arap-fast, svd-arap, smooth, shear do not "
                       "support obstacle constraints; leave them out: --methods laplace,arap"),
    ("edit_tolerance_ball", "moves.yaml:3: constraints[1]: arap-fast, svd-arap, smooth, shear do "
                            "not support ball constraints; leave them out: --methods laplace,arap"),
])
def test_compare_names_the_default_methods_that_ignore_the_kind(tmp_path, case, ending):
    out = tmp_path / "report"
    _refused(_compare(case, out), ending)
    assert not out.exists()


def test_compare_with_one_refused_method_in_an_existing_folder_writes_nothing(tmp_path):
    out = tmp_path / "report"
    out.mkdir()
    _refused(_compare("edit_obstacles", out, "--methods", "laplace,smooth"),
             "moves.yaml:5: obstacles[0]: smooth does not support obstacle constraints; "
             "leave it out: --methods laplace")
    assert list(out.iterdir()) == []


def test_compare_laplace_and_arap_with_obstacles_keep_the_clearance(tmp_path):
    out = tmp_path / "report"
    result = _compare("edit_obstacles", out, "--methods", "laplace,arap")
    assert result.exit_code == 0, result.stderr
    assert sorted(p.name for p in out.iterdir()) == [
        "arap.csv", "laplace.csv", "metrics.csv", "overlay.png", "report.md"]
    rows = (out / "metrics.csv").read_text().splitlines()
    assert [r.split(",")[0] for r in rows[1:]] == ["laplace", "arap"]
    # moves.yaml: a disc (centre (3, 1.9), radius 0.5), a box [6, 7] x [1, 2.5], clearance 0.1.
    for name in ("laplace", "arap"):
        points = np.loadtxt(out / f"{name}.csv", delimiter=",", skiprows=1)
        disc = np.linalg.norm(points - [3.0, 1.9], axis=1) - 0.5
        outside = np.maximum(np.maximum([6.0, 1.0] - points, points - [7.0, 2.5]), 0.0)
        box = np.linalg.norm(outside, axis=1)
        assert disc.min() >= 0.1 - 1e-6, name
        assert box.min() >= 0.1 - 1e-6, name
        np.testing.assert_allclose(points[[0, -1]], [[0.0, 0.0], [10.0, -1.5]], atol=1e-6)
    report = (out / "report.md").read_text()
    assert "(2 position targets, 2 obstacles with clearance 0.1)" in report


def test_compare_report_names_each_constraint_kind(tmp_path):
    out = tmp_path / "report"
    result = _compare("edit_tolerance_ball", out, "--methods", "laplace,arap")
    assert result.exit_code == 0, result.stderr
    text = (GOLDEN / "edit_tolerance_ball" / "moves.yaml").read_text()
    assert text.count("tolerance:") == 1
    assert "(1 position target, 1 tolerance ball)" in (out / "report.md").read_text()
