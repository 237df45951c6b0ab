"""Hostile environments for ``laptraj batch``: killed parents, concurrent runs, odd names.

- workers end when the parent is killed (``kill -9`` or SIGTERM), and a
  SIGTERM leaves no temporary file;
- a temporary left by a killed writer is removed when the batch resumes;
- a second batch on the same output folder is refused while one runs;
- ``--summary`` is checked before any work: not an output, not in a
  missing folder;
- a file name with a newline stays on its own ``failed:`` line.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner
from laptraj_cli.main import cli

from laptraj.batch.lock import LOCK_NAME, output_lock
from tests.cli.test_edit_errors import MOVES, TRAJ, check_failure, snapshot


def make_inputs(folder: Path, n: int) -> None:
    folder.mkdir()
    for i in range(n):
        (folder / f"f{i:04d}.csv").write_text(TRAJ)
    (folder.parent / "moves.yaml").write_text(MOVES)


def children(pid: int) -> list[int]:
    found = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                found.append(int(entry))
    return found


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def wait_for(condition, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if condition():
            return True
        time.sleep(0.05)
    return condition()


SLOW = ["--stages", "align,laplace,smooth", "--smooth-iterations", "100000"]


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="needs Linux /proc")
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM], ids=["kill-9", "sigterm"])
def test_workers_end_when_the_parent_is_killed(sig, tmp_path):
    make_inputs(tmp_path / "in", 8)
    proc = subprocess.Popen([sys.executable, "-m", "laptraj_cli.main", "batch", "in", "-o", "out",
                             "-c", "moves.yaml", "--workers", "2", "--quiet", *SLOW],
                            cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        # The pool has a manager; wait until both worker processes run.
        assert wait_for(lambda: len(children(proc.pid)) >= 2, 60), "no workers started"
        workers = children(proc.pid)
        proc.send_signal(sig)
        proc.wait(60)
        assert wait_for(lambda: not any(alive(w) for w in workers), 30), \
            f"workers {workers} outlived their parent"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    stderr = proc.stderr.read().decode()
    assert "Traceback" not in stderr
    if sig == signal.SIGTERM:
        assert proc.returncode == 128 + signal.SIGTERM
    out = tmp_path / "out"
    left = sorted(os.listdir(out)) if out.exists() else []
    assert not [n for n in left if n.endswith(".tmp")], left
    assert LOCK_NAME not in left or sig == signal.SIGKILL


def run(args, folder: Path):
    old = os.getcwd()
    os.chdir(folder)
    try:
        result = CliRunner().invoke(cli, ["batch", *args], catch_exceptions=False)
    finally:
        os.chdir(old)

    class Outcome:
        code, stdout, stderr = result.exit_code, result.stdout, result.stderr

    return Outcome


def dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_a_resumed_batch_removes_stale_temporaries_of_killed_runs(tmp_path):
    make_inputs(tmp_path / "in", 2)
    (tmp_path / "out" / "sub").mkdir(parents=True)
    stale = [tmp_path / "out" / f".f0000.csv.{dead_pid()}.0123abcd.tmp",
             tmp_path / "out" / "sub" / f".x.csv.{dead_pid()}.89abcdef.tmp"]
    live = tmp_path / "out" / f".f0001.csv.{os.getpid()}.0123abcd.tmp"
    for path in (*stale, live):
        path.write_text("half")
    outcome = run(["in", "-o", "out", "-c", "moves.yaml", "--quiet"], tmp_path)
    assert outcome.code == 0, outcome.stderr
    assert not any(p.exists() for p in stale)
    assert live.exists()  # a live writer's temporary is never touched
    assert sorted(os.listdir(tmp_path / "out")) == sorted(
        [live.name, "f0000.csv", "f0001.csv", "sub"])


def test_a_second_batch_on_the_same_output_folder_is_refused(tmp_path):
    make_inputs(tmp_path / "in", 2)
    (tmp_path / "out").mkdir()
    with output_lock(str(tmp_path / "out")):
        before = snapshot(tmp_path)
        outcome = run(["in", "-o", "out", "-c", "moves.yaml"], tmp_path)
        check_failure(outcome, 1, ["out", "another laptraj batch"])
        assert snapshot(tmp_path) == before
    outcome = run(["in", "-o", "out", "-c", "moves.yaml", "--quiet"], tmp_path)
    assert outcome.code == 0, outcome.stderr
    assert sorted(os.listdir(tmp_path / "out")) == ["f0000.csv", "f0001.csv"]  # no lock left


@pytest.mark.parametrize("summary, needle", [
    ("out/f0000.csv", "would replace the output of"),
    ("nodir/s.json", "does not exist"),
    ("in/s.json", "inside the input folder"),
    ("moves.yaml", "moves.yaml"),
    ("out", "folder"),
])
def test_a_bad_summary_path_is_refused_before_any_work(summary, needle, tmp_path):
    make_inputs(tmp_path / "in", 2)
    if summary == "out":
        (tmp_path / "out").mkdir()
    before = snapshot(tmp_path)
    outcome = run(["in", "-o", "out", "-c", "moves.yaml", "--summary", summary], tmp_path)
    check_failure(outcome, 1, [summary, needle])
    assert snapshot(tmp_path) == before  # no output written, no folder created


def test_a_summary_in_the_new_output_folder_is_fine(tmp_path):
    make_inputs(tmp_path / "in", 1)
    outcome = run(["in", "-o", "out", "-c", "moves.yaml", "--summary", "out/summary.json",
                   "--quiet"], tmp_path)
    assert outcome.code == 0, outcome.stderr
    assert sorted(os.listdir(tmp_path / "out")) == ["f0000.csv", "summary.json"]


def test_a_file_name_with_a_newline_stays_on_one_failed_line(tmp_path):
    make_inputs(tmp_path / "in", 1)
    (tmp_path / "in" / "bad\nname.csv").write_text("x,y\n0,zz\n")
    outcome = run(["in", "-o", "out", "-c", "moves.yaml"], tmp_path)
    assert outcome.code == 3, outcome.stderr
    failed = [line for line in outcome.stderr.splitlines() if line.startswith("failed: ")]
    assert len(failed) == 1 and "bad\\nname.csv" in failed[0], outcome.stderr
    assert not [line for line in outcome.stderr.splitlines()
                if line and not line.startswith(("failed: ", "2 files"))]


@pytest.mark.parametrize("address", ["not a url!!", "not a url!!:80", "tcp://:80", "foo://bar",
                                     "inproc://x"])
def test_a_malformed_scheduler_address_is_one_error_at_once(address, tmp_path):
    pytest.importorskip("distributed")
    make_inputs(tmp_path / "in", 1)
    proc = subprocess.run([sys.executable, "-m", "laptraj_cli.main", "batch", "in", "-o", "out",
                           "-c", "moves.yaml", "--scheduler", address], cwd=tmp_path,
                          capture_output=True, timeout=60)

    class Outcome:
        code, stdout, stderr = proc.returncode, proc.stdout.decode(), proc.stderr.decode()

    check_failure(Outcome, 1, [address, "not a Dask scheduler address", "tcp://host:8786"])
    assert not (tmp_path / "out").exists()
