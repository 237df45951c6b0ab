"""The batch library: discovery, pairing, path safety, executors, records."""

from __future__ import annotations

import concurrent.futures as cf
import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest

from laptraj import batch
from laptraj.batch import executors
from laptraj.errors import InputError
from laptraj.io import read_trajectory, write_trajectory
from laptraj.pipeline import build_pipeline
from laptraj.stages import DEFAULT_STAGES
from laptraj.trajectory import Trajectory

MOVES = "constraints:\n  - index: 0\n    offset: [1.0, 0.0]\n  - index: -1\n" \
        "    offset: [0.0, 1.0]\n"


def write_curve(path: Path, n: int = 50, seed: int = 0) -> None:
    s = np.linspace(0.0, 1.0, n)
    rng = np.random.default_rng(seed)
    points = np.column_stack([10.0 * s, np.sin(3.0 * s)]) + rng.normal(0.0, 0.1, 2)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", encoding="utf-8", newline="") as stream:
        write_trajectory(stream, Trajectory(("x", "y"), points), "csv")


def touch(path: Path, text: str = "") -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return path


def test_discover_picks_trajectories_only(tmp_path: Path) -> None:
    for name in ("b.csv", "a.YAML", "c.yml", "a.constraints.yaml", "b.Constraints.CSV",
                 "c.constraints.yml", ".hidden.csv", "notes.txt", "pipeline.yaml",
                 "sub/d.csv", ".git/e.csv", "sub/.f/g.csv"):
        touch(tmp_path / name)
    (tmp_path / "linked").symlink_to(tmp_path / "sub", target_is_directory=True)
    assert batch.discover(str(tmp_path)) == ["a.YAML", "b.csv", "c.yml", "pipeline.yaml"]
    found = batch.discover(str(tmp_path), recursive=True,
                           exclude=[str(tmp_path / "pipeline.yaml")])
    assert found == ["a.YAML", "b.csv", "c.yml", "sub/d.csv"]


def test_constraints_beside_prefers_none_when_ambiguous(tmp_path: Path) -> None:
    source = str(touch(tmp_path / "a.csv"))
    assert batch.constraints_beside(source) is None
    touch(tmp_path / "a.constraints.csv")
    assert batch.constraints_beside(source) == str(tmp_path / "a.constraints.csv")
    touch(tmp_path / "a.constraints.yaml")
    with pytest.raises(InputError, match="ambiguous constraints: both a.constraints.yaml "
                                         "and a.constraints.csv exist"):
        batch.constraints_beside(source)


@pytest.mark.parametrize("path", ["../x.csv", "a/../../x.csv", "/etc/x.csv", "a//b.csv",
                                  "./a.csv", ""])
def test_output_path_refuses_escapes(tmp_path: Path, path: str) -> None:
    with pytest.raises(InputError, match="unsafe output path"):
        batch.output_path(str(tmp_path), path)


def test_output_path_refuses_links_that_leave(tmp_path: Path) -> None:
    root, elsewhere = tmp_path / "out", tmp_path / "elsewhere"
    (root / "inside").mkdir(parents=True)
    elsewhere.mkdir()
    (root / "away").symlink_to(elsewhere, target_is_directory=True)
    (root / "here").symlink_to(root / "inside", target_is_directory=True)
    (root / "x.csv").symlink_to(elsewhere / "x.csv")
    assert batch.output_path(str(root), "new/deeper/a.csv") == str(root / "new/deeper/a.csv")
    assert batch.output_path(str(root), "here/a.csv") == str(root / "here/a.csv")
    with pytest.raises(InputError, match="refusing to write outside the output folder"):
        batch.output_path(str(root), "away/new/a.csv")
    with pytest.raises(InputError, match="symbolic link to .*outside the output folder"):
        batch.output_path(str(root), "x.csv")


