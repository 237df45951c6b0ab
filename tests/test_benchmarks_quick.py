"""Smoke tests of the benchmark suite (``python -m benchmarks``).

Each section runs on a tiny configuration; the tests check structure and
sane values (accuracy, consistency between peers), never wall-clock times.
The exact references the benchmark measures errors against are checked
here against dense solves.
"""

from __future__ import annotations

import json
import os
import types

import numpy as np
import pytest

from benchmarks import arap_bench, batch_section, cli_bench, laplace_bench, retime_bench
from benchmarks import reference as ref
from benchmarks.__main__ import SECTIONS, main, parse_args, run_section
from benchmarks.common import Timing, jsonable, relative_error, time_group
from tests.oracles import dense_laplace, piecewise_cubic_laplace

os.environ.setdefault("MPLBACKEND", "Agg")


def _serializable(section) -> dict:
    data = jsonable(section.as_dict())
    json.dumps(data, allow_nan=False)
    return data


# ------------------------------------------------------------- references


@pytest.mark.parametrize(
    "n, indices",
    [(40, [0, 20, 39]), (40, [5, 20, 30]), (41, [1, 2, 38]), (30, [10]), (30, [29]),
     (25, [3, 4, 5, 20]), (50, [0, 1, 48, 49])],
)
def test_piecewise_cubic_reference_matches_dense_solves(n, indices):
    rng = np.random.default_rng(n + len(indices))
    points = ref.smooth_path(n)
    indices = np.array(indices)
    targets = points[indices] + rng.normal(size=(len(indices), 3))
    hard = ref.piecewise_cubic_solve(points, indices, targets)
    assert relative_error(hard, dense_laplace(points, indices, targets), points) < 1e-10
    assert relative_error(hard, piecewise_cubic_laplace(points, indices, targets),
                          points) < 1e-12
    for omega in (0.1, 1.0, 100.0):
        weights = rng.uniform(0.5, 2.0, len(indices))
        soft = ref.piecewise_cubic_solve(points, indices, targets, hard=False, omega=omega,
                                         constraint_weights=weights)
        dense = dense_laplace(points, indices, targets, hard=False, omega=omega,
                              weights=weights)
        assert relative_error(soft, dense, points) < 1e-9


def test_naive_solves_match_the_reference_where_well_conditioned():
    points = ref.smooth_path(60)
    indices, targets = ref.three_constraints(points)
    exact = ref.piecewise_cubic_solve(points, indices, targets, hard=False, omega=1.0)
    naive = ref.naive_penalty(points, indices, targets, omega=1.0)
    assert relative_error(naive, exact, points) < 1e-8
    hard = ref.piecewise_cubic_solve(points, indices, targets)
    assert relative_error(ref.naive_eliminated(points, indices, targets), hard, points) < 1e-8


def test_relative_error_is_relative_to_the_edit():
    start = np.zeros((3, 2))
    exact = np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 0.0]])
    assert relative_error(exact + 0.02, exact, start) == pytest.approx(0.01)


def test_a_missed_target_that_rounds_to_its_limit_shows_the_digits_that_miss_it():
    from benchmarks.common import check

    missed = check("ratio", 2.0021, 2.0, op="<=", kind="ratio")
    assert (missed.passed, missed.value) == (False, "2.0021x")
    met = check("ratio", 1.9999, 2.0, op="<=", kind="ratio")
    assert (met.passed, met.value) == (True, "2x")
    assert check("ratio", 2.12, 2.0, op="<=", kind="ratio").value == "2.12x"


def test_timing_summary_and_interleaving():
    calls = []
    timings = time_group({"a": lambda: calls.append("a"), "b": lambda: calls.append("b")},
                         budget=0.0, min_repeats=4)
    assert set(timings) == {"a", "b"} and all(t.repeats == 4 for t in timings.values())
    # Warm-up and first timed call of each, then round robin.
    assert calls == ["a", "a", "b", "b"] + ["a", "b"] * 3
    t = Timing.of([3.0, 1.0, 2.0])
    assert (t.median, t.min, t.max, t.repeats) == (2.0, 1.0, 3.0, 3)


