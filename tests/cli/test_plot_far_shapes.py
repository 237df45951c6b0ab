"""plot and compare: an obstacle far outside the data leaves the paths readable.

An obstacle 1e90 away widened the view until the paths were a dot; the view now
reaches at most ``VIEW_REACH`` times the data's extent beyond the data, and a note
says that shapes go on beyond it. Shapes near the data are framed as before. A disc
far larger than the view (radius 1e12 to 1e100) is drawn as its part of the view (Agg
took 40 s to forever to draw it as a circle).
"""

from __future__ import annotations

import io

import pytest

from laptraj.constraints.read import read_constraints
from laptraj.io.registry import ReadOptions, load
from tests.cli.helpers import invoke_in
from tests.cli.test_hostile_newer_inputs import MOVES, _line

FAR = "obstacles:\n  - sphere: {center: [1e90, 1e90], radius: 1}\n"


def _system(folder, text):
    from laptraj.constraints import resolve

    with open(folder / "line.csv", "rb") as stream:
        trajectory = load(stream, "line.csv", None, ReadOptions()).trajectory
    return trajectory.points, resolve(read_constraints(io.StringIO(text), "c.yaml"), trajectory)


def test_a_far_obstacle_leaves_the_paths_readable(tmp_path):
    pytest.importorskip("matplotlib")
    from laptraj.plot import VIEW_REACH, plot_trajectories

    points, resolved = _system(_line(tmp_path), MOVES + FAR)
    figure = plot_trajectories(points, [points], system=resolved)
    (ax,) = figure.axes
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    assert x0 <= 0 and x1 >= 10 and y0 <= 0 and y1 >= 1  # the data are in view
    reach = (1 + 2 * VIEW_REACH) * 10  # and fill a good part of it (aspect adjusts one axis)
    assert max(x1 - x0, y1 - y0) <= 1.2 * reach
    assert [t.get_text() for t in ax.texts] == ["constraint shapes reach beyond the view"]


def test_a_near_obstacle_keeps_the_whole_view(tmp_path):
    pytest.importorskip("matplotlib")
    from laptraj.plot import plot_trajectories

    near = "obstacles:\n  - sphere: {center: [5, 4], radius: 2}\n"
    points, resolved = _system(_line(tmp_path), MOVES + near)
    figure = plot_trajectories(points, [points], system=resolved)
    (ax,) = figure.axes
    assert ax.get_ylim()[1] >= 6  # the whole disc
    assert len(ax.texts) == 0


def test_compare_with_a_far_obstacle_writes_its_report(tmp_path):
    pytest.importorskip("matplotlib")
    folder = _line(tmp_path)
    (folder / "far.yaml").write_text(MOVES + FAR)
    result = invoke_in(folder, ["compare", "line.csv", "-c", "far.yaml", "-o", "report",
                                "--methods", "laplace"])
    assert result.exit_code == 0, result.stderr
    assert (folder / "report/overlay.png").stat().st_size > 1000


HUGE = ("obstacles:\n  - sphere: {center: [5, 1000000000003], radius: 1e12}\n"
        "  - sphere: {center: [-1000000000000, -2], radius: 1e12}\n"
        "  - sphere: {center: [1e100, 1e100], radius: 1e100}\n")


def test_a_huge_disc_is_drawn_as_its_part_of_the_view(tmp_path):
    """Agg drew a circle in steps along its length in pixels: a radius 1e12 times the view
    took 40 s, 1e100 did not finish (and SIGTERM waited for it)."""
    pytest.importorskip("matplotlib")
    from matplotlib.patches import Polygon

    from laptraj.plot import plot_trajectories

    points, resolved = _system(_line(tmp_path), MOVES + HUGE)
    figure = plot_trajectories(points, [points], system=resolved)
    (ax,) = figure.axes
    above, left = ax.patches  # the third disc misses the view: not drawn
    assert all(isinstance(patch, Polygon) for patch in ax.patches)
    assert above.get_path().contains_point((5, 10)) and not above.get_path().contains_point((5, 2))
    assert left.get_path().contains_point((-5, 0)) and not left.get_path().contains_point((1, 0))
    figure.savefig(io.BytesIO(), format="png")  # drawn at once