def test_check_folders(tmp_path: Path) -> None:
    (tmp_path / "in").mkdir()
    touch(tmp_path / "file.csv")
    batch.check_folders(str(tmp_path / "in"), str(tmp_path / "out"))
    with pytest.raises(InputError, match="the output exists and is not a folder"):
        batch.check_folders(str(tmp_path / "in"), str(tmp_path / "file.csv"))
    (tmp_path / "alias").symlink_to(tmp_path / "in", target_is_directory=True)
    with pytest.raises(InputError, match="the output folder is the input folder"):
        batch.check_folders(str(tmp_path / "in"), str(tmp_path / "alias"))
    with pytest.raises(InputError, match="the input folder is not a folder"):
        batch.check_folders(str(tmp_path / "file.csv"), str(tmp_path / "out"))


def test_plan_pairs_skips_and_fails(tmp_path: Path) -> None:
    inp, out = tmp_path / "in", tmp_path / "out"
    for name in ("own.csv", "shared.csv", "lonely.csv", "done.csv"):
        write_curve(inp / name)
    touch(inp / "own.constraints.yaml", MOVES)
    touch(out / "done.csv", "old\n")
    shared = str(touch(tmp_path / "moves.yaml", MOVES))
    p = batch.plan(str(inp), str(out), shared_constraints=shared)
    assert p.paths == ("done.csv", "lonely.csv", "own.csv", "shared.csv")
    assert {j.path: j.constraints for j in p.jobs} == {
        "lonely.csv": os.path.abspath(shared), "own.csv": str(inp / "own.constraints.yaml"),
        "shared.csv": os.path.abspath(shared)}
    assert [(r.path, r.status) for r in p.decided] == [("done.csv", "skipped")]
    alone = batch.plan(str(inp), str(out), overwrite=True)
    failed = {r.path: r.reason for r in alone.decided}
    assert set(failed) == {"done.csv", "lonely.csv", "shared.csv"}
    assert failed["lonely.csv"] == (f"{inp / 'lonely.csv'}: no constraints: expected "
                                    "lonely.constraints.yaml beside it or a shared -c file")
    assert [j.path for j in alone.jobs] == ["own.csv"]
    # A pipeline that needs no constraints runs such files with none.
    free = batch.plan(str(inp), str(out), overwrite=True, needs_constraints=False)
    assert len(free.jobs) == 4 and free.jobs[0].constraints is None


def test_process_file_writes_what_edit_computes(tmp_path: Path) -> None:
    write_curve(tmp_path / "a.csv")
    touch(tmp_path / "a.constraints.yaml", MOVES)
    out = tmp_path / "out" / "a.csv"
    out.parent.mkdir()
    result = batch.process_file(str(tmp_path / "a.csv"), str(out),
                                str(tmp_path / "a.constraints.yaml"),
                                output_root=str(tmp_path / "out"))
    assert result.status == "done" and result.reason is None
    assert result.constraint_error < 1e-12
    assert result.seconds >= result.compute_seconds > 0
    with open(tmp_path / "a.csv", encoding="utf-8") as stream:
        before = read_trajectory(stream, "a", "csv").points
    with open(out, encoding="utf-8") as stream:
        after = read_trajectory(stream, "out", "csv").points
    np.testing.assert_allclose(after[[0, -1]], before[[0, -1]] + [[1.0, 0.0], [0.0, 1.0]],
                               rtol=0, atol=1e-12)
    again = batch.process_file(str(tmp_path / "a.csv"), str(out),
                               str(tmp_path / "a.constraints.yaml"))
    assert again.status == "skipped"
    escape = batch.process_file(str(tmp_path / "a.csv"), str(tmp_path / "x.csv"),
                                str(tmp_path / "a.constraints.yaml"),
                                output_root=str(tmp_path / "out"), overwrite=True)
    assert escape.status == "failed" and "unsafe output path" in escape.reason
    assert not (tmp_path / "x.csv").exists()


