"""``metrics``, ``compare`` and ``plot`` measure and draw the input as recorded, too.

The case of a start-and-goal-only edit of a LASA demo: ``align`` turns the
whole demonstration by 46 degrees and scales it by 0.53, so every measure
against the aligned reference reads rounding while the motion moved far.
"""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest
from click.testing import CliRunner
from laptraj_cli.compare import best_marks
from laptraj_cli.main import cli

from laptraj.plot import plot_trajectories
from tests.lasa import lasa_demo

ANGLE, SCALE, SHIFT = 46.0, 0.53, np.array([3.0, -7.0])


def run(*args):
    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)


def strict_json(text):
    def refuse(name):
        raise AssertionError(f"not strict JSON: {name}")
    return json.loads(text, parse_constant=refuse)


def similarity(points):
    a = math.radians(ANGLE)
    rotation = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    return SCALE * points @ rotation.T + SHIFT


@pytest.fixture(scope="module")
def big_move(tmp_path_factory):
    """DoubleBendedLine with its start and goal moved as a similarity would move them."""
    folder = tmp_path_factory.mktemp("bigmove")
    points, times = lasa_demo("DoubleBendedLine", 0)
    demo = folder / "dbl.csv"
    with open(demo, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["t", "x", "y"])
        writer.writerows(np.column_stack([times, points]).tolist())
    moved = similarity(points)
    moves = folder / "moves.yaml"
    moves.write_text("constraints:\n" + "".join(
        f"  - index: {i}\n    position: [{float(moved[i, 0])!r}, {float(moved[i, 1])!r}]\n"
        for i in (0, -1)))
    return demo, moves, points, moved, folder


def test_metrics_measure_against_the_recording_and_give_the_alignment(big_move):
    demo, moves, points, moved, folder = big_move
    edited = folder / "edited.csv"
    assert run("edit", demo, "-c", moves, "-o", edited, "--stages", "align,laplace").exit_code == 0
    m = strict_json(run("metrics", demo, edited, "-c", moves, "--format", "json").stdout)
    # Against the aligned reference the edit did nothing...
    assert m["max_displacement"] < 1e-9
    # ...against the recording every sample moved by the similarity (computed directly).
    shift = np.linalg.norm(moved - points, axis=1)
    assert shift.max() > 10
    assert m["original_displacement_max"] == pytest.approx(shift.max(), rel=1e-9)
    assert m["original_displacement_rms"] == pytest.approx(np.sqrt(np.mean(shift**2)), rel=1e-9)
    assert m["alignment_scale"] == pytest.approx(SCALE, rel=1e-9)
    assert m["alignment_rotation_deg"] == pytest.approx(ANGLE, abs=1e-7)
    assert m["alignment_translation_x"] == pytest.approx(SHIFT[0], abs=1e-8)
    assert m["alignment_translation_y"] == pytest.approx(SHIFT[1], abs=1e-8)
    raw = strict_json(run("metrics", demo, edited, "-c", moves, "--format", "json",
                          "--no-align").stdout)
    assert raw["alignment_scale"] == 1.0 and raw["alignment_rotation_deg"] == 0.0
    assert raw["original_displacement_max"] == raw["max_displacement"]


def test_compare_reports_the_alignment_and_the_move_from_the_recording(big_move):
    demo, moves, points, moved, folder = big_move
    report = folder / "report"
    result = run("compare", demo, "-c", moves, "-o", report, "--methods", "laplace,arap,shear")
    assert result.exit_code == 0, result.output
    text = (report / "report.md").read_text()
    assert "The alignment scaled the input by 0.53, rotated it by 46 degrees" in text
    assert "| `original_displacement_max` |" in text
    with open(report / "metrics.csv", newline="") as f:
        rows = {row["method"]: row for row in csv.DictReader(f)}
    shift = np.linalg.norm(moved - points, axis=1).max()
    for row in rows.values():
        assert float(row["original_displacement_max"]) == pytest.approx(shift, rel=1e-9)
        assert float(row["alignment_rotation_deg"]) == pytest.approx(ANGLE, abs=1e-7)
    # Every method reproduces the similarity to rounding: no method is "best".
    table = [line for line in text.splitlines() if line.startswith("| `")]
    shape_rows = [line for line in table if "deviation" in line or "hausdorff" in line
                  or "frechet" in line or "max_displacement" in line]
    assert shape_rows and not any("**" in line for line in shape_rows), shape_rows


def test_overlay_draws_the_original_input():
    points = np.column_stack([np.linspace(0, 1, 20), np.sin(np.linspace(0, 3, 20))])
    aligned = similarity(points)
    figure = plot_trajectories(aligned, [aligned], [0], aligned[:1], labels=["laplace"],
                               original=points)
    lines = {line.get_label(): line for line in figure.axes[0].get_lines()}
    assert {"input (before align)", "reference", "laplace"} <= set(lines)
    np.testing.assert_array_equal(lines["input (before align)"].get_xydata(), points)


def test_a_long_title_is_wrapped_inside_the_figure():
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    points = np.column_stack([np.linspace(0, 1, 20), np.sin(np.linspace(0, 3, 20))])
    title = "DoubleBendedLine_demo_0.csv: " + ", ".join(["laplace", "arap", "arap-fast",
                                                         "svd-arap", "smooth", "shear"] * 2)
    figure = plot_trajectories(points, [points], title=title)
    canvas = FigureCanvasAgg(figure)
    canvas.draw()
    box = figure._suptitle.get_window_extent(canvas.get_renderer())
    assert box.x0 >= 0 and box.x1 <= figure.bbox.x1
    assert box.y1 <= figure.bbox.y1
    assert "\n" in figure._suptitle._get_wrapped_text()


@pytest.mark.parametrize(("values", "floor", "marks"), [
    ([3.0, 1.0, 2.0], 0.0, [False, True, False]),               # one best
    ([1.0, 1.0 + 1e-12, 2.0], 0.0, [True, True, False]),        # a tie within 1e-9: both
    ([1.0, 1.0 + 1e-12, 1.0], 0.0, [False, False, False]),      # all tie: none
    ([4e-16, 3e-16, 2e-14], 1e-12, [False, False, False]),      # all rounding: none
    ([4e-16, 3e-16, 0.1], 1e-12, [True, True, False]),          # rounding ties, one worse
    ([1.0, 1.0000001, 2.0], 0.0, [True, True, False]),          # print the same: a tie
    ([1.0, 1.001, 2.0], 0.0, [True, False, False]),
    ([None, 2.0, 1.0], 0.0, [False, False, True]),
    ([None, 1.0], 0.0, [False, False]),
])
def test_best_is_bold_only_above_rounding(values, floor, marks):
    assert best_marks(values, floor) == marks
