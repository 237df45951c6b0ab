"""``laptraj batch`` in real subprocesses (and once on an in-process Dask cluster).

Each test builds a folder of real LASA demonstrations under ``tmp_path``,
runs ``python -m laptraj_cli.main batch ...`` and checks the exit status,
stderr, the output tree (byte for byte against ``laptraj edit``) and the
``--summary`` JSON.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from laptraj_cli.main import cli

from laptraj.io import read_trajectory, write_trajectory
from laptraj.stages import DEFAULT_STAGES
from laptraj.trajectory import Trajectory
from tests.cli.helpers import invoke_in, run_in
from tests.lasa import lasa_demo

OWN = """\
constraints:
  - index: 0
    position: [24.0, 24.0]
  - index: 600
    offset: [0.0, -4.0]
  - index: -1
    position: [0.0, 5.0]
"""
SHARED = """\
constraints:
  - index: start
    offset: [2.0, -1.0]
  - index: -300
    offset: [0.0, -3.0]
  - index: -1
    offset: [1.0, 1.0]
"""
NO_CONSTRAINTS = "no constraints: expected {stem}.constraints.yaml beside it or a shared -c file"


def run(*args: str | os.PathLike, cwd: Path) -> subprocess.CompletedProcess:
    """``laptraj`` in a subprocess, from ``cwd``."""
    return run_in(cwd, args, text=True, timeout=120, env={**os.environ, "MPLBACKEND": "Agg"})


def invoke(*args: str | os.PathLike, cwd: Path):
    """``laptraj`` in this process (for cases that stop before any work)."""
    return invoke_in(cwd, args)


def write_demo(path: Path, shape: str, demo: int = 0, every: int = 1, fmt: str = "csv") -> None:
    points, times = lasa_demo(shape, demo)
    trajectory = Trajectory(("t", "x", "y"), points[::every], times[::every])
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", encoding="utf-8", newline="") as stream:
        write_trajectory(stream, trajectory, fmt)


def edit_output(source: Path, constraints: Path, *extra: str) -> str:
    """What ``laptraj edit`` writes for one file (the reference for batch)."""
    fmt = "yaml" if source.suffix in (".yaml", ".yml") else "csv"
    result = CliRunner().invoke(cli, ["edit", str(source), "-c", str(constraints),
                                      "--output-format", fmt, *extra])
    assert result.exit_code == 0, result.stderr
    return result.stdout


def read_points(path: Path) -> np.ndarray:
    fmt = "yaml" if path.suffix in (".yaml", ".yml") else "csv"
    with open(path, encoding="utf-8") as stream:
        return read_trajectory(stream, str(path), fmt).points


def load_summary(path: Path) -> dict:
    def refuse(name: str):
        raise AssertionError(f"not strict JSON: {name}")

    return json.loads(path.read_text(encoding="utf-8"), parse_constant=refuse)


def tree(folder: Path) -> list[str]:
    """Every file below ``folder`` (hidden ones too), relative, sorted."""
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file())


@pytest.fixture()
def demos(tmp_path: Path) -> Path:
    """Two good files with their own constraints (CSV and YAML) and a broken one."""
    folder = tmp_path / "demos"
    write_demo(folder / "jshape.csv", "JShape")
    (folder / "jshape.constraints.yaml").write_text(OWN, encoding="utf-8")
    write_demo(folder / "angle.yaml", "Angle", fmt="yaml")
    (folder / "angle.constraints.yml").write_text(OWN, encoding="utf-8")
    broken = (folder / "jshape.csv").read_text(encoding="utf-8").splitlines()
    broken[5] = broken[5].split(",")[0] + ",abc,1.0"
    (folder / "broken.csv").write_text("\n".join(broken) + "\n", encoding="utf-8")
    (folder / "broken.constraints.yaml").write_text(OWN, encoding="utf-8")
    return folder


def test_a_broken_file_does_not_stop_the_others(demos: Path, tmp_path: Path) -> None:
    write_demo(demos / "lonely.csv", "Sshape")  # no constraints, no -c
    result = run("batch", "demos", "-o", "out", "--summary", "summary.json", "--workers", "2",
                 cwd=tmp_path)
    assert result.returncode == 3, result.stderr
    assert result.stdout == ""
    out = tmp_path / "out"
    assert tree(out) == ["angle.yaml", "jshape.csv"]
    for name, constraints in (("jshape.csv", "jshape.constraints.yaml"),
                              ("angle.yaml", "angle.constraints.yml")):
        assert (out / name).read_text(encoding="utf-8") == \
            edit_output(demos / name, demos / constraints)
    lines = result.stderr.splitlines()
    assert "4 files: 2 done, 0 skipped, 2 failed" in lines[0]
    assert "failed: demos/broken.csv:6: column 'x': not a number: 'abc'" in lines
    assert f"failed: demos/lonely.csv: {NO_CONSTRAINTS.format(stem='lonely')}" in lines
    summary = load_summary(tmp_path / "summary.json")
    assert summary["totals"] == {**summary["totals"], "files": 4, "done": 2, "skipped": 0,
                                 "failed": 2}
    assert summary["totals"]["seconds"] > 0
    assert summary["pipeline"]["stages"] == list(DEFAULT_STAGES)
    files = {f["path"]: f for f in summary["files"]}
    assert list(files) == ["angle.yaml", "broken.csv", "jshape.csv", "lonely.csv"]
    assert set(files["jshape.csv"]) == {"path", "status", "reason", "seconds",
                                        "constraint_error", "converged", "stages"}
    assert files["jshape.csv"]["converged"] is True
    assert [s["stage"] for s in files["jshape.csv"]["stages"]] == list(DEFAULT_STAGES)
    assert files["broken.csv"]["converged"] is None and files["broken.csv"]["stages"] == []
    assert summary["totals"]["not_converged"] == 0
    for name in ("angle.yaml", "jshape.csv"):
        assert files[name]["status"] == "done" and files[name]["reason"] is None
        assert 0 <= files[name]["constraint_error"] < 1e-9  # hard constraints
        assert files[name]["seconds"] > 0
    assert files["broken.csv"]["status"] == "failed"
    assert "broken.csv:6" in files["broken.csv"]["reason"]
    assert files["broken.csv"]["constraint_error"] is None
    assert files["lonely.csv"]["reason"].endswith(NO_CONSTRAINTS.format(stem="lonely"))


def test_rerun_resumes_and_overwrite_replaces(demos: Path, tmp_path: Path) -> None:
    (demos / "broken.csv").unlink()
    first = run("batch", "demos", "-o", "out", "--workers", "1", cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    out = tmp_path / "out"
    good = (out / "jshape.csv").read_text(encoding="utf-8")
    (out / "jshape.csv").write_text("stale\n", encoding="utf-8")
    (out / "angle.yaml").unlink()
    second = run("batch", "demos", "-o", "out", "--summary", "s.json", cwd=tmp_path)
    assert second.returncode == 0, second.stderr
    assert "2 files: 1 done, 1 skipped, 0 failed" in second.stderr
    assert (out / "jshape.csv").read_text(encoding="utf-8") == "stale\n"  # skipped
    assert (out / "angle.yaml").exists()
    statuses = {f["path"]: (f["status"], f["reason"]) for f in load_summary(
        tmp_path / "s.json")["files"]}
    assert statuses["angle.yaml"] == ("done", None)
    assert statuses["jshape.csv"] == ("skipped", "out/jshape.csv: the output exists (use "
                                                 "--overwrite to replace it)")
    third = run("batch", "demos", "-o", "out", "--overwrite", "--quiet", cwd=tmp_path)
    assert third.returncode == 0 and third.stderr == ""
    assert (out / "jshape.csv").read_text(encoding="utf-8") == good


def test_interrupted_run_leaves_whole_files_and_resumes(tmp_path: Path) -> None:
    files = 80
    folder = tmp_path / "demos"
    points, times = lasa_demo("GShape", 0)
    rng = np.random.default_rng(5)
    folder.mkdir()
    for k in range(files):
        moved = points + rng.normal(0.0, 1.0, 2)
        with open(folder / f"d{k:03d}.csv", "w", encoding="utf-8", newline="") as stream:
            write_trajectory(stream, Trajectory(("t", "x", "y"), moved, times), "csv")
    (tmp_path / "moves.yaml").write_text(SHARED, encoding="utf-8")
    args = [sys.executable, "-m", "laptraj_cli.main", "batch", "demos", "-o", "out",
            "-c", "moves.yaml", "--workers", "1"]
    proc = subprocess.Popen(args, cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    out = tmp_path / "out"
    deadline = time.monotonic() + 60
    while not (out.exists() and any(out.iterdir())) and proc.poll() is None \
            and time.monotonic() < deadline:
        time.sleep(0.01)
    proc.send_signal(signal.SIGINT)
    proc.communicate(timeout=60)
    written = [name for name in tree(out) if not name.startswith(".")]
    for name in written:  # every visible output is whole
        assert len(read_points(out / name)) == 1000
    resumed = run("batch", "demos", "-o", "out", "-c", "moves.yaml", "--workers", "2",
                  cwd=tmp_path)
    assert resumed.returncode == 0, resumed.stderr
    assert f"{files} files: {files - len(written)} done, {len(written)} skipped, 0 failed" \
        in resumed.stderr
    assert [n for n in tree(out) if not n.startswith(".")] == sorted(
        f"d{k:03d}.csv" for k in range(files))


def test_shared_constraints_fit_every_length(tmp_path: Path) -> None:
    folder = tmp_path / "demos"
    write_demo(folder / "full.csv", "JShape")
    write_demo(folder / "half.csv", "JShape", every=2)  # 500 samples
    write_demo(folder / "own.csv", "Angle")
    (folder / "own.constraints.csv").write_text("index,x,y\n0,1.0,2.0\n-1,3.0,4.0\n",
                                                encoding="utf-8")
    (tmp_path / "moves.yaml").write_text(SHARED, encoding="utf-8")
    result = run("batch", "demos", "-o", "out", "-c", "moves.yaml", "--summary", "s.json",
                 cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    for name in ("full.csv", "half.csv"):
        before, after = read_points(folder / name), read_points(tmp_path / "out" / name)
        assert after.shape == before.shape
        np.testing.assert_allclose(after[0], before[0] + [2.0, -1.0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(after[-300], before[-300] + [0.0, -3.0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(after[-1], before[-1] + [1.0, 1.0], rtol=0, atol=1e-12)
    own = read_points(tmp_path / "out" / "own.csv")  # its own file wins over -c
    np.testing.assert_allclose(own[[0, -1]], [[1.0, 2.0], [3.0, 4.0]], rtol=0, atol=1e-12)
    assert (tmp_path / "out" / "half.csv").read_text(encoding="utf-8") == \
        edit_output(folder / "half.csv", tmp_path / "moves.yaml")
    errors = [f["constraint_error"] for f in load_summary(tmp_path / "s.json")["files"]]
    assert all(0 <= e < 1e-9 for e in errors)


def test_recursive_keeps_the_layout(tmp_path: Path) -> None:
    folder = tmp_path / "demos"
    write_demo(folder / "top.csv", "JShape")
    write_demo(folder / "a" / "b" / "deep.yaml", "Angle", fmt="yaml")
    (folder / "a" / "b" / "deep.constraints.yaml").write_text(OWN, encoding="utf-8")
    write_demo(folder / ".hidden" / "x.csv", "JShape")
    write_demo(folder / ".dot.csv", "JShape")
    (folder / "pipeline.yaml").write_text("stages: [align, laplace]\nlaplace: {hard: false, "
                                          "omega: 100.0}\n", encoding="utf-8")
    (folder / "moves.yaml").write_text(SHARED, encoding="utf-8")
    flat = run("batch", "demos", "-o", "flat", "-c", "demos/moves.yaml", "--config",
               "demos/pipeline.yaml", cwd=tmp_path)
    assert flat.returncode == 0, flat.stderr
    assert tree(tmp_path / "flat") == ["top.csv"]
    deep = run("batch", "demos", "-o", "deep", "-c", "demos/moves.yaml", "--config",
               "demos/pipeline.yaml", "--recursive", "--precision", "8", cwd=tmp_path)
    assert deep.returncode == 0, deep.stderr
    assert tree(tmp_path / "deep") == ["a/b/deep.yaml", "top.csv"]
    assert (tmp_path / "deep" / "a" / "b" / "deep.yaml").read_text(encoding="utf-8") == \
        edit_output(folder / "a" / "b" / "deep.yaml", folder / "a" / "b" /
                    "deep.constraints.yaml", "--config", str(folder / "pipeline.yaml"),
                    "--precision", "8")


def test_symlinks_that_escape_are_refused(demos: Path, tmp_path: Path) -> None:
    (demos / "broken.csv").unlink()
    outside = tmp_path / "outside"
    write_demo(outside / "secret.csv", "JShape")
    (demos / "link.csv").symlink_to(outside / "secret.csv")
    (demos / "link.constraints.yaml").write_text(OWN, encoding="utf-8")
    write_demo(demos / "sub" / "inner.csv", "JShape")
    (demos / "sub" / "inner.constraints.yaml").write_text(OWN, encoding="utf-8")
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "sub").symlink_to(outside, target_is_directory=True)
    result = run("batch", "demos", "-o", "out", "-r", "--summary", "s.json", cwd=tmp_path)
    assert result.returncode == 3, result.stderr
    reasons = {f["path"]: f["reason"] for f in load_summary(tmp_path / "s.json")["files"]
               if f["status"] == "failed"}
    assert set(reasons) == {"link.csv", "sub/inner.csv"}
    assert "outside the input folder" in reasons["link.csv"]
    assert "refusing to write outside the output folder" in reasons["sub/inner.csv"]
    assert tree(outside) == ["secret.csv"]  # nothing landed outside
    assert tree(tmp_path / "out") == ["angle.yaml", "jshape.csv"]


@pytest.mark.parametrize(("output", "message"), [
    ("demos", "the output folder is the input folder"),
    ("demos/./", "the output folder is the input folder"),
    ("demos/edited", "the output folder is inside the input folder"),
    (".", "the output folder contains the input folder"),
])
def test_overlapping_folders_are_refused(demos: Path, tmp_path: Path, output: str,
                                         message: str) -> None:
    before = tree(tmp_path)
    result = invoke("batch", "demos", "-o", output, cwd=tmp_path)
    assert result.exit_code == 1
    assert result.stdout == ""
    assert result.stderr.startswith("Error: ") and message in result.stderr
    assert len(result.stderr.splitlines()) == 1
    assert tree(tmp_path) == before


def test_nothing_to_do_is_exit_1(tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    result = run("batch", "empty", "-o", "out", cwd=tmp_path)
    assert result.returncode == 1
    assert result.stderr == "Error: empty: no trajectory files (*.csv, *.yaml, *.yml, *.npy, " \
                            "*.npz, *.parquet) found (use --recursive to search subfolders)\n"
    missing = invoke("batch", "nowhere", "-o", "out", cwd=tmp_path)
    assert missing.exit_code == 1 and "nowhere: the input folder does not exist" in \
        missing.stderr
    write_demo(tmp_path / "lonely" / "a.csv", "JShape")
    failed = run("batch", "lonely", "-o", "out", "--summary", "s.json", cwd=tmp_path)
    assert failed.returncode == 1
    assert failed.stderr.splitlines()[-1] == "Error: no file could be processed: all 1 failed"
    assert load_summary(tmp_path / "s.json")["totals"]["failed"] == 1
    assert not (tmp_path / "out").exists()


def test_bad_arguments(demos: Path, tmp_path: Path) -> None:
    (tmp_path / "bad.yaml").write_text("stages: [align, laplace]\nlaplace: {omega: -1.0}\n",
                                       encoding="utf-8")
    config = invoke("batch", "demos", "-o", "out", "--config", "bad.yaml", cwd=tmp_path)
    assert config.exit_code == 1
    assert config.stderr.startswith("Error: bad.yaml:2: laplace.omega")
    (tmp_path / "moves.yaml").write_text("constraints:\n  - index: x\n", encoding="utf-8")
    shared = invoke("batch", "demos", "-o", "out", "-c", "moves.yaml", cwd=tmp_path)
    assert shared.exit_code == 1 and shared.stderr.startswith("Error: moves.yaml:2")
    both = invoke("batch", "demos", "-o", "out", "--workers", "2", "--scheduler",
                  "tcp://127.0.0.1:1", cwd=tmp_path)
    assert both.exit_code == 2 and "cannot be combined" in both.stderr
    inside = invoke("batch", "demos", "-o", "out", "--summary", "demos/s.json", cwd=tmp_path)
    assert inside.exit_code == 1
    assert inside.stderr == ("Error: demos/s.json: the summary would be written inside the "
                             "input folder demos; choose a path outside it\n")
    assert not (tmp_path / "out").exists()


def test_dask_cluster_gives_the_same_bytes(demos: Path, tmp_path: Path) -> None:
    distributed = pytest.importorskip("distributed")
    write_demo(demos / "sub" / "more.csv", "Sshape")
    (tmp_path / "moves.yaml").write_text(SHARED, encoding="utf-8")
    local = run("batch", str(demos), "-o", str(tmp_path / "local"), "-c", "moves.yaml",
                "-r", "--summary", "local.json", cwd=tmp_path)
    assert local.returncode == 3, local.stderr
    with warnings.catch_warnings():
        # The cluster may warn about addresses or ports it cannot use; it
        # listens on loopback only.
        warnings.filterwarnings("ignore", module=r"distributed(\..*)?$")
        with distributed.LocalCluster(processes=False, n_workers=1, threads_per_worker=2,
                                      dashboard_address=None, host="127.0.0.1",
                                      protocol="tcp") as cluster:
            assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
            result = CliRunner().invoke(cli, [
                "batch", str(demos), "-o", str(tmp_path / "dask"), "-c",
                str(tmp_path / "moves.yaml"), "-r", "--summary", str(tmp_path / "dask.json"),
                "--scheduler", cluster.scheduler_address])
    assert result.exit_code == 3, result.stderr
    assert result.stdout == ""
    assert tree(tmp_path / "dask") == tree(tmp_path / "local") == \
        ["angle.yaml", "jshape.csv", "sub/more.csv"]
    for name in tree(tmp_path / "local"):
        assert (tmp_path / "dask" / name).read_bytes() == \
            (tmp_path / "local" / name).read_bytes()
    dask_summary = load_summary(tmp_path / "dask.json")
    local_summary = load_summary(tmp_path / "local.json")
    assert dask_summary["scheduler"] == cluster.scheduler_address
    assert dask_summary["workers"] == 2

    def outcome(summary):
        return [(f["path"], f["status"], f["reason"]) for f in summary["files"]]

    assert outcome(dask_summary) == outcome(local_summary)


@pytest.mark.parametrize("stages", ["warp", "align,align", "laplace,retime,arap", ","])
def test_bad_stage_list_is_the_same_usage_error_as_in_edit(tmp_path: Path, stages: str) -> None:
    (tmp_path / "in").mkdir()
    write_demo(tmp_path / "in" / "a.csv", "GShape", every=10)
    batch = invoke("batch", "in", "-o", "out", "--stages", stages, cwd=tmp_path)
    edit = invoke("edit", "in/a.csv", "--stages", stages, cwd=tmp_path)
    assert batch.exit_code == edit.exit_code == 2
    message = edit.stderr.strip().splitlines()[-1]
    assert message.startswith("Error: Invalid value for '--stages'")
    assert batch.stderr.strip().splitlines()[-1] == message
    assert not (tmp_path / "out").exists()


def test_summary_says_which_files_did_not_converge(demos: Path, tmp_path: Path) -> None:
    (demos / "broken.csv").unlink()
    write_demo(demos / "sshape.csv", "Sshape")
    (demos / "sshape.constraints.yaml").write_text(OWN, encoding="utf-8")
    # Two workers: the stage reports travel back from the worker processes.
    result = run("batch", "demos", "-o", "out", "--summary", "summary.json", "--workers", "2",
                 "--arap-iterations", "1", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    lines = result.stderr.splitlines()
    for name in ("angle.yaml", "jshape.csv", "sshape.csv"):
        assert f"not converged: {name} (arap: iteration limit)" in lines
    summary = load_summary(tmp_path / "summary.json")
    assert summary["totals"]["not_converged"] == 3
    for record in summary["files"]:
        assert record["converged"] is False
        arap = record["stages"][-1]
        assert arap["stage"] == "arap" and arap["seconds"] > 0
        assert arap["figures"]["converged"] is False and arap["figures"]["iterations"] >= 1
        assert arap["warnings"] == ["arap (relaxed) did not converge in 1 iterations; "
                                    "returning the best iterate"]
