"""``laptraj metrics``, ``plot`` and ``compare`` from the command line."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from laptraj_cli.main import cli

from tests.lasa import lasa_demo

SAMPLES = Path(__file__).resolve().parents[2] / "samples"


def run(*args: str):
    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)


def one_error_line(result, *fragments: str) -> None:
    assert result.exit_code == 1, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: "), result.stderr
    for fragment in fragments:
        assert fragment in lines[0], lines[0]
    assert result.stdout == ""


def strict_json(text: str):
    def refuse(name):
        raise AssertionError(f"not strict JSON: {name}")

    return json.loads(text, parse_constant=refuse)


def write_csv(path: Path, header, rows) -> Path:
    with open(path, "w", encoding="utf-8") as f:
        f.write(",".join(header) + "\n")
        for row in np.asarray(rows, dtype=float).tolist():
            f.write(",".join(map(repr, row)) + "\n")
    return path


@pytest.fixture(scope="module")
def jshape(tmp_path_factory):
    """The bundled LASA sample, its constraints and its edit."""
    folder = tmp_path_factory.mktemp("jshape")
    ref = SAMPLES / "jshape.csv"
    moves = SAMPLES / "jshape.constraints.yaml"
    edited = folder / "edited.csv"
    assert run("edit", ref, "-c", moves, "-o", edited).exit_code == 0
    return ref, moves, edited, folder


@pytest.fixture(scope="module")
def compressed(tmp_path_factory):
    """A LASA demo whose end is pulled 40% of the way toward its start."""
    folder = tmp_path_factory.mktemp("compressed")
    points, times = lasa_demo("Sshape", 0)
    demo = write_csv(folder / "sshape.csv", ["t", "x", "y"], np.column_stack([times, points]))
    start, end = points[0], points[-1]
    goal = start + 0.6 * (end - start)
    moves = folder / "compress.yaml"
    moves.write_text("constraints:\n"
                     f"  - index: 0\n    position: [{float(start[0])!r}, {float(start[1])!r}]\n"
                     f"  - index: -1\n    position: [{float(goal[0])!r}, {float(goal[1])!r}]\n"
                     "align: [0]\n")
    report = folder / "report"
    result = run("compare", demo, "-c", moves, "-o", report, "--methods", "laplace,arap")
    assert result.exit_code == 0, result.output
    return demo, moves, report


# --------------------------------------------------------------- metrics


def test_metrics_json_is_strict_and_complete(jshape):
    ref, moves, edited, _ = jshape
    result = run("metrics", ref, edited, "-c", moves, "--format", "json")
    assert result.exit_code == 0, result.output
    m = strict_json(result.stdout)
    assert m["samples"] == 1000 and m["constraints"] == 3
    assert m["constraint_error_max"] == pytest.approx(0.0, abs=1e-9)
    assert 0 < m["angle_deviation_rms"] <= m["angle_deviation_max"]
    assert m["hausdorff"] <= m["frechet"] + 1e-12
    assert m["derivatives"] == "finite-differences"  # the edit keeps the input's t column
    assert {"peak_velocity_x", "peak_acceleration_y"} <= set(m)


def test_metrics_compares_with_the_aligned_reference(jshape):
    ref, moves, edited, _ = jshape
    aligned = strict_json(run("metrics", ref, edited, "-c", moves, "--format", "json").stdout)
    raw = strict_json(run("metrics", ref, edited, "-c", moves, "--format", "json",
                          "--no-align").stdout)
    assert aligned["max_displacement"] < raw["max_displacement"]


def test_metrics_table_and_mu(jshape, tmp_path):
    ref, moves, edited, _ = jshape
    out = tmp_path / "m.txt"
    assert run("metrics", ref, edited, "-c", moves, "--mu", "0", "-o", out).exit_code == 0
    rows = dict(line.split(None, 1) for line in out.read_text().splitlines()[1:])
    assert rows["mu"].strip() == "0"
    cost_mu0 = float(rows["arap_cost"])
    m = strict_json(run("metrics", ref, edited, "-c", moves, "--format", "json").stdout)
    # With mu = 0, eq 21 is the sum of the squared angle deviations of the n - 2 terms.
    assert cost_mu0 == pytest.approx(m["angle_deviation_rms"] ** 2 * (m["samples"] - 2),
                                     rel=1e-5)


def test_metrics_uses_velocity_columns_of_a_timed_result(jshape, tmp_path):
    ref, moves, edited, _ = jshape
    table = np.loadtxt(edited, delimiter=",", skiprows=1)
    v = np.full((len(table), 2), 2.5)
    a = np.full((len(table), 2), -4.0)
    timed = write_csv(tmp_path / "timed.csv", ["t", "x", "y", "v_x", "v_y", "a_x", "a_y"],
                      np.column_stack([table, v, a]))
    m = strict_json(run("metrics", ref, timed, "-c", moves, "--format", "json").stdout)
    assert m["derivatives"] == "columns"
    assert m["peak_velocity_y"] == 2.5 and m["peak_acceleration_x"] == 4.0


def test_metrics_resamples_a_retimed_result_by_arc_length(jshape, tmp_path):
    ref, moves, edited, _ = jshape
    timed = tmp_path / "timed.csv"
    assert run("retime", edited, "--duration", "3", "--dt", "0.002", "-o", timed).exit_code == 0
    rows = len(timed.read_text().splitlines()) - 1
    assert rows == 1501
    m = strict_json(run("metrics", ref, timed, "-c", moves, "--format", "json").stdout)
    same = strict_json(run("metrics", ref, edited, "-c", moves, "--format", "json").stdout)
    assert same["comparison"] == "sample by sample"
    assert m["comparison"] == ("arc-length resampling of the result's 1501 samples onto the "
                               "reference's 1000")
    assert m["samples"] == 1000 and m["duration"] == pytest.approx(3.0)
    # The timed path runs through the edited samples: the targets lie on it, and its
    # length and its distance from the reference as point sets are those of the edit.
    assert m["constraint_error_max"] < 1e-5 * m["reference_path_length"]
    assert m["path_length"] == pytest.approx(same["path_length"], rel=1e-4)
    assert m["hausdorff"] == pytest.approx(same["hausdorff"], rel=1e-3)
    table = run("metrics", ref, timed, "-c", moves).stdout
    assert "arc-length resampling of the result's 1501 samples" in table


def test_metrics_missing_file_and_wrong_columns(jshape, tmp_path):
    ref, moves, edited, _ = jshape
    one_error_line(run("metrics", ref, tmp_path / "missing.csv", "-c", moves), "missing.csv")
    other = write_csv(tmp_path / "xz.csv", ["x", "z"], np.zeros((1000, 2)))
    one_error_line(run("metrics", ref, other, "-c", moves), "xz.csv: has no column 'y'")


def test_metrics_usage_errors(jshape):
    ref, moves, edited, _ = jshape
    assert run("metrics", ref, edited, "--format", "xml").exit_code == 2
    assert run("metrics", ref, edited, "--mu", "-1").exit_code == 2


# ------------------------------------------------------------------ plot


def image_is_not_blank(path: Path) -> None:
    import matplotlib.image

    pixels = matplotlib.image.imread(path)
    assert pixels.ndim == 3 and pixels.shape[0] > 100
    flat = pixels.reshape(-1, pixels.shape[2])
    assert len(np.unique(flat, axis=0)) > 10


def test_plot_png_is_an_image_with_content(jshape):
    ref, moves, edited, folder = jshape
    out = folder / "figure.png"
    result = run("plot", ref, edited, "-c", moves, "-o", out)
    assert result.exit_code == 0, result.output
    assert result.stdout == ""
    image_is_not_blank(out)


@pytest.mark.parametrize(("ext", "magic"), [("svg", b"<svg"), ("pdf", b"%PDF")])
def test_plot_vector_formats(jshape, ext, magic):
    ref, moves, edited, folder = jshape
    out = folder / f"figure.{ext}"
    assert run("plot", ref, edited, edited, "-c", moves, "-o", out,
               "--label", "one", "--label", "two").exit_code == 0
    data = out.read_bytes()
    assert magic in data[:400] and len(data) > 5000


def test_plot_3d_gives_three_projections(tmp_path):
    t = np.linspace(0.0, 2.0, 120)
    ref = write_csv(tmp_path / "helix.csv", ["x", "y", "z"],
                    np.column_stack([np.cos(3 * t), np.sin(3 * t), t]))
    moves = tmp_path / "moves.yaml"
    moves.write_text("constraints:\n  - {index: 0, offset: [0.0, 0.0, 0.0]}\n"
                     "  - {index: 60, offset: [0.2, 0.0, 0.1]}\n"
                     "  - {index: -1, offset: [0.0, 0.0, 0.0]}\n")
    edited = tmp_path / "edited.csv"
    assert run("edit", ref, "-c", moves, "-o", edited).exit_code == 0
    out = tmp_path / "helix.png"
    result = run("plot", ref, edited, "-c", moves, "-o", out, "--title", "helix")
    assert result.exit_code == 0, result.output
    image_is_not_blank(out)


def test_plot_profile_of_a_timed_result(jshape, tmp_path):
    ref, moves, edited, _ = jshape
    table = np.loadtxt(edited, delimiter=",", skiprows=1)[::10]
    table[:, 0] *= 2.0  # slower than the reference
    timed = write_csv(tmp_path / "slow.csv", ["t", "x", "y"], table)
    out = tmp_path / "profile.png"
    result = run("plot", ref, timed, "-c", moves, "-o", out, "--profile",
                 "--vmax", "40", "--amax", "500,3000")
    assert result.exit_code == 0, result.output
    image_is_not_blank(out)
    untimed = write_csv(tmp_path / "untimed.csv", ["x", "y"], np.zeros((5, 2)))
    one_error_line(run("plot", untimed, untimed, "-o", tmp_path / "p.png", "--profile"),
                   "needs a timed trajectory")
    one_error_line(run("plot", ref, timed, "-o", tmp_path / "p.png", "--profile",
                       "--vmax", "1,2,3"), "--vmax needs 1 value or 2 (one per axis")


def test_plot_errors(jshape, tmp_path):
    ref, moves, edited, _ = jshape
    one_error_line(run("plot", ref, edited, "-o", tmp_path / "figure.jpg"),
                   "figure.jpg", ".png, .svg, .pdf")
    one_error_line(run("plot", ref, tmp_path / "missing.csv", "-o", tmp_path / "f.png"),
                   "missing.csv")
    one_error_line(run("plot", ref, edited, "-o", tmp_path / "no" / "f.png"), "does not exist")
    assert run("plot", ref, edited, "-o", tmp_path / "f.png", "--label", "a",
               "--label", "b").exit_code == 2
    assert run("plot", ref, "-o", tmp_path / "f.png").exit_code == 2
    assert not (tmp_path / "f.png").exists()


# --------------------------------------------------------------- compare


def read_metrics(report: Path) -> dict[str, dict[str, str]]:
    with open(report / "metrics.csv", newline="") as f:
        return {row["method"]: row for row in csv.DictReader(f)}


def test_compare_relaxed_arap_beats_laplace_on_angles_when_compressing(compressed):
    _, _, report = compressed
    rows = read_metrics(report)
    assert list(rows) == ["laplace", "arap"]
    laplace, arap = rows["laplace"], rows["arap"]
    assert float(arap["angle_deviation_rms"]) < 0.5 * float(laplace["angle_deviation_rms"])
    assert float(arap["arap_cost"]) < float(laplace["arap_cost"])
    for row in rows.values():
        assert float(row["constraint_error_max"]) < 1e-9
        assert float(row["total_time_s"]) >= float(row["stage_time_s"]) >= 0


def test_compare_writes_results_report_and_figure(compressed):
    demo, _, report = compressed
    for name in ("laplace.csv", "arap.csv", "metrics.csv", "report.md", "overlay.png"):
        assert (report / name).is_file(), name
    header = (report / "arap.csv").read_text().splitlines()[0]
    assert header == "t,x,y"
    assert len((report / "arap.csv").read_text().splitlines()) == 1001
    text = (report / "report.md").read_text()
    assert "| metric | laplace | arap |" in text
    assert "`angle_deviation_rms`" in text and "run time, ms" in text
    assert "](overlay.png)" in text
    image_is_not_blank(report / "overlay.png")


def test_compare_results_match_metrics_command(compressed):
    demo, moves, report = compressed
    m = strict_json(run("metrics", demo, report / "arap.csv", "-c", moves,
                        "--format", "json").stdout)
    rows = read_metrics(report)
    assert m["angle_deviation_rms"] == pytest.approx(float(rows["arap"]["angle_deviation_rms"]),
                                                     rel=1e-9)


def test_compare_errors(jshape, tmp_path):
    ref, moves, _, _ = jshape
    result = run("compare", ref, "-c", moves, "-o", tmp_path / "r", "--methods", "laplace,foo")
    assert result.exit_code == 2 and "unknown method 'foo'" in result.output
    assert run("compare", ref, "-o", tmp_path / "r").exit_code == 2  # -c is required
    one_error_line(run("compare", tmp_path / "missing.csv", "-c", moves, "-o", tmp_path / "r"),
                   "missing.csv")
    blocker = tmp_path / "file"
    blocker.write_text("x")
    one_error_line(run("compare", ref, "-c", moves, "-o", blocker, "--methods", "laplace"),
                   "not a folder")
    assert not (tmp_path / "r").exists()


def test_compare_mu_and_config(tmp_path):
    line = SAMPLES / "fig6_wave.csv"
    moves = SAMPLES / "fig6_wave.constraints.yaml"
    config = tmp_path / "pipeline.yaml"
    config.write_text("laplace: {weights: scale}\narap: {mu: 0.5}\n")
    out = tmp_path / "r"
    result = run("compare", line, "-c", moves, "-o", out, "--methods", "arap", "--config", config)
    assert result.exit_code == 0, result.output
    assert "mu = 0.5." in (out / "report.md").read_text()
    assert read_metrics(out)["arap"]["mu"] == "0.5"
    assert run("compare", line, "-c", moves, "-o", out, "--methods", "arap",
               "--mu", "2").exit_code == 0
    assert read_metrics(out)["arap"]["mu"] == "2.0"
    config.write_text("arap: {speed: 3}\n")
    one_error_line(run("compare", line, "-c", moves, "-o", out, "--config", config,
                       "--methods", "arap"), "arap.speed")


def test_metrics_config_sets_the_alignment(jshape, tmp_path):
    ref, moves, edited, _ = jshape
    config = tmp_path / "pipeline.yaml"
    config.write_text("align: {scale: false, rotation: false}\n")
    fixed = strict_json(run("metrics", ref, edited, "-c", moves, "--config", config,
                            "--format", "json").stdout)
    default = strict_json(run("metrics", ref, edited, "-c", moves, "--format", "json").stdout)
    assert fixed["max_displacement"] != pytest.approx(default["max_displacement"])
    config.write_text("allign: {scale: false}\n")
    one_error_line(run("metrics", ref, edited, "-c", moves, "--config", config),
                   "pipeline.yaml", "unknown key 'allign'")


# ---------------------------------------------------------- plot library


@pytest.mark.parametrize(("d", "profile", "panels"),
                         [(1, False, 1), (2, False, 1), (3, False, 3), (5, False, 5),
                          (2, True, 5), (3, True, 9), (5, True, 7)])
def test_plot_layout(d, profile, panels):
    from laptraj.plot import plot_trajectories

    t = np.linspace(0.0, 1.0, 30)
    points = np.column_stack([np.sin((j + 1) * t) for j in range(d)])
    figure = plot_trajectories(points, [points + 0.1], [0, -1], points[[0, -1]] + 0.1,
                               profile=profile, timings=[(t, None, None)], vmax=2.0)
    assert len(figure.axes) == panels
    spatial = figure.axes[0]
    assert spatial.get_aspect() == (1.0 if d in (2, 3) else "auto")
    labels = spatial.get_legend_handles_labels()[1]
    assert labels == ["reference", "result 1", "targets"]


# ------------------------------------------------- the paper's comparisons


@pytest.mark.parametrize(("sample", "methods"), [
    ("fig5_line", "shear,laplace"),
    ("fig6_wave", "laplace,svd-arap,arap,arap-fast"),
    ("fig7_zigzag", "laplace,arap,smooth"),
])
def test_samples_reproduce_the_papers_comparisons(sample, methods, tmp_path):
    out = tmp_path / sample
    result = run("compare", SAMPLES / f"{sample}.csv", "-c",
                 SAMPLES / f"{sample}.constraints.yaml", "-o", out, "--methods", methods)
    assert result.exit_code == 0, result.output
    rows = read_metrics(out)
    angle = {m: float(r["angle_deviation_max"]) for m, r in rows.items()}
    cost = {m: float(r["arap_cost"]) for m, r in rows.items()}
    if sample == "fig5_line":
        # Shearing keeps the straight pieces (no length change) but kinks at the middle.
        assert float(rows["shear"]["length_deviation_max"]) < 1e-12
        assert angle["shear"] > 3 * angle["laplace"]
    elif sample == "fig6_wave":
        assert cost["arap"] < 0.1 * min(cost["laplace"], cost["svd-arap"])
        assert cost["arap-fast"] < 0.2 * cost["laplace"]
    else:
        # One smoothing iteration rounds the corners; relaxed ARAP keeps them.
        assert angle["smooth"] > 3 * angle["laplace"] > 3 * angle["arap"]
    image_is_not_blank(out / "overlay.png")