# ---------------------------------------------------------------- sections


def test_laplace_section_tiny():
    section = laplace_bench.run(sizes=(200, 2_000), budget=0.0, min_repeats=1, align_repeats=2)
    data = _serializable(section)
    floor, paired = laplace_bench.FLOOR, laplace_bench.PAIRED
    assert [(r["mode"], r["method"]) for r in section.rows[:15]] == [
        ("hard", "laptraj"), ("hard", "laptraj banded"), ("hard", "laptraj reduced"),
        ("hard", "naive eq14 NE w=1e9"), ("hard", "naive elim. NE"), ("hard", floor),
        ("hard", paired),
        ("soft", "laptraj"), ("soft", "laptraj banded"), ("soft", "laptraj reduced"),
        ("soft", "naive eq14 NE"), ("soft", floor), ("soft", paired), ("hard scale", "laptraj"),
        ("soft scale", "laptraj")]
    assert len(section.rows) == 30
    for row in section.rows:
        assert row["time"]["repeats"] >= 1 and row["peak_memory"] > 0
        assert row["memory_ratio"] == pytest.approx(row["peak_memory"] / (row["n"] * 3 * 8))
        if row["method"] == floor:
            assert row["rel_error"] is None and row["floor_ratio"] is None
        elif row["mode"].endswith("scale"):
            # No exact reference for scale weights: the difference from the
            # augmented banded solve with refinement.
            assert row["rel_error"] < 1e-10 and row["reference"] == "banded aug."
            assert row["floor_ratio"] is None
        elif row["method"] in ("laptraj", paired):
            # laptraj's floor ratio is the pair's (laptraj and the floor in CPU time).
            assert row["rel_error"] < 1e-12 and row["speed_ratio"] is None
            assert row["floor_ratio"] > 0
        else:
            assert row["speed_ratio"] > 0 and row["error_ratio"] > 0
            assert row["floor_ratio"] is None
    for pair in section.summary["floor_pairs"]:
        assert pair["laptraj_wall_median"] > 0 and pair["floor_page_faults_per_call"] >= 0
    for check in section.summary["reference_agreement_hard"]:
        assert check["agreement"] < 1e-12 and check["oracle_vs_exact"] < 1e-12
    assert set(section.summary["exponents"]) == {
        "hard laptraj", "hard laptraj banded", "hard laptraj reduced", "hard naive eq14 NE w=1e9",
        "hard naive elim. NE", "soft laptraj", "soft laptraj banded", "soft laptraj reduced",
        "soft naive eq14 NE", "hard scale laptraj", "soft scale laptraj"}
    labels = [t.label for t in section.targets]
    assert "hard n=1e6 time" in labels and "align+laplace n=1000 d=3 in-process" in labels
    assert "hard n=1e6 time / array-pass floor" in labels
    assert "soft scale weights n=1e6 peak memory" in labels
    # Sizes not run are "not measured", never a pass or a fail.
    big = next(t for t in section.targets if t.label == "hard n=1e6 rel. error")
    assert big.passed is None and big.value == "not measured"
    small = next(t for t in section.targets if t.label == "hard n=200 rel. error")
    assert small.passed is True
    assert data["name"] == "laplace"


