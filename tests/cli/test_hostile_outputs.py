"""Hostile outputs for every command: devices, FIFOs, links, long names, full and closed stdout.

The contract (README, "What laptraj guarantees"): a device or FIFO is written
through and never replaced, a symbolic link is followed and its target replaced
atomically, a write error is one ``Error:`` line naming the output, and nothing
but data reaches stdout.
"""

from __future__ import annotations

import os
import stat
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from tests.cli.test_edit_errors import SENTINEL, check_failure, populate, snapshot

T = ["traj.csv", "-c", "moves.yaml"]
COMMANDS = {
    "edit": ["edit", *T],
    "metrics": ["metrics", "traj.csv", "traj.csv", "-c", "moves.yaml"],
    "retime": ["retime", "traj.csv", "--method", "quintic", "--duration", "2", "--dt", "0.5"],
}


def run(args, folder: Path, **kwargs) -> subprocess.CompletedProcess:
    if "stdout" not in kwargs and "stderr" not in kwargs:
        kwargs["capture_output"] = True
    return subprocess.run([sys.executable, "-m", "laptraj_cli.main", *args], cwd=folder,
                          timeout=60, **kwargs)


class Outcome:
    def __init__(self, proc):
        self.code = proc.returncode
        self.stdout = (proc.stdout or b"").decode("utf-8", "replace")
        self.stderr = (proc.stderr or b"").decode("utf-8", "replace")


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_dev_full_as_output_is_one_error_and_stays_a_device(command, tmp_path):
    populate(tmp_path, {})
    before = snapshot(tmp_path)
    outcome = Outcome(run([*COMMANDS[command], "-o", "/dev/full"], tmp_path))
    check_failure(outcome, 1, ["/dev/full", "No space left on device"])
    assert stat.S_ISCHR(os.stat("/dev/full").st_mode)
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_a_full_stdout_is_one_error(command, tmp_path):
    populate(tmp_path, {})
    with open("/dev/full", "wb") as full:
        outcome = Outcome(run(COMMANDS[command], tmp_path, stdout=full, stderr=subprocess.PIPE))
    check_failure(outcome, 1, ["<stdout>: cannot write", "No space left on device"])


@pytest.mark.parametrize("args", [["--help"], ["edit", "--help"], ["--version"]])
def test_help_to_a_full_stdout_is_one_error(args, tmp_path):
    with open("/dev/full", "wb") as full:
        outcome = Outcome(run(args, tmp_path, stdout=full, stderr=subprocess.PIPE))
    check_failure(outcome, 1, ["<stdout>: cannot write", "No space left on device"])


def test_a_closed_stdout_is_one_error_and_creates_nothing(tmp_path):
    populate(tmp_path, {})
    before = snapshot(tmp_path)
    proc = subprocess.run(
        ["sh", "-c", f"exec {sys.executable} -m laptraj_cli.main edit traj.csv -c moves.yaml >&-"],
        cwd=tmp_path, capture_output=False, stderr=subprocess.PIPE, timeout=60)
    proc.stdout = b""
    check_failure(Outcome(proc), 1, ["standard output is closed"])
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize("args", ["--help", "edit --help", "--version"])
def test_help_to_a_closed_stdout_is_one_error(args, tmp_path):
    proc = subprocess.run(["sh", "-c", f"exec {sys.executable} -m laptraj_cli.main {args} >&-"],
                          cwd=tmp_path, stderr=subprocess.PIPE, timeout=60)
    proc.stdout = b""
    check_failure(Outcome(proc), 1, ["<stdout>: cannot write", "standard output is closed"])


def test_replan_to_a_closed_stdout_is_refused_before_reading(tmp_path):
    populate(tmp_path, {})
    proc = subprocess.run(
        ["sh", "-c", f"exec {sys.executable} -m laptraj_cli.main replan traj.csv -c moves.yaml "
                     ">&- </dev/null"], cwd=tmp_path, stderr=subprocess.PIPE, timeout=60)
    proc.stdout = b""
    check_failure(Outcome(proc), 1, ["<stdout>: standard output is closed; give a folder with -o"])


def test_a_closed_stdout_with_an_output_file_works(tmp_path):
    """A closed descriptor 1 must not be reused for the output's temporary file."""
    populate(tmp_path, {})
    proc = subprocess.run(
        ["sh", "-c", f"exec {sys.executable} -m laptraj_cli.main edit traj.csv -c moves.yaml "
                     "-o new.csv >&-"], cwd=tmp_path, stderr=subprocess.PIPE, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "new.csv").read_text().startswith("x,y\n")


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_a_symlinked_output_keeps_the_link_and_replaces_the_target(command, tmp_path):
    populate(tmp_path, {"keep": None})
    (tmp_path / "keep" / "real.csv").write_bytes(SENTINEL)
    (tmp_path / "link.csv").symlink_to("keep/real.csv")
    proc = run([*COMMANDS[command], "-o", "link.csv"], tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert os.readlink(tmp_path / "link.csv") == "keep/real.csv"
    assert (tmp_path / "keep" / "real.csv").read_bytes() not in (SENTINEL, b"")
    assert sorted(os.listdir(tmp_path / "keep")) == ["real.csv"]


def test_a_fifo_output_receives_the_data_and_stays_a_fifo(tmp_path):
    populate(tmp_path, {})
    os.mkfifo(tmp_path / "pipe")
    got = []
    reader = threading.Thread(target=lambda: got.append((tmp_path / "pipe").read_bytes()),
                              daemon=True)
    reader.start()
    proc = run([*COMMANDS["edit"], "-o", "pipe"], tmp_path)
    reader.join(30)
    assert proc.returncode == 0, proc.stderr
    assert got and got[0].startswith(b"x,y\n")
    assert stat.S_ISFIFO(os.lstat(tmp_path / "pipe").st_mode)


def test_dev_stdout_appends_to_the_shells_redirection(tmp_path):
    populate(tmp_path, {})
    (tmp_path / "log.csv").write_bytes(b"kept\n")
    with open(tmp_path / "log.csv", "ab") as log:
        proc = run([*COMMANDS["edit"], "-o", "/dev/stdout"], tmp_path, stdout=log,
                   stderr=subprocess.PIPE)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "log.csv").read_bytes().startswith(b"kept\nx,y\n")


def test_plot_through_a_link_replaces_the_target(tmp_path):
    populate(tmp_path, {})
    (tmp_path / "link.png").symlink_to("fig.png")
    proc = run(["plot", "traj.csv", "traj.csv", "-o", "link.png"], tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "link.png").is_symlink()
    assert (tmp_path / "fig.png").read_bytes().startswith(b"\x89PNG")


def test_a_valid_long_output_name_is_written(tmp_path):
    populate(tmp_path, {})
    name = "a" * (os.pathconf(tmp_path, "PC_NAME_MAX") - 4) + ".csv"
    proc = run([*COMMANDS["edit"], "-o", name], tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / name).read_text().startswith("x,y\n")
    assert not [n for n in os.listdir(tmp_path) if n.endswith(".tmp")]


@pytest.mark.parametrize("given", ["newdir/", "newdir/out.csv", "traj.csv/"])
def test_output_errors_name_the_users_path(given, tmp_path):
    populate(tmp_path, {})
    before = snapshot(tmp_path)
    outcome = Outcome(run([*COMMANDS["edit"], "-o", given], tmp_path))
    message = check_failure(outcome, 1, [given])
    assert ".tmp" not in message
    assert snapshot(tmp_path) == before