def test_process_chunk_reports_each_bad_file(tmp_path: Path) -> None:
    write_curve(tmp_path / "good.csv")
    touch(tmp_path / "bad.csv", "x,y\n1,2\n")  # one sample only
    shared = str(touch(tmp_path / "moves.yaml", MOVES + "  - index: 20\n    offset: [0.0, 2.0]\n"))
    (tmp_path / "out").mkdir()
    jobs = [batch.Job(name, str(tmp_path / name), str(tmp_path / "out" / name), shared, name,
                      "moves.yaml", str(tmp_path / "out"))
            for name in ("bad.csv", "missing.csv", "good.csv")]
    config = build_pipeline({"stages": ["align", "laplace"],
                             "laplace": {"hard": False, "omega": 10.0}}).describe()
    results = batch.process_chunk(jobs, config, {"precision": 6, "overwrite": False})
    assert [r.status for r in results] == ["failed", "failed", "done"]
    assert results[0].reason == "bad.csv: expected at least 2 samples, got 1"
    assert results[1].reason.startswith("missing.csv: cannot access ")
    assert 0 < results[2].constraint_error < 1.0  # soft constraints trade accuracy
    text = (tmp_path / "out" / "good.csv").read_text(encoding="utf-8")
    cells = [c for line in text.splitlines()[1:] for c in line.split(",")]
    assert all(format(float(c), ".6g") == c for c in cells)  # --precision 6
    assert sorted(os.listdir(tmp_path / "out")) == ["good.csv"]


def _explode(jobs, config, options):
    raise MemoryError("worker ran out of memory")


def test_run_jobs_turns_a_dead_chunk_into_failures(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setattr(executors, "process_chunk", _explode)
    jobs = [batch.Job(f"{k}.csv", "", "", None, f"{k}.csv", None, "") for k in range(5)]
    seen = []
    results = batch.run_jobs(jobs, {}, {}, batch.InlineExecutor(), chunk_size=2,
                             on_results=seen.append)
    assert [r.path for r in results] == [j.path for j in jobs]
    assert [(r.status, r.reason) for r in results] == [
        ("failed", f"{k}.csv: the worker failed: worker ran out of memory") for k in range(5)]
    assert sorted(len(chunk) for chunk in seen) == [1, 2, 2]


def test_run_batch_local_pool_matches_inline(tmp_path: Path) -> None:
    for k in range(6):
        write_curve(tmp_path / "in" / f"d{k}.csv", n=40 + k, seed=k)
    shared = str(touch(tmp_path / "moves.yaml", MOVES))
    one = batch.run_batch(str(tmp_path / "in"), str(tmp_path / "one"),
                          shared_constraints=shared, workers=1)
    two = batch.run_batch(str(tmp_path / "in"), str(tmp_path / "two"),
                          shared_constraints=shared, workers=2, chunk_size=1)
    assert one.workers == 1 and two.workers == 2
    assert [r.status for r in two.results] == ["done"] * 6
    for k in range(6):
        assert (tmp_path / "one" / f"d{k}.csv").read_bytes() == \
            (tmp_path / "two" / f"d{k}.csv").read_bytes()
    data = batch.summary(two, input="in")
    assert data["totals"] == {"files": 6, "done": 6, "skipped": 0, "failed": 0,
                              "not_converged": 0, "seconds": two.seconds}
    # Stage reports come back from the worker processes intact.
    for a, b in zip(one.results, two.results, strict=True):
        assert [r.stage for r in b.stages] == [r.stage for r in a.stages] == list(DEFAULT_STAGES)
        assert dict(b.stages[-1].figures) == dict(a.stages[-1].figures)
        assert b.converged is True
    batch.write_summary(str(tmp_path / "s.json"), data)
    assert json.loads((tmp_path / "s.json").read_text())["files"][0]["path"] == "d0.csv"


def test_summary_json_is_strict() -> None:
    report = batch.BatchReport((batch.FileResult("a.csv", "done", None, 0.1,
                                                 float("nan")),), 0.2, 1)
    assert batch.summary(report)["files"][0]["constraint_error"] is None
    with pytest.raises(ValueError, match="Out of range float"):
        json.dumps({"x": float("nan")}, allow_nan=False)


def test_dask_missing_is_a_clear_error(monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "distributed", None)
    with pytest.raises(InputError, match=r"install it with pip install 'laptraj\[dask\]'"), \
            batch.open_executor(scheduler="tcp://127.0.0.1:8786"):
        pass


def test_inline_executor_is_an_executor() -> None:
    executor = batch.InlineExecutor()
    assert isinstance(executor, cf.Executor)
    assert executor.submit(pow, 2, 5).result() == 32
    with pytest.raises(ZeroDivisionError):
        executor.submit(divmod, 1, 0).result()