def test_arap_least_squares_peer_pieces():
    reference, start, fixed = arap_bench.problem(40)
    assert start.shape == reference.shape == (40, 2)
    np.testing.assert_allclose(start[fixed], reference[fixed] + (start - reference)[fixed])
    r = arap_bench.eq20_residuals(reference, arap_bench._angles(reference),
                                  arap_bench._ratios(reference), 0.3)
    assert r.shape == (2 * 38,) and np.abs(r).max() < 1e-12
    # The sparsity pattern covers every nonzero of a finite-difference Jacobian.
    free = np.setdiff1d(np.arange(40), fixed)
    pattern = arap_bench.jacobian_pattern(40, 2, free).toarray() > 0
    angles, ratios = arap_bench._angles(reference), arap_bench._ratios(reference)

    def fun(x):
        points = start.copy()
        points[free] = x.reshape(-1, 2)
        return arap_bench.eq20_residuals(points, angles, ratios, 0.3)

    x0 = start[free].ravel()
    jac = np.column_stack([(fun(x0 + 1e-6 * e) - fun(x0 - 1e-6 * e)) / 2e-6
                           for e in np.eye(x0.size)])
    assert not np.any((np.abs(jac) > 1e-9) & ~pattern)
    points, nfev, status = arap_bench.least_squares_solve(start, reference, fixed, max_nfev=5)
    assert points.shape == start.shape and nfev >= 1 and status in arap_bench.LS_STATUS
    np.testing.assert_array_equal(points[fixed], start[fixed])


def test_arap_peer_child_process_is_stopped_at_the_timeout():
    outcome = arap_bench.run_peer(400, {}, repeats=1, timeout=0.01)
    assert outcome == {"timeout": 0.01}


def test_arap_section_tiny():
    section = arap_bench.run(sizes=(60,), relaxed_only_sizes=(80,), peer_sizes=(),
                             budget=0.0, min_repeats=1)
    _serializable(section)
    solvers = [(r["n"], r["solver"]) for r in section.rows]
    assert solvers == [(60, "start (laplace)"), (60, "relaxed"), (60, "relaxed-fast"),
                       (60, "svd"), (80, "start (laplace)"), (80, "relaxed")]
    by = {(r["n"], r["solver"]): r for r in section.rows}
    for n in (60, 80):
        start, relaxed = by[(n, "start (laplace)")], by[(n, "relaxed")]
        assert relaxed["cost"] < start["cost"] and relaxed["converged"] is True
        assert relaxed["iterations"] >= 1
        assert min(r["cost_gap"] for r in section.rows if r["n"] == n) == 0.0
        assert relaxed["cpu"] > 0
    assert by[(60, "relaxed")]["memory"] is None and by[(80, "relaxed")]["memory"] > 0


def test_retime_section_tiny():
    section = retime_bench.run(sizes=(200,), quintic_only_sizes=(300,), budget=0.0,
                               min_repeats=1, lasa_shapes=("NShape",))
    _serializable(section)
    by = {(r["n"], r["method"].split(" (")[0]): r for r in section.rows}
    assert set(by) == {(200, "laptraj quintic"), (200, "laptraj toppra"),
                       (200, "direct toppra solve, same grid"),
                       (200, "direct toppra solve, even grid"), (200, "direct toppra sampling"),
                       (300, "laptraj quintic"), (1000, "LASA demos"),
                       (1000, "  same, at rest at the recorded knot times")}
    ours, direct = by[(200, "laptraj toppra")], by[(200, "direct toppra solve, same grid")]
    assert ours["toppra_solves"] >= 1 and ours["overhead"] is not None
    assert ours["duration"] == pytest.approx(direct["duration"], rel=0.05)
    assert ours["peak_accel"] <= 1.01 and ours["peak_vel"] <= 1.01
    demos = [r for r in section.rows if r["method"].startswith("LASA demos")]
    assert [r["toppra_solves"] for r in demos[:2]] == [1, 1]
    assert demos[0]["peak_accel"] <= 1.01 and demos[1]["peak_accel"] > 1.01
    rest, recorded = demos[2:4]
    assert rest["method"].endswith("rest") and recorded["method"].endswith("recorded")
    assert rest["peak_accel"] <= 1.01 and recorded["peak_accel"] <= 1.01
    assert section.rows[-1]["duration"] > 2.0  # the spike stretched the old rest timing
    assert by[(300, "laptraj quintic")]["duration"] == pytest.approx(retime_bench.DURATION)


def test_cli_section_tiny():
    section = cli_bench.run(repeats=1)
    _serializable(section)
    labels = [r["command"] for r in section.rows]
    assert labels[0].startswith("floor:") and labels[1] == "laptraj edit --stages align,laplace"
    assert section.rows[1]["floor_ratio"] > 0
    assert section.targets[0].passed in (True, False)


def test_batch_section_tiny():
    section = batch_section.run(files=3, samples=700, repeats=1)
    _serializable(section)
    assert [r["workers"] for r in section.rows] == [1, 2]
    assert all(r["files_per_second"] > 0 and r["files"] == 3 for r in section.rows)
    assert section.rows[0]["speedup"] == pytest.approx(1.0)


def test_batch_section_runs_align_laplace_even_if_measure_takes_no_config():
    seen = []

    def run_batch(input_dir, output_dir, config=None, **kwargs):
        seen.append(config)

    def measure(files, samples, workers, repeats):
        fake.run_batch("in", "out", None, workers=1)

    fake = types.SimpleNamespace(measure=measure, run_batch=run_batch)
    with batch_section._pipeline(fake) as extra:
        fake.measure(1, 1, (1,), 1, **extra)
    assert seen == [batch_section.CONFIG] and fake.run_batch is run_batch


# -------------------------------------------------------------------- main


def test_only_rejects_unknown_sections(capsys):
    with pytest.raises(SystemExit) as info:
        parse_args(["--only", "laplace,nope"])
    assert info.value.code == 2
    assert "unknown section(s) nope" in capsys.readouterr().err


def test_missing_library_pieces_make_a_section_not_available(monkeypatch):
    monkeypatch.setitem(SECTIONS, "laplace", ("benchmarks.does_not_exist", {}, {}))
    section, ok = run_section("laplace", quick=True)
    assert ok and not section.available and "ModuleNotFoundError" in section.reason


def test_main_writes_results_and_markdown(tmp_path, monkeypatch, capsys):
    tiny = {"sizes": (200, 400), "budget": 0.0, "min_repeats": 1, "align_repeats": 2,
            "memory": False}
    monkeypatch.setitem(SECTIONS, "laplace", ("benchmarks.laplace_bench", {}, tiny))
    out, md = tmp_path / "r.json", tmp_path / "perf.md"
    assert main(["--quick", "--only", "laplace", "--output", str(out),
                 "--markdown", str(md)]) == 0
    printed = capsys.readouterr().out
    assert "[laplace]" in printed and "targets:" in printed
    results = json.loads(out.read_text())
    assert results["mode"] == "quick"
    assert {"cpu_count", "python", "numpy", "scipy"} <= set(results["machine"])
    assert [s["name"] for s in results["sections"]] == ["laplace"]
    assert len(results["sections"][0]["rows"]) == 30  # 15 rows per n
    assert "| mode | n | method |" in md.read_text()


def test_io_section_runs_and_both_csv_paths_agree(monkeypatch, tmp_path):
    from benchmarks import io_bench

    # The code before in a driver of its own costs seconds: here a checkout that cannot
    # run, so the row falls back to the recorded figure; the history's checkout is tested
    # below.
    broken = tmp_path / "before"
    (broken / "laptraj").mkdir(parents=True)
    (broken / "laptraj" / "__init__.py").write_text("raise ImportError('not this one')\n")
    monkeypatch.setattr(io_bench, "_checkout_before", lambda folder: (str(broken), ""))
    section = io_bench.run(n=3000, repeats=1, batch_files=3, batch_repeats=1)
    labels = [r["command"] for r in section.rows]
    assert labels[:5] == ["loadtxt", "edit csv", "edit csv, no pyarrow", "import floor",
                          "edit npy"]
    flags = {t.label: t.passed for t in section.targets}
    assert flags["same output bytes with and without pyarrow"] is True
    assert flags["small file (1000 samples) does not import pyarrow"] is True
    assert all(r["peak_mb"] is None or r["peak_mb"] > 5 for r in section.rows)
    batch = {t.label: t for t in section.targets}["batch 1 worker files/s vs the code before"]
    assert batch.value.endswith("x") and batch.value != "not measured"
    assert batch.note.startswith("the code before did not run here (its batch driver ended "
                                 "with status 1; its error output is above): against the "
                                 "recorded 219 files/s")
    assert section.rows[5]["command"].startswith("batch, 1 worker, 3 files x 1000 samples (")
    _serializable(section)


def _history_has(commit: str) -> bool:
    import subprocess

    from benchmarks.io_bench import ROOT

    try:
        return subprocess.run(["git", "-C", str(ROOT), "cat-file", "-e", f"{commit}^{{commit}}"],
                              capture_output=True, check=False).returncode == 0
    except OSError:
        return False


def test_io_batch_code_before_from_the_history(tmp_path, monkeypatch):
    from benchmarks import io_bench

    if _history_has(io_bench.BEFORE_COMMIT):
        root, why = io_bench._checkout_before(str(tmp_path / "before"))
        assert root is not None and why == ""
        text = (tmp_path / "before" / "laptraj" / "io" / "formats.py").read_text()
        assert "_EXTENSIONS" in text  # the format tables the registry replaced
        assert not (tmp_path / "before" / "laptraj" / "io" / "registry.py").exists()
    monkeypatch.setattr(io_bench, "BEFORE_COMMIT", "0" * 40)
    root, why = io_bench._checkout_before(str(tmp_path / "missing"))
    assert root is None and why.startswith("repository history unavailable (")


def test_the_report_counts_numpy_booleans_as_results():
    from benchmarks.common import Section, Target
    from benchmarks.report import text_report

    section = Section("s", "title", targets=[
        Target("a", "< 1", "0.5", True), Target("b", "< 1", "0.5", np.bool_(True)),
        Target("c", "< 1", "2", np.bool_(False)), Target("d", "< 1", "-", None)])
    assert text_report([section], "header").splitlines()[-1] == "targets: 2 PASS, 1 FAIL, 1 n/a"


def test_a_large_constraints_run_is_bounded_in_time_and_reports_its_figures():
    from benchmarks import constraints_bench

    figures, why, ran = constraints_bench._run_large(2000, 120.0)
    assert why == "" and ran is None and figures["converged"]
    assert figures["clearance"] >= 0.1 - 1e-9 and figures["peak_rss"] > 0
    section = constraints_bench.Section("constraints", "t", columns=constraints_bench.COLUMNS)
    measured, stopped = constraints_bench._large(
        section, (3000,), 0.0, {"n": 1000, "time": {"median": 1e-9}})
    assert measured == {1000: 1e-9} and section.rows[-1]["case"].endswith("(not run)")
    figures, why, ran = constraints_bench._run_large(2000, 0.05)
    assert figures is None and why.startswith("stopped after")


def test_a_stopped_large_constraints_run_fails_its_time_target_only_past_the_limit():
    # Stopped for the budget before the edit itself had run 60 s (the child's start-up
    # and set-up are not the edit's time): not measured; past 60 s, or out of memory,
    # or failed: the target fails, its value says why.
    from benchmarks import constraints_bench

    def target(stopped):
        return constraints_bench._top_target(1_000_000, {}, stopped)

    early = target({1_000_000: (50.0, 45.0, "stopped after 50.00 s (the budget left)")})
    assert early.passed is None and "45 s" in early.value
    late = target({1_000_000: (80.0, 75.0, "stopped after 80.00 s (the budget left)")})
    assert late.passed is False and "75 s" in late.value
    for why in ("stopped at the 10 GiB memory limit", "failed (exit 1): ValueError: x"):
        failed = target({1_000_000: (20.0, 15.0, why)})
        assert failed.passed is False and why in failed.value
    ran = constraints_bench._top_target(1_000_000, {1_000_000: 50.0}, {})
    assert ran.passed is True
    figures, why, ran = constraints_bench._run_large(2000, 0.05)
    assert figures is None and why.startswith("stopped after") and ran is None
